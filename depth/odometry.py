"""Stereo visual odometry: the rig's own motion from its rectified pairs.

The underwater rig tracked itself this way: features in the current and an
earlier pair, matched left-right on the rectified rows and to the earlier
pair by descriptor, triangulated, and the rigid motion between the two found
by minimising the median of squared reprojection errors with Nelder-Mead,
6-DoF ("ome6") or translation only with the rotation from an IMU ("ome3").
Their estimate agreed with the measured path "to a certain extent", with
drift: every frame-to-frame error is summed into the pose forever.

Three things here keep that drift small:

* features are refined to a fraction of a pixel (``odometry_features``): the
  stereo disparity by patch matching along the row, the keyframe matches by
  Lucas-Kanade onto the keyframe's own patch;
* tracking is against a *keyframe*, not the previous pair, so a pose's error
  is that of one keyframe step, and a new keyframe is taken only when too few
  of its features are still seen;
* each new keyframe starts a small windowed bundle adjustment over the last
  few keyframes (``scipy.optimize.least_squares``, robust loss, stereo
  reprojection of every landmark seen in two or more of them), which pulls
  the newest keyframe onto the landmarks the older ones have already fixed.

A third estimator, OpenCV's ``solvePnPRansac`` followed by a least-squares
refinement in both current views ("pnp"), is the default: on the benchmark
(``benchmarks/odometry.py``, 200 pairs over 10 m) it drifts as little as
ome6 (both about 0.1 % and 0.25 deg) at a fifth of the time per pair.

Frames: everything inside is the rectified left camera's; results are given in
the *raw* left camera's optical frame at the first pair (x right, y down,
z forward, metres), or REP 103's body frame (x forward, y left, z up) on
request. A motion ``(R, t)`` maps a point from the earlier camera to the later
one, ``X_later = R X_earlier + t``.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
from rigsync.calibration.model import Rectification, StereoCalibration
from scipy.optimize import least_squares, minimize

from .odometry_ba import bundle_adjust
from .odometry_features import FeatureMatcher, Features, gray
from .rotation import quaternion_xyzw as quaternion_xyzw  # re-exported: callers import it here
from .rotation import rotation_angle_deg as rotation_angle_deg

log = logging.getLogger(__name__)

Estimator = Literal["ome6", "ome3", "pnp"]
FeatureKind = Literal["orb", "sift"]
Frame = Literal["optical", "body"]
ESTIMATORS: tuple[str, ...] = ("ome6", "ome3", "pnp")
FEATURES: tuple[str, ...] = ("orb", "sift")
FRAMES: tuple[str, ...] = ("optical", "body")

# REP 103: body x forward (optical z), y left (optical -x), z up (optical -y)
OPTICAL_TO_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class OdometryParams:
    """How features are found and matched, and when tracking is lost.

    ``min_tracked``: fewer features seen in all four images than this is a
    lost track (the pair is flagged and the tracker resets on it).
    ``keyframe_fraction``: a new keyframe is taken when fewer than this
    fraction of the keyframe's stereo features are still tracked.
    ``window``: keyframes in the local bundle adjustment (0 or 1 turns it off).
    ``track_subpixel``: move descriptor matches onto the keyframe's patch by LK.
    ``max_keyframe_gap=1`` with ``window=0`` and ``track_subpixel=False`` is the
    textbook frame-to-frame pipeline (the benchmark's baseline).
    """

    features: FeatureKind = "orb"
    estimator: Estimator = "pnp"
    n_features: int = 1500
    max_row_diff_px: float = 1.5
    min_disparity_px: float = 0.5
    ratio: float = 0.8
    max_descriptor_distance: float = 64.0  # ORB (Hamming bits); SIFT uses the ratio only
    min_tracked: int = 12
    keyframe_fraction: float = 0.6
    max_keyframe_gap: int = 15
    window: int = 5
    track_subpixel: bool = True
    inlier_px: float = 1.5
    max_depth_m: float = 40.0

    def __post_init__(self) -> None:
        if self.features not in FEATURES:
            raise ValueError(f"features must be one of {list(FEATURES)}, got {self.features!r}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {list(ESTIMATORS)}, got {self.estimator!r}")
        if not 0.0 < self.ratio <= 1.0:
            raise ValueError(f"ratio must be in (0, 1], got {self.ratio}")
        if self.min_tracked < 6:
            raise ValueError(f"min_tracked must be at least 6 features, got {self.min_tracked}")
        if self.n_features < self.min_tracked:
            raise ValueError(
                f"n_features must be at least min_tracked ({self.min_tracked}), "
                f"got {self.n_features}"
            )


def _nelder_mead(cost: Any, x0: np.ndarray, steps: list[float], restarts: int = 3) -> np.ndarray:
    """Nelder-Mead from ``x0``, restarted from its result with a simplex a fifth
    the size until the cost stops improving: on the median cost, a non-smooth
    function, a simplex collapses early along one axis (the pitch/height
    valley), and a fresh one gets it moving again. The starting simplex steps
    ``steps`` along each axis: SciPy's default steps 5 % of each value (0.00025
    where it is 0), which for a seed at rest is far smaller than one frame's motion."""
    x = np.asarray(x0, dtype=np.float64)
    best = cost(x)
    step = np.asarray(steps, dtype=np.float64)
    for _ in range(restarts):
        opt = minimize(
            cost,
            x,
            method="Nelder-Mead",
            options={
                "maxiter": 400 * len(x),
                "xatol": 1e-7,
                "fatol": 1e-9,
                "adaptive": len(x) > 3,
                "initial_simplex": np.vstack([x, x + np.diag(step)]),
            },
        )
        if opt.fun >= best - 1e-9:
            break
        x, best = opt.x, opt.fun
        step = step / 5.0
    return x


def _median(a: np.ndarray) -> float:
    """``np.median`` of a 1-D array, at a third of its overhead (the least-median
    cost's every evaluation takes one)."""
    k = len(a) // 2
    if len(a) % 2:
        return float(np.partition(a, k)[k])
    p = np.partition(a, (k - 1, k))
    return float(0.5 * (p[k - 1] + p[k]))


def _rodrigues(rvec: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]


def _rvec(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(R, dtype=np.float64))[0].ravel()


@dataclass(frozen=True)
class OdometryResult:
    """One pair's odometry.

    ``R``, ``t``: the motion since the previous pair (``X_now = R X_prev + t``,
    raw left optical frame). ``position``/``rotation``: the left camera's pose
    relative to its first pose, in that first pose's optical frame
    (``X_first = rotation X_now + position``). ``features``: counts per stage
    (left, right, stereo, temporal, inliers). ``ok`` is False where tracking
    was lost (the pose then holds its last value and the tracker resets).
    """

    seq: int
    stamp: float
    R: np.ndarray
    t: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    features: dict[str, int]
    reprojection_px: float
    ok: bool
    keyframe: bool
    resets: int
    estimator: str
    elapsed_ms: float = 0.0

    @property
    def quaternion(self) -> np.ndarray:
        """(x, y, z, w) of :attr:`rotation`."""
        return quaternion_xyzw(self.rotation)

    def in_frame(self, frame: Frame = "optical") -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation) in the first pose's ``optical`` frame or REP 103 ``body`` frame."""
        if frame == "optical":
            return self.position, self.rotation
        if frame == "body":
            M = OPTICAL_TO_BODY
            return M @ self.position, M @ self.rotation @ M.T
        raise ValueError(f"frame must be one of {list(FRAMES)}, got {frame!r}")

    def to_json(self, frame: Frame = "optical") -> dict[str, Any]:
        """The CLI's and the service's trajectory entry (non-finite error as null)."""
        position, rotation = self.in_frame(frame)
        err = self.reprojection_px
        return {
            "seq": self.seq,
            "stamp": self.stamp,
            "position": [float(v) for v in position],
            "quaternion": [float(v) for v in quaternion_xyzw(rotation)],
            "features": dict(self.features),
            "reprojection_px": float(err) if np.isfinite(err) else None,
            "ok": self.ok,
            "keyframe": self.keyframe,
            "resets": self.resets,
            "frame": frame,
        }


@dataclass
class _Keyframe:
    feats: Features
    R_cw: np.ndarray  # world (first rectified left) -> camera
    t_cw: np.ndarray
    seq: int = 0
    left: np.ndarray | None = None  # the rectified left image, for sub-pixel tracking
    first_tracked: int | None = None  # inliers of the first pair tracked against it


class StereoOdometry:
    """Visual odometry of a calibrated stereo rig, fed one rectified pair at a time.

    ``calibration`` is the rig's :class:`StereoCalibration` (rectified here with
    zero disparity at infinity, as the depth pipeline does) or a ready
    :class:`Rectification`; the pairs given to :meth:`update` must be rectified
    with it. The first pair is the origin."""

    def __init__(
        self,
        calibration: StereoCalibration | Rectification,
        estimator: Estimator | None = None,
        features: FeatureKind | None = None,
        params: OdometryParams | None = None,
    ) -> None:
        p = params or OdometryParams()
        changes: dict[str, Any] = {}
        if estimator is not None:
            changes["estimator"] = estimator
        if features is not None:
            changes["features"] = features
        if changes:
            p = dataclasses.replace(p, **changes)
        self.params = p
        rect = calibration if isinstance(calibration, Rectification) else calibration.rectify()
        self.rectification = rect
        self.P1 = np.asarray(rect.P1, dtype=np.float64)
        self.P2 = np.asarray(rect.P2, dtype=np.float64)
        self.Q = np.asarray(rect.Q, dtype=np.float64)
        self.K = self.P1[:, :3].copy()
        self.R1 = np.asarray(rect.R1, dtype=np.float64)  # raw left -> rectified left
        self._features = FeatureMatcher(p, self.Q)
        self.resets = 0
        self._seq = 0
        self._next_id = 0
        self._keyframes: list[_Keyframe] = []
        self._R_cw = np.eye(3)  # current pose, world -> camera (rectified frames)
        self._t_cw = np.zeros(3)
        self._rel = (np.eye(3), np.zeros(3))  # keyframe -> current, last estimate
        self._step = (np.eye(3), np.zeros(3))  # previous -> current, last estimate
        self._first_rotation: np.ndarray | None = None
        self.last: OdometryResult | None = None

    # --- features ---

    def match_stereo(
        self, left_rect: np.ndarray, right_rect: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pair's stereo features: left pixels (N, 2), right columns (N,)
        and 3-D points (N, 3) in the rectified left camera frame (metres)."""
        f = self._features.stereo(left_rect, right_rect)
        return f.uv, f.ur, f.xyz

    # --- projection -----------------------------------------------------------------

    def _project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Left (u, v) and right u of camera-frame points."""
        z = X[:, 2]
        P1, P2 = self.P1, self.P2
        u = (P1[0, 0] * X[:, 0] + P1[0, 2] * z) / z
        v = (P1[1, 1] * X[:, 1] + P1[1, 2] * z) / z
        ur = (P2[0, 0] * X[:, 0] + P2[0, 2] * z + P2[0, 3]) / z
        return np.column_stack([u, v]), ur

    def _residuals(
        self, R: np.ndarray, t: np.ndarray, X: np.ndarray, uv: np.ndarray, ur: np.ndarray
    ) -> np.ndarray:
        """(N, 3) reprojection errors (left u, left v, right u) of reference points
        ``X`` moved by ``(R, t)`` into the current pair."""
        Y = X @ R.T + t
        puv, pur = self._project(Y)
        res = np.column_stack([puv - uv, pur - ur])
        res[Y[:, 2] <= 1e-6] = 1e3
        return res

    def _squared_errors(
        self, R: np.ndarray, t: np.ndarray, X: np.ndarray, uv: np.ndarray, ur: np.ndarray
    ) -> np.ndarray:
        """(N,) sums of the squared :meth:`_residuals`, without building them:
        the cost Nelder-Mead evaluates thousands of times a pair."""
        Y = X @ R.T + t
        x, y, z = Y[:, 0], Y[:, 1], Y[:, 2]
        P1, P2 = self.P1, self.P2
        du = (P1[0, 0] * x + P1[0, 2] * z) / z - uv[:, 0]
        dv = (P1[1, 1] * y + P1[1, 2] * z) / z - uv[:, 1]
        dr = (P2[0, 0] * x + P2[0, 2] * z + P2[0, 3]) / z - ur
        r2 = du * du + dv * dv + dr * dr
        r2[z <= 1e-6] = 3e6  # three residuals of 1e3
        return r2

    # --- estimators -----------------------------------------------------------------

    def _ome(
        self, X: np.ndarray, uv: np.ndarray, ur: np.ndarray, seed: tuple, R_given: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The source's estimator: Nelder-Mead on the median of squared
        reprojection errors (least median of squares), 6-DoF, or translation
        only with ``R_given``; then, as LMedS is usually finished, Nelder-Mead
        again on the mean squared error of the points it found inliers
        (within 2.5 robust sigmas). The median alone only has to fit the best
        half of the points: a motion that fits the far wall and not the floor
        scores as well as the true one, 10+ cm out on one 5 cm step."""

        def motion(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return (R_given, x) if R_given is not None else (_rodrigues(x[:3]), x[3:])

        def squared(x: np.ndarray, idx: Any = slice(None)) -> np.ndarray:
            R, t = motion(x)
            return self._squared_errors(R, t, X[idx], uv[idx], ur[idx])

        if R_given is None:
            x0 = np.concatenate([_rvec(seed[0]), seed[1]])
            steps = [0.02] * 3 + [0.05] * 3
        else:
            x0, steps = np.asarray(seed[1], float), [0.05] * 3
        x = _nelder_mead(lambda v: _median(squared(v)), x0, steps)
        r2 = squared(x)
        sigma = 1.4826 * (1.0 + 5.0 / max(len(r2) - len(x), 1)) * np.sqrt(np.median(r2))
        inliers = np.flatnonzero(r2 <= (2.5 * max(sigma, 0.1)) ** 2)
        if len(inliers) >= self.params.min_tracked:
            x = _nelder_mead(
                lambda v: float(np.mean(squared(v, inliers))), x, [s / 10 for s in steps]
            )
        return motion(x)

    def _pnp(
        self, X: np.ndarray, uv: np.ndarray, ur: np.ndarray, seed: tuple
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """solvePnPRansac in the current left view, then a robust least-squares
        refinement over the inliers' reprojection into both current views."""
        rvec0 = _rvec(seed[0]).reshape(3, 1)
        tvec0 = np.asarray(seed[1], np.float64).reshape(3, 1)
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            X.astype(np.float64),
            uv.astype(np.float64),
            self.K,
            None,
            rvec0,
            tvec0,
            useExtrinsicGuess=True,
            iterationsCount=200,
            reprojectionError=2.0,
            confidence=0.999,
            flags=cv2.SOLVEPNP_ITERATIVE,
        )
        if not ok or inliers is None or len(inliers) < self.params.min_tracked:
            return None
        idx = np.asarray(inliers, dtype=np.intp).ravel()
        return self._refine(X[idx], uv[idx], ur[idx], (_rodrigues(rvec), tvec.ravel()))

    def _refine(
        self, X: np.ndarray, uv: np.ndarray, ur: np.ndarray, seed: tuple
    ) -> tuple[np.ndarray, np.ndarray]:
        def fun(x: np.ndarray) -> np.ndarray:
            return self._residuals(_rodrigues(x[:3]), x[3:], X, uv, ur).ravel()

        x0 = np.concatenate([_rvec(seed[0]), np.asarray(seed[1], float)])
        sol = least_squares(fun, x0, loss="huber", f_scale=1.0, method="trf", max_nfev=50)
        return _rodrigues(sol.x[:3]), sol.x[3:]

    # --- tracking ------------------------------------------------------------------

    def _given_rotation(self, rotation: np.ndarray | None, kf: _Keyframe) -> np.ndarray | None:
        """The keyframe -> current rotation implied by an absolute orientation
        (left camera relative to its first pose, raw optical frame)."""
        if rotation is None:
            return None
        return self._given_R_cw(rotation) @ kf.R_cw.T

    def _given_R_cw(self, rotation: np.ndarray) -> np.ndarray:
        """The current world -> camera rotation (rectified frames) an absolute
        orientation gives, relative to the first one given."""
        Rg = np.asarray(rotation, dtype=np.float64)
        if Rg.shape != (3, 3):
            raise ValueError(f"rotation must be a 3x3 matrix, got shape {Rg.shape}")
        R_wc = self.R1 @ Rg @ self.R1.T  # camera -> world, rectified frames
        if self._first_rotation is None:
            self._first_rotation = R_wc
        return (self._first_rotation.T @ R_wc).T

    def _start_map(self, feats: Features, left: np.ndarray, rotation: np.ndarray | None) -> None:
        """A first keyframe (at the start, or after tracking was lost). Where
        ome3 is given the rotation, the keyframe takes it: the pose held over
        the gap kept the rotation of the last tracked pair, not this one's."""
        if self.params.estimator == "ome3" and rotation is not None:
            self._R_cw = self._given_R_cw(rotation)
        self._new_keyframe(feats, None, None, left)

    def update(
        self,
        left_rect: np.ndarray,
        right_rect: np.ndarray,
        stamp: float | None = None,
        rotation: np.ndarray | None = None,
    ) -> OdometryResult:
        """Track one rectified pair; ``rotation`` (3x3, the left camera's
        orientation relative to its first, e.g. from an IMU) is used by the
        "ome3" estimator and ignored by the others."""
        t0 = time.perf_counter()
        p = self.params
        seq = self._seq
        if p.estimator == "ome3" and rotation is None:
            raise ValueError(
                f"rotation: the ome3 estimator needs the rotation of every pair, got none "
                f"for pair {seq}"
            )
        self._seq += 1
        stamp = float(seq if stamp is None else stamp)
        feats = self._features.stereo(left_rect, right_rect)
        counts = dict(feats.counts)
        R_prev, t_prev = self._R_cw.copy(), self._t_cw.copy()
        if not self._keyframes:
            if rotation is not None and self._first_rotation is None:
                self._given_R_cw(rotation)  # the first pose's orientation, the reference
            ok = counts["stereo"] >= p.min_tracked
            if ok:
                self._start_map(feats, left_rect, rotation)
            counts |= {"temporal": 0, "tracked": 0, "inliers": counts["stereo"] if ok else 0}
            return self._result(seq, stamp, R_prev, t_prev, counts, 0.0, ok, ok, t0)
        kf = self._keyframes[-1]
        ri, ci = self._features.temporal(kf.feats, feats)
        counts["temporal"] = len(ri)
        if len(ri) and kf.left is not None and p.track_subpixel:
            ri, ci = self._features.track(
                kf.left, kf.feats.uv, feats, ri, ci, left_rect, right_rect
            )
        counts["tracked"] = len(ri)
        R_given = self._given_rotation(rotation, kf) if p.estimator == "ome3" else None
        motion = None
        if len(ri) >= p.min_tracked:
            # seed: the last motion from the keyframe, one more step along
            seed_R = self._step[0] @ self._rel[0]
            seed_t = self._step[0] @ self._rel[1] + self._step[1]
            X, uv, ur = kf.feats.xyz[ri], feats.uv[ci], feats.ur[ci]
            if p.estimator == "pnp":
                motion = self._pnp(X, uv, ur, (seed_R, seed_t))
            else:
                motion = self._ome(X, uv, ur, (seed_R, seed_t), R_given)
        if motion is None:
            return self._reset(seq, stamp, feats, left_rect, counts, t0, rotation)
        R, t = motion
        err = np.linalg.norm(self._residuals(R, t, X, uv, ur)[:, :2], axis=1)
        inl = err < p.inlier_px
        counts["inliers"] = int(inl.sum())
        if counts["inliers"] < p.min_tracked:
            return self._reset(seq, stamp, feats, left_rect, counts, t0, rotation)
        median_err = float(np.median(err[inl]))
        self._step = (R @ self._rel[0].T, t - R @ self._rel[0].T @ self._rel[1])
        self._rel = (R, t)
        self._R_cw = R @ kf.R_cw
        self._t_cw = R @ kf.t_cw + t
        if kf.first_tracked is None:
            kf.first_tracked = counts["inliers"]
        is_kf = counts["inliers"] < p.keyframe_fraction * kf.first_tracked or (
            seq - kf.seq >= p.max_keyframe_gap
        )
        if is_kf:
            self._new_keyframe(feats, ri[inl], ci[inl], left_rect)
            self._bundle_adjust(R_given is not None)
            self._rel = (np.eye(3), np.zeros(3))
        return self._result(seq, stamp, R_prev, t_prev, counts, median_err, True, is_kf, t0)

    def _reset(
        self,
        seq: int,
        stamp: float,
        feats: Features,
        left: np.ndarray,
        counts: dict,
        t0: float,
        rotation: np.ndarray | None,
    ) -> OdometryResult:
        """Tracking lost: the pose holds, the map starts again from this pair."""
        self.resets += 1
        log.warning(
            "odometry: tracking lost at pair %d (%d temporal matches, %d needed); reset %d",
            seq,
            counts.get("temporal", 0),
            self.params.min_tracked,
            self.resets,
        )
        counts.setdefault("tracked", 0)
        counts.setdefault("inliers", 0)
        R_prev, t_prev = self._R_cw.copy(), self._t_cw.copy()
        self._keyframes.clear()
        self._rel = (np.eye(3), np.zeros(3))
        self._step = (np.eye(3), np.zeros(3))
        if counts["stereo"] >= self.params.min_tracked:
            self._start_map(feats, left, rotation)
        return self._result(seq, stamp, R_prev, t_prev, counts, float("nan"), False, False, t0)

    def _new_keyframe(
        self,
        feats: Features,
        ref_idx: np.ndarray | None,
        cur_idx: np.ndarray | None,
        left: np.ndarray,
    ) -> None:
        """Make the current pair a keyframe; features matched to the last
        keyframe carry its landmark ids, the others get new ones."""
        ids = np.arange(self._next_id, self._next_id + len(feats.uv))
        self._next_id += len(feats.uv)
        if ref_idx is not None and cur_idx is not None and self._keyframes:
            ids[cur_idx] = self._keyframes[-1].feats.ids[ref_idx]
        feats.ids = ids
        kf = _Keyframe(feats, self._R_cw.copy(), self._t_cw.copy(), self._seq - 1, gray(left))
        self._keyframes.append(kf)
        keep = max(self.params.window, 1)
        del self._keyframes[:-keep]

    def _bundle_adjust(self, fixed_rotation: bool) -> None:
        """Local bundle adjustment: every keyframe of the window but the oldest
        (which anchors it) and every landmark seen in two or more of them, by
        robust least squares on the stereo reprojection errors."""
        kfs = self._keyframes
        if self.params.window < 2 or len(kfs) < 2:
            return
        obs_kf, obs_lm, obs = [], [], []
        seen: dict[int, list[tuple[int, int]]] = {}
        for k, kf in enumerate(kfs):
            for j, lid in enumerate(kf.feats.ids):
                seen.setdefault(int(lid), []).append((k, j))
        landmarks = [lid for lid, v in seen.items() if len(v) >= 2]
        if len(landmarks) < self.params.min_tracked:
            return
        X0 = np.empty((len(landmarks), 3))
        for li, lid in enumerate(landmarks):
            pts = []
            for k, j in seen[lid]:
                kf = kfs[k]
                pts.append(kf.R_cw.T @ (kf.feats.xyz[j] - kf.t_cw))
            X0[li] = np.median(pts, axis=0)
            for k, j in seen[lid]:
                f = kfs[k].feats
                obs_kf.append(k)
                obs_lm.append(li)
                obs.append((f.uv[j, 0], f.uv[j, 1], f.ur[j]))
        poses = bundle_adjust(
            self.P1,
            self.P2,
            [(kf.R_cw, kf.t_cw) for kf in kfs],
            np.array(obs_kf),
            np.array(obs_lm),
            np.array(obs),
            X0,
            fixed_rotation,
        )
        for kf, (R, t) in zip(kfs[1:], poses[1:], strict=True):
            kf.R_cw, kf.t_cw = R, t
        self._R_cw, self._t_cw = kfs[-1].R_cw.copy(), kfs[-1].t_cw.copy()

    # --- results --------------------------------------------------------------------

    def _result(
        self,
        seq: int,
        stamp: float,
        R_prev: np.ndarray,
        t_prev: np.ndarray,
        counts: dict,
        err: float,
        ok: bool,
        keyframe: bool,
        t0: float,
    ) -> OdometryResult:
        R1 = self.R1
        # camera -> first camera, rectified; then the raw left frame
        R_wc = self._R_cw.T
        C = -self._R_cw.T @ self._t_cw
        rotation = R1.T @ R_wc @ R1
        position = R1.T @ C
        R_inc = self._R_cw @ R_prev.T
        t_inc = self._t_cw - R_inc @ t_prev
        result = OdometryResult(
            seq=seq,
            stamp=stamp,
            R=R1.T @ R_inc @ R1,
            t=R1.T @ t_inc,
            position=position,
            rotation=rotation,
            features={k: int(v) for k, v in counts.items()},
            reprojection_px=err,
            ok=ok,
            keyframe=keyframe,
            resets=self.resets,
            estimator=self.params.estimator,
            elapsed_ms=(time.perf_counter() - t0) * 1e3,
        )
        self.last = result
        return result

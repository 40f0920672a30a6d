"""Which lens model the board views can support, measured rather than assumed.

A lower RMS on the views used is not a better calibration: the full plumb_bob
model, fitted freely per camera, bends its aspect ratio, principal point and
tangential terms to fit views that cover little of the image, and rectifies
worse than a constrained model everywhere else. On well-spread views the full
model is right and the constrained one is too stiff. So each candidate, from
the most constrained to the rational model, is fitted with one view left out,
and judged on that view: its rectified row error (``|y_left - y_right|`` of
its corners, what the matcher feels) and its reprojection error (each camera's
board pose fitted with the candidate's intrinsics held fixed). The candidate
with the lowest held-out row error wins; one within ``tolerance`` of it that
has fewer free parameters wins instead, because the difference is noise.

Cost: one fit of the whole procedure per candidate (two calibrateCamera and
one stereoCalibrate), then ``folds x candidates`` stereoCalibrate runs that
start from it. The folds run in a thread pool (OpenCV releases the GIL) and
are capped at ``max_folds`` views held out in turn, spread over the set; the
board is detected once, by the caller.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from .model import StereoCalibration
from .rectify import row_diffs

CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-9)
# a leave-one-out fold starts from the whole set's fit, one view away from its
# minimum: 20 iterations to 1e-5 (OpenCV's stereo_calib sample stops at 1e-5)
# choose the models the full criteria choose on a real 640x512 set, 12 and 13
# views, at a sixth of their time with one focal length shared (1.1-1.5 s a
# fold against 0.2 s); 10 iterations already changed a choice
FOLD_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-5)
_CONSTRAINED = cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3


@dataclass(frozen=True)
class Candidate:
    """One lens model: OpenCV calibration flags and whether both cameras share
    one focal length. ``params`` counts the free intrinsics of both cameras
    (the tie-break: fewer is simpler)."""

    name: str
    flags: int
    same_focal: bool
    n_coeffs: int
    params: int
    description: str


CANDIDATES: tuple[Candidate, ...] = (
    Candidate(
        "constrained_same_focal",
        _CONSTRAINED,
        True,
        5,
        9,
        "fx = fy, one focal length for both cameras, k1 k2 only (no tangential, k3 fixed)",
    ),
    Candidate(
        "sample_rational",
        _CONSTRAINED | cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_FIX_K4 | cv2.CALIB_FIX_K5,
        True,
        8,
        11,
        "OpenCV's stereo_calib sample model: fx = fy, one focal length for both cameras, "
        "k1 k2 and the rational denominator's k6, no tangential",
    ),
    Candidate(
        "constrained",
        _CONSTRAINED,
        False,
        5,
        10,
        "fx = fy per camera, k1 k2 only (no tangential, k3 fixed)",
    ),
    Candidate("plumb_bob", 0, False, 5, 18, "full plumb_bob: fx fy cx cy k1 k2 p1 p2 k3"),
    Candidate(
        "rational",
        cv2.CALIB_RATIONAL_MODEL,
        False,
        8,
        24,
        "rational: fx fy cx cy k1..k6 p1 p2",
    ),
)
BY_NAME = {c.name: c for c in CANDIDATES}
MODEL_NAMES = tuple(BY_NAME)


@dataclass(frozen=True)
class Fit:
    rms: float
    calib: StereoCalibration
    per_view: np.ndarray  # (N, 2) RMS px of each view in the left and right camera


def fit(
    candidate: Candidate,
    obj: Sequence[np.ndarray],
    left: Sequence[np.ndarray],
    right: Sequence[np.ndarray],
    size: tuple[int, int],
    start: StereoCalibration | None = None,
    criteria: tuple[int, int, float] = CRITERIA,
) -> Fit:
    """Each camera alone (``calibrateCamera``), then ``stereoCalibrate`` refining
    everything from there, under the candidate's constraints.

    With ``start`` (the same candidate fitted to a set that differs by one
    view) the intrinsics start from it and only ``stereoCalibrate`` runs: a
    third of the time for a leave-one-out fold, and no worse a minimum (on a
    real 27-view set the cold start's same-focal fit stopped at 2.13 px, the
    warm one at 1.89 px)."""
    obj, left, right = list(obj), list(left), list(right)
    Ks, Ds = [], []
    if start is not None:
        Ks, Ds = [start.K1.copy(), start.K2.copy()], [start.D1.copy(), start.D2.copy()]
    for pts in (left, right) if start is None else ():
        K0 = np.eye(3)  # with CALIB_FIX_ASPECT_RATIO only its fx/fy ratio (1) is used
        _, K, D, _, _ = cv2.calibrateCamera(
            obj, pts, size, K0, None, flags=candidate.flags, criteria=CRITERIA
        )
        Ks.append(K)
        Ds.append(D)
    if candidate.same_focal:
        f = 0.5 * (Ks[0][0, 0] + Ks[1][0, 0])
        for K in Ks:
            K[0, 0] = K[1, 1] = f
    flags = candidate.flags | cv2.CALIB_USE_INTRINSIC_GUESS
    if candidate.same_focal:
        flags |= cv2.CALIB_SAME_FOCAL_LENGTH
    # R, T: None (outputs), which the binding takes and the stubs do not allow
    rms, K1, D1, K2, D2, R, T, _E, _F, _rv, _tv, per_view = cv2.stereoCalibrateExtended(  # type: ignore[call-overload]
        obj, left, right, Ks[0], Ds[0], Ks[1], Ds[1], size, None, None, flags=flags,
        criteria=criteria,
    )  # fmt: skip
    n = candidate.n_coeffs  # OpenCV 5 returns 14 coefficients, zero past the model's
    calib = StereoCalibration(size, K1, D1.ravel()[:n], K2, D2.ravel()[:n], R, T.ravel())
    return Fit(float(rms), calib, np.asarray(per_view, dtype=np.float64).reshape(-1, 2))


def reprojection(calib: StereoCalibration, obj: np.ndarray, left: np.ndarray, right: np.ndarray):
    """Residuals (px) of a view in each camera with the intrinsics held fixed and
    only the board pose fitted."""
    out = []
    for K, D, pts in ((calib.K1, calib.D1, left), (calib.K2, calib.D2, right)):
        ok, rvec, tvec = cv2.solvePnP(obj, pts, K, D, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            out.append(np.full(len(pts), np.inf))
            continue
        proj, _ = cv2.projectPoints(obj, rvec, tvec, K, D)
        out.append(np.linalg.norm(proj.reshape(-1, 2) - pts, axis=1))
    return np.concatenate(out)


@dataclass
class CandidateScore:
    name: str
    description: str
    params: int
    rms: float  # on all views (in-sample)
    heldout_row_err_px: dict[str, float] = field(default_factory=dict)  # median, p95
    heldout_reproj_px: float = float("nan")  # RMS over the held-out views' corners
    error: str | None = None
    fold_mse: np.ndarray | None = None  # mean dy^2 of each held-out view, in fold order

    def as_dict(self) -> dict[str, object]:
        return {
            "model": self.name,
            "description": self.description,
            "free_params": self.params,
            "rms": self.rms,
            "heldout_row_err_px": self.heldout_row_err_px,
            "heldout_reproj_px": self.heldout_reproj_px,
            **({"error": self.error} if self.error else {}),
        }


@dataclass
class Selection:
    chosen: str
    why: str
    candidates: list[CandidateScore]
    folds: int
    seconds: float
    # the chosen model fitted to every view (what the caller would fit next)
    fit: Fit = field(repr=False, compare=False)

    def as_dict(self) -> dict[str, object]:
        return {
            "chosen": self.chosen,
            "why": self.why,
            "folds": self.folds,
            "seconds": round(self.seconds, 3),
            "candidates": [c.as_dict() for c in self.candidates],
        }


def fold_indices(n: int, max_folds: int) -> list[int]:
    """The views held out in turn: all of them, or ``max_folds`` spread evenly."""
    if n <= max_folds:
        return list(range(n))
    return sorted({int(np.round(i)) for i in np.linspace(0, n - 1, max_folds)})


def select_model(
    obj: np.ndarray,
    left: Sequence[np.ndarray],
    right: Sequence[np.ndarray],
    size: tuple[int, int],
    *,
    candidates: Sequence[Candidate] = CANDIDATES,
    alpha: float = 0.0,
    max_folds: int = 20,
    workers: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> Selection:
    """Score every candidate by leave-one-view-out error and pick one (see the
    module docstring for the rule). Needs at least 4 views (3 to fit, 1 held out).
    ``progress(what, done, total)`` is called as each fit ends, from the
    calling thread."""
    import time

    t0 = time.perf_counter()
    n = len(left)
    if n < 4:
        raise ValueError(f"model selection needs at least 4 board views, got {n}")
    folds = fold_indices(n, max_folds)

    def one(job: tuple[Candidate, int]) -> tuple[str, np.ndarray, np.ndarray] | tuple[str, str]:
        cand, k = job
        keep = [i for i in range(n) if i != k]
        whole = by_name[cand.name]
        if isinstance(whole, str):
            return cand.name, whole
        try:
            f = fit(
                cand, [obj] * len(keep), [left[i] for i in keep], [right[i] for i in keep], size,
                start=whole.calib, criteria=FOLD_CRITERIA,
            )  # fmt: skip
            dy = row_diffs(f.calib, f.calib.rectify(alpha), left[k], right[k])
            rep = reprojection(f.calib, obj, left[k], right[k])
        except cv2.error as exc:
            return cand.name, " ".join(str(exc).split())[:200]
        return cand.name, dy, rep

    def full(cand: Candidate) -> Fit | str:
        try:
            return fit(cand, [obj] * n, left, right, size)
        except cv2.error as exc:
            return " ".join(str(exc).split())[:200]

    jobs = [(c, k) for c in candidates for k in folds]
    total = len(candidates) + len(jobs)

    def tell(what: str, done: int) -> None:
        if progress is not None:
            progress(what, done, total)

    with ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 2) as pool:
        fulls = []
        for c, f in zip(candidates, pool.map(full, candidates), strict=True):
            fulls.append(f)
            tell(f"{c.name}, all {n} views", len(fulls))
        by_name = {c.name: f for c, f in zip(candidates, fulls, strict=True)}
        results = []
        for (c, k), r in zip(jobs, pool.map(one, jobs), strict=True):
            results.append(r)
            tell(f"{c.name}, view {k + 1} of {n} held out", len(fulls) + len(results))
    scores: list[CandidateScore] = []
    for cand, whole in zip(candidates, fulls, strict=True):
        mine = [r for r in results if r[0] == cand.name]
        errors = [r[1] for r in mine if isinstance(r[1], str)]
        score = CandidateScore(
            cand.name,
            cand.description,
            cand.params,
            whole.rms if isinstance(whole, Fit) else float("nan"),
        )
        if errors or isinstance(whole, str):
            score.error = errors[0] if errors else str(whole)
        else:
            held = [(r[1], r[2]) for r in mine if len(r) == 3]  # no errors: all of them
            dy = np.abs(np.concatenate([d for d, _ in held]))
            rep = np.concatenate([e for _, e in held])
            score.heldout_row_err_px = {
                "median": float(np.median(dy)),
                "p95": float(np.percentile(dy, 95)),
                "rms": float(np.sqrt(np.mean(dy**2))),
            }
            score.fold_mse = np.array([np.mean(d**2) for d, _ in held])
            score.heldout_reproj_px = float(np.sqrt(np.mean(rep**2)))
        scores.append(score)
    chosen, why = _choose(scores)
    picked = by_name[chosen]
    assert isinstance(picked, Fit)  # _choose takes only candidates that fitted
    return Selection(chosen, why, scores, len(folds), time.perf_counter() - t0, picked)


def _choose(scores: list[CandidateScore]) -> tuple[str, str]:
    usable = [s for s in scores if s.error is None and s.fold_mse is not None]
    if not usable:
        raise ValueError(
            "no lens model could be fitted with one view left out: "
            + "; ".join(f"{s.name}: {s.error}" for s in scores)
        )

    def mse(s: CandidateScore) -> np.ndarray:
        assert s.fold_mse is not None  # a usable score's
        return s.fold_mse

    best = min(usable, key=lambda s: float(np.mean(mse(s))))

    def excess(s: CandidateScore) -> tuple[float, float]:
        diff = mse(s) - mse(best)
        se = float(np.std(diff, ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else 0.0
        return float(np.mean(diff)), se

    pick = next(s for s in sorted(usable, key=lambda s: s.params) if excess(s)[0] <= excess(s)[1])
    rows = pick.heldout_row_err_px
    text = (
        f"{pick.name}: held-out rectified row error rms {rows['rms']:.3f} px "
        f"(median {rows['median']:.3f}, p95 {rows['p95']:.3f}), "
        f"reprojection {pick.heldout_reproj_px:.3f} px"
    )
    simpler = [s for s in usable if s.params < pick.params]
    if pick is best:
        if simpler:
            worst = ", ".join(f"{s.name} {s.heldout_row_err_px['rms']:.3f} px" for s in simpler)
            return pick.name, text + f"; every simpler model is worse by more than noise ({worst})"
        return pick.name, text + "; the lowest held-out row error and the simplest model"
    return pick.name, (
        text + f"; as good as the lowest ({best.name} {best.heldout_row_err_px['rms']:.3f} px) "
        f"within one standard error, with fewer free parameters ({pick.params} vs {best.params})"
    )

"""Scoring disparity against ground truth, and parameter sweeps that time and score.

Why. The source studies chose their matchers by measurement: the ZED study
timed each stage against the block size and the disparity range, the
underwater study scored SAD against SGBM by RMSE, correct matches within
3 px and noise. A user tuning a new rig needs the same answers for their own
rig, so this module computes them the same way for any pair with a truth.

Ground truth is a disparity (or depth) image in the *rectified left* frame:
the sim rig's exact depth (:func:`render_sim`), or a file: PFM as Middlebury
ships it (``inf`` = unknown), ``.npy`` (NaN or non-positive = unknown) or a
16-bit PNG (0 = unknown; depth in millimetres, as rigsync writes it, or
disparity times 256, as KITTI does).

The metrics (:func:`disparity_metrics`), over the *evaluated* pixels (truth
known, inside the matcher's ROI and the optional mask):

* ``density``: share of evaluated pixels with a disparity;
* ``rmse_px``: RMS disparity error over evaluated pixels with a disparity;
* ``within_1px`` / ``within_3px``: share of evaluated pixels whose disparity is
  at most 1 / 3 px off; a pixel without disparity counts as not within
  (Middlebury's convention: a hole is not a correct match);
* ``noise``: share of the pixels *with* a disparity that are more than 3 px
  off, the false matches a point cloud would carry;
* ``bad_2px`` / ``bad_2px_all`` / ``avg_err_px``: Middlebury's "bad 2.0", the
  share more than 2 px off of the pixels with a disparity / of all evaluated
  pixels (a hole counts as bad), and the mean absolute error;
* ``depth_rel_err_median``: median of ``|z - z_true| / z_true`` over pixels with both.

Reference distances (the ZED study's box at 5-21 ft) come as a CSV with
columns ``u,v,distance_m`` and optionally ``w,h`` (a region, centred on
``u,v``) and ``label``: the median measured disparity and depth in each
region, against the measured distance (:func:`measure_references`).
"""

from __future__ import annotations

import csv
import itertools
import math
import statistics
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import ValidationError
from rigsync.calibration.model import StereoCalibration
from rigsync.drivers.sim import PinholeCamera, Scene, SceneView, SimConfig, stereo_geometry

from .params import MatcherParams, ScanParams, error_message, matcher_preset
from .pipeline import Pipeline

TruthKind = Literal["disparity", "depth"]
STAGES = ("load", "rectify", "match", "depth", "scans", "total")
# the disparity error beyond which a match is a false one (the underwater study's 3 px)
BAD_PX = 3.0
# the threshold of the Middlebury-style table (its "bad 2.0")
MIDDLEBURY_BAD_PX = 2.0


# -- files ---------------------------------------------------------------------------------


def read_pfm(path: Path | str) -> np.ndarray:
    """A PFM image (``Pf`` grey or ``PF`` colour) as float32, top row first.

    PFM stores rows bottom to top and says its byte order by the sign of the
    scale line (negative: little-endian); Middlebury marks unknown disparity
    with ``inf``, which is returned as it is."""
    p = Path(path)
    data = p.read_bytes()
    parts: list[bytes] = []
    pos = 0
    while len(parts) < 4:  # magic, width, height, scale: whitespace separated
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        end = pos
        while end < len(data) and not data[end : end + 1].isspace():
            end += 1
        if end == pos:
            raise ValueError(f"{p}: not a PFM file (header ends after {len(parts)} fields)")
        parts.append(data[pos:end])
        pos = end
    pos += 1  # the single whitespace byte before the raster
    magic, width, height, scale = parts
    if magic not in (b"Pf", b"PF"):
        raise ValueError(f"{p}: not a PFM file (magic {magic!r}, expected b'Pf' or b'PF')")
    try:
        w, h, s = int(width), int(height), float(scale)
    except ValueError:
        raise ValueError(f"{p}: PFM header {b' '.join(parts)!r} is not 'magic w h scale'") from None
    channels = 3 if magic == b"PF" else 1
    count = w * h * channels
    dtype = np.dtype("<f4" if s < 0 else ">f4")
    if len(data) - pos < count * 4:
        raise ValueError(f"{p}: PFM raster is {len(data) - pos} bytes, expected {count * 4}")
    raster = np.frombuffer(data, dtype, count, pos).astype(np.float32)
    shape = (h, w, 3) if channels == 3 else (h, w)
    return np.ascontiguousarray(raster.reshape(shape)[::-1])


def write_pfm(path: Path | str, image: np.ndarray) -> None:
    """Write a float image as little-endian PFM (bottom row first, as the format says)."""
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 3 and img.shape[2] == 3:
        magic = b"PF"
    elif img.ndim == 2:
        magic = b"Pf"
    else:
        raise ValueError(f"image: expected (H, W) or (H, W, 3), got shape {img.shape}")
    h, w = img.shape[:2]
    header = magic + b"\n" + f"{w} {h}\n-1.0\n".encode()
    Path(path).write_bytes(header + img[::-1].astype("<f4").tobytes())


def load_truth(
    path: Path | str, kind: TruthKind = "disparity", png_scale: float | None = None
) -> np.ndarray:
    """A truth image as float32 with NaN where it is unknown.

    ``kind`` says what the file holds (disparity in px or depth in m). For a
    16-bit PNG, ``png_scale`` is the value of one count (default: 1/256 px
    for disparity, as KITTI; 0.001 m for depth, as rigsync's depth PNGs)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".pfm":
        values = read_pfm(p)
    elif suffix == ".npy":
        values = np.load(p, allow_pickle=False).astype(np.float32)
    elif suffix == ".png":
        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise ValueError(f"{p}: cannot be read as a PNG image")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise ValueError(
                f"{p}: expected a 16-bit single-channel PNG, got {raw.dtype} {raw.shape}"
            )
        scale = png_scale if png_scale is not None else (1 / 256 if kind == "disparity" else 1e-3)
        values = raw.astype(np.float32) * np.float32(scale)
        values[raw == 0] = np.nan
    else:
        raise ValueError(f"{p}: truth must be .pfm, .npy or .png, got {suffix or 'no suffix'!r}")
    if values.ndim != 2:
        raise ValueError(f"{p}: truth must be a single-channel image, got shape {values.shape}")
    with np.errstate(invalid="ignore"):
        values[~np.isfinite(values) | (values <= 0)] = np.nan
    return values


def load_mask(path: Path | str) -> np.ndarray:
    """An evaluation mask: pixels whose value is non-zero are evaluated (Middlebury's
    ``mask0nocc.png`` marks them 255)."""
    p = Path(path)
    raw = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    if raw is None:
        raise ValueError(f"{p}: cannot be read as a mask image")
    return raw > 0


def disparity_from_depth(depth: np.ndarray, fx: float, baseline_m: float, doffs: float = 0.0):
    """``d = f·B / Z - doffs`` (the inverse of :func:`depth.depth.disparity_to_depth`)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.float32(fx * baseline_m) / depth.astype(np.float32) - np.float32(doffs)
    d[~np.isfinite(d)] = np.nan
    return d


# -- metrics -------------------------------------------------------------------------------


def disparity_metrics(
    disparity: np.ndarray,
    truth: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    depth: np.ndarray | None = None,
    truth_depth: np.ndarray | None = None,
) -> dict[str, float]:
    """The module's metrics of ``disparity`` (px, NaN = none) against ``truth``
    (px, NaN = unknown), over ``mask`` (True = evaluated) where given. With
    ``depth`` and ``truth_depth`` (m) the median relative depth error too."""
    if disparity.shape != truth.shape:
        raise ValueError(f"disparity is {disparity.shape} but truth is {truth.shape}: expected one")
    evaluated = np.isfinite(truth)
    if mask is not None:
        if mask.shape != truth.shape:
            raise ValueError(f"mask is {mask.shape} but truth is {truth.shape}: expected one shape")
        evaluated &= mask
    n = int(evaluated.sum())
    err = np.abs(disparity[evaluated].astype(np.float64) - truth[evaluated])
    matched = np.isfinite(err)
    e = err[matched]
    nan = math.nan
    out = {
        "evaluated_px": float(n),
        "density": float(matched.sum()) / n if n else nan,
        "rmse_px": float(np.sqrt(np.mean(e * e))) if e.size else nan,
        "within_1px": float((e <= 1.0).sum()) / n if n else nan,
        "within_3px": float((e <= BAD_PX).sum()) / n if n else nan,
        "noise": float((e > BAD_PX).sum()) / e.size if e.size else nan,
        # Middlebury's bad 2.0: of the matched pixels, and of all (a hole is bad)
        "bad_2px": float((e > MIDDLEBURY_BAD_PX).sum()) / e.size if e.size else nan,
        "bad_2px_all": float(n - (e <= MIDDLEBURY_BAD_PX).sum()) / n if n else nan,
        "avg_err_px": float(np.mean(e)) if e.size else nan,
    }
    if depth is not None and truth_depth is not None:
        both = evaluated & np.isfinite(depth) & np.isfinite(truth_depth)
        rel = np.abs(depth[both] / truth_depth[both] - 1.0)
        out["depth_rel_err_median"] = float(np.median(rel)) if rel.size else nan
    return out


@dataclass(frozen=True)
class Reference:
    """A region (``w`` x ``h`` centred on pixel ``u, v`` of the rectified left
    view) whose distance was measured (tape, laser) as ``distance_m``."""

    u: int
    v: int
    distance_m: float
    w: int = 1
    h: int = 1
    label: str = ""


def read_references(path: Path | str) -> list[Reference]:
    """The rows of a reference CSV (header ``u,v,distance_m[,w,h][,label]``)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{p}: cannot read: {exc.strerror or exc}") from None
    rows = list(csv.DictReader(text.splitlines()))
    if not rows:
        raise ValueError(f"{p}: no rows (expected a header u,v,distance_m and one row per point)")
    missing = {"u", "v", "distance_m"} - set(rows[0])
    if missing:
        raise ValueError(f"{p}: columns {', '.join(sorted(missing))} missing, got {list(rows[0])}")
    refs = []
    for i, row in enumerate(rows, start=2):
        try:
            ref = Reference(
                int(row["u"]),
                int(row["v"]),
                float(row["distance_m"]),
                int(row.get("w") or 1),
                int(row.get("h") or 1),
                (row.get("label") or "").strip(),
            )
        except (TypeError, ValueError):
            raise ValueError(
                f"{p}:{i}: expected whole-number u, v, w, h and a distance_m, got {row}"
            ) from None
        if not (ref.distance_m > 0 and ref.w >= 1 and ref.h >= 1):
            raise ValueError(f"{p}:{i}: expected distance_m > 0 and w, h >= 1, got {row}")
        refs.append(ref)
    return refs


def _region(image: np.ndarray, ref: Reference) -> np.ndarray:
    h, w = image.shape[:2]
    x0, y0 = max(0, ref.u - ref.w // 2), max(0, ref.v - ref.h // 2)
    return image[y0 : min(h, y0 + ref.h), x0 : min(w, x0 + ref.w)]


def measure_references(
    disparity: np.ndarray, depth: np.ndarray, refs: Sequence[Reference]
) -> list[dict[str, Any]]:
    """Per reference: the median disparity (px) and depth (m) measured in its
    region (None where the region has none) and the depth error (m)."""
    out = []
    for ref in refs:
        d = _region(disparity, ref)
        z = _region(depth, ref)
        d_med = float(np.nanmedian(d)) if np.isfinite(d).any() else None
        z_med = float(np.nanmedian(z)) if np.isfinite(z).any() else None
        out.append(
            {
                "label": ref.label,
                "u": ref.u,
                "v": ref.v,
                "distance_m": ref.distance_m,
                "disparity_px": d_med,
                "depth_m": z_med,
                "depth_err_m": None if z_med is None else z_med - ref.distance_m,
            }
        )
    return out


# -- the sim rig's pair with its exact truth -------------------------------------------------


@dataclass
class SimPair:
    """The sim scene seen by the sim rig: views rendered as its cameras record
    them (one noise draw per :meth:`capture`), its exact calibration, and the
    true depth and disparity in the rectified left frame (NaN where nothing
    is hit); ``nonoccluded`` is False where the right camera cannot see the
    left's surface point (no true match exists there). ``right_gain`` scales
    the right camera's signal (before its noise), as a camera whose gain is
    not mirrored would: what ``match_histogram`` is for."""

    config: SimConfig
    calibration: StereoCalibration
    truth_depth: np.ndarray
    truth_disparity: np.ndarray
    nonoccluded: np.ndarray
    _views: tuple[SceneView, SceneView] = field(repr=False)
    _rng: np.random.Generator = field(repr=False)
    right_gain: float = 1.0

    def capture(self) -> tuple[np.ndarray, np.ndarray]:
        """One exposure: the cached static radiance, the sensor scale and fresh noise."""
        out = []
        for view, gain in zip(self._views, (1.0, self.right_gain), strict=True):
            radiance, _ = view.render(0.0)
            signal = radiance * np.float32(200.0 * gain)
            if self.config.noise_std > 0:
                noise = self._rng.normal(0.0, self.config.noise_std, signal.shape)
                signal = signal + noise.astype(np.float32)
            out.append(np.clip(signal + 0.5, 0, 255).astype(np.uint8))
        return out[0], out[1]


def render_sim(
    width: int = 752, height: int = 480, config: SimConfig | None = None, *, seed: int = 0
) -> SimPair:
    """The sim rig's scene (``SimConfig()`` by default: a box 4 m ahead, a wall
    at 12 m) at ``width`` x ``height``, with its truth rendered through the
    rectified cameras themselves, so it is exact per rectified pixel."""
    cfg = config or SimConfig()
    g = stereo_geometry(cfg, width, height)
    scene = Scene(cfg)
    views = (SceneView(scene, g.left, cfg.supersample), SceneView(scene, g.right, cfg.supersample))
    calib = StereoCalibration.of_geometry(g)
    r = calib.rectify()
    zeros = np.zeros(5)
    left_rect = PinholeCamera(r.P1[:3, :3].copy(), zeros, width, height, r.R1 @ g.left.R, g.left.C)
    right_rect = PinholeCamera(
        r.P2[:3, :3].copy(), zeros, width, height, r.R2 @ g.right.R, g.right.C
    )
    z_left = SceneView(scene, left_rect, 1).render(0.0)[1].astype(np.float32)
    z_right = SceneView(scene, right_rect, 1).render(0.0)[1].astype(np.float32)
    z_left[~np.isfinite(z_left)] = np.nan
    z_right[~np.isfinite(z_right)] = np.nan
    d_left = disparity_from_depth(z_left, r.fx, r.baseline_m, r.doffs)
    d_right = disparity_from_depth(z_right, r.fx, r.baseline_m, r.doffs)
    return SimPair(
        cfg,
        calib,
        z_left,
        d_left,
        nonoccluded_mask(d_left, d_right),
        views,
        np.random.default_rng(seed),
    )


def nonoccluded_mask(d_left: np.ndarray, d_right: np.ndarray, tol_px: float = 1.0) -> np.ndarray:
    """True where the left pixel's surface point is the one the right view sees:
    the right view's true disparity at ``u - d`` is within ``tol_px`` of ``d``
    (a nearer surface there hides it: a larger disparity)."""
    h, w = d_left.shape
    u = np.arange(w, dtype=np.float32)[None, :] - np.nan_to_num(d_left, nan=-1e6)
    ur = np.rint(u).astype(np.int64)
    inside = np.isfinite(d_left) & (ur >= 0) & (ur < w)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    partner = np.full((h, w), np.nan, dtype=np.float32)
    partner[inside] = d_right[rows[inside], ur[inside]]
    with np.errstate(invalid="ignore"):
        return inside & (np.abs(partner - d_left) <= tol_px)


# -- sweeps --------------------------------------------------------------------------------


def parse_param(text: str) -> tuple[str, list[Any]]:
    """``--param name=v1,v2,...`` as (name, values): whole numbers, numbers,
    true/false, null (or none) or words, the name checked against the
    ``matcher:`` keys."""
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not name or not values.strip():
        raise ValueError(f"--param {text!r}: expected name=value[,value...], e.g. block_size=5,13")
    if name not in MatcherParams.model_fields:
        known = ", ".join(MatcherParams.model_fields)
        raise ValueError(f"--param {text!r}: {name!r} is no matcher key (keys: {known})")
    out: list[Any] = []
    for raw in values.split(","):
        v = raw.strip()
        if not v:
            raise ValueError(f"--param {text!r}: an empty value")
        for conv in (int, float):
            try:
                out.append(conv(v))
                break
            except ValueError:
                continue
        else:
            # YAML's words: null leaves a key to its default rule (min_contrast: the noise gate)
            words = {"true": True, "false": False, "null": None, "none": None}
            out.append(words.get(v.lower(), v))
    return name, out


def combinations(grid: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """Every combination of the grid's values, the last parameter varying fastest."""
    names = list(grid)
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*grid.values())]


def matcher_for(base: Mapping[str, Any], combo: Mapping[str, Any]) -> MatcherParams:
    """The matcher of one combination (``base`` with ``combo`` over it); an
    invalid one raises ValueError naming the combination and the key."""
    try:
        return MatcherParams(**{**base, **combo})
    except ValidationError as exc:
        what = ", ".join(f"{k}={v}" for k, v in combo.items())
        reasons = "; ".join(
            f"{'.'.join(map(str, e['loc']))}: {error_message(e)}" for e in exc.errors()
        )
        raise ValueError(f"--param combination {what}: {reasons}") from None


@dataclass
class SweepSource:
    """Where a sweep's pairs come from: ``capture`` gives one raw pair (a sim
    exposure or the files read again); truth in the rectified left frame."""

    name: str
    calibration: StereoCalibration
    capture: Callable[[], tuple[np.ndarray, np.ndarray]]
    truth_disparity: np.ndarray | None = None
    truth_depth: np.ndarray | None = None
    mask: np.ndarray | None = None
    base_matcher: dict[str, Any] = field(default_factory=lambda: matcher_preset("uav"))
    roi: tuple[int, int, int, int] | str | None = "uav"


@dataclass
class Run:
    params: dict[str, Any]
    timings_ms: dict[str, float]
    metrics: dict[str, float]
    references: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "params": self.params,
            "timings_ms": self.timings_ms,
            "metrics": self.metrics,
        }
        if self.references:
            doc["references"] = self.references
        return doc


def _roi_mask(shape: tuple[int, int], roi: tuple[int, int, int, int]) -> np.ndarray:
    x, y, w, h = roi
    m = np.zeros(shape, dtype=bool)
    m[y : y + h, x : x + w] = True
    return m


def run_one(
    source: SweepSource,
    combo: Mapping[str, Any],
    *,
    repeat: int = 10,
    references: Sequence[Reference] = (),
    scan: ScanParams | None = None,
) -> Run:
    """One combination: a first pass (untimed: builds the maps and the matcher's
    threads) whose result is scored, then ``repeat`` timed passes, each
    capturing (or loading) a pair and processing it; the median per stage."""
    if repeat < 1:
        raise ValueError(f"--repeat: expected at least 1, got {repeat}")
    params = matcher_for(source.base_matcher, combo)
    samples: dict[str, list[float]] = {s: [] for s in STAGES}
    with Pipeline(source.calibration, params, source.roi, scan) as pipe:
        result = pipe.process(*source.capture())
        for _ in range(repeat):
            t0 = time.perf_counter()
            pair = source.capture()
            load_ms = (time.perf_counter() - t0) * 1e3
            timed = pipe.process(*pair)
            samples["load"].append(load_ms)
            for stage in STAGES[1:-1]:
                samples[stage].append(timed.timings_ms[stage])
            samples["total"].append(timed.timings_ms["total"] + load_ms)
    timings = {s: statistics.median(v) for s, v in samples.items()}
    metrics: dict[str, float] = {"valid_fraction": result.valid_fraction}
    if source.truth_disparity is not None:
        mask = _roi_mask(source.truth_disparity.shape, result.roi)
        if source.mask is not None:
            mask &= source.mask
        metrics.update(
            disparity_metrics(
                result.disparity,
                source.truth_disparity,
                mask,
                depth=result.depth,
                truth_depth=source.truth_depth,
            )
        )
    measured = measure_references(result.disparity, result.depth, references)
    errors = [abs(m["depth_err_m"]) for m in measured if m["depth_err_m"] is not None]
    if references:
        metrics["ref_depth_abs_err_m"] = float(np.mean(errors)) if errors else math.nan
        metrics["ref_found"] = len(errors) / len(references)
    return Run(dict(combo), timings, metrics, measured)


def sweep(
    source: SweepSource,
    grid: Mapping[str, Sequence[Any]],
    *,
    repeat: int = 10,
    references: Sequence[Reference] = (),
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
) -> list[Run]:
    """Every combination of ``grid``, validated before any is run (a bad one
    would otherwise fail the sweep half way); ``progress(done, total, combo)``
    after each run."""
    combos = combinations(grid)
    for combo in combos:
        matcher_for(source.base_matcher, combo)
    w, h = source.calibration.image_size
    for ref in references:
        if not (0 <= ref.u < w and 0 <= ref.v < h):
            name = f" {ref.label!r}" if ref.label else ""
            raise ValueError(
                f"reference{name} at u={ref.u}, v={ref.v}: outside the {w}x{h} rectified image"
            )
    runs = []
    for i, combo in enumerate(combos, start=1):
        runs.append(run_one(source, combo, repeat=repeat, references=references))
        if progress is not None:
            progress(i, len(combos), combo)
    return runs


def flat_row(run: Run) -> dict[str, Any]:
    """One CSV row of a run: ``params.<key>``, ``timings_ms.<stage>``, ``metrics.<name>``."""
    row: dict[str, Any] = {}
    for group in ("params", "timings_ms", "metrics"):
        for k, v in getattr(run, group).items():
            row[f"{group}.{k}"] = v
    return row


def csv_columns(runs: Iterable[Run]) -> list[str]:
    """Every column of the runs' rows, in first-seen order."""
    cols: dict[str, None] = {}
    for run in runs:
        for k in flat_row(run):
            cols.setdefault(k, None)
    return list(cols)

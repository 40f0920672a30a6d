"""Disparity-to-range curves for rigs without a metric calibration.

A catadioptric (mirror) panoramic rig has no single focal length or baseline,
so ``Z = f·B/d`` does not apply. Such rigs are ranged with a curve fitted to
reference points (disparity in pixels against a measured range in metres):

* ``inverse``: ``z = a / (d - d0)``. This is ``f·B/d`` with the product ``f·B``
  folded into ``a`` and a disparity offset ``d0`` absorbing a shifted
  principal point or a matcher's bias. Two parameters, so it extrapolates
  sanely and needs few points.
* ``double_exp``: ``z = a·e^(b·x) + c·e^(d·x)``, the empirical curve used for
  disparity-map pixel values (``x``) against range. Four parameters, so it
  bends to fit almost anything inside the fitted range and should not be
  trusted outside it.

Curves are stored in rigsync's versioned YAML (see :mod:`calibration.io`),
written atomically; a malformed file fails with the file and the key.
"""

from __future__ import annotations

import contextlib
import csv
import datetime as dt
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import yaml
from rigsync.drivers.version import version
from scipy.optimize import OptimizeWarning, curve_fit

from .formats import CalibrationFileError, atomic_write_text, read_yaml

__all__ = [
    "FORMAT_KEY",
    "FORMAT_VERSION",
    "MIN_POINTS",
    "MODELS",
    "PARAM_NAMES",
    "RangeCurve",
    "RangeModel",
    "fit_range_curve",
    "load_range_curve",
    "read_points_csv",
    "save_range_curve",
]

FORMAT_KEY = "rigsync_range_curve"
FORMAT_VERSION = 1

RangeModel = Literal["inverse", "double_exp"]

#: Parameter names per model, in the order ``RangeCurve.params`` holds them.
PARAM_NAMES: dict[str, tuple[str, ...]] = {
    "inverse": ("a", "d0"),
    "double_exp": ("a", "b", "c", "d"),
}
MODELS: tuple[str, ...] = tuple(PARAM_NAMES)

#: Fewest points each model can be fitted to: one per parameter. With exactly
#: that many the curve passes through every point and the residuals say
#: nothing, so give the inverse model 3 or more and the double exponential 5+.
MIN_POINTS: dict[str, int] = {"inverse": 2, "double_exp": 4}

#: Column names accepted by :func:`read_points_csv` (case-insensitive).
DISPARITY_COLUMNS: tuple[str, ...] = ("disparity", "disparity_px")
RANGE_COLUMNS: tuple[str, ...] = ("range_m", "range", "distance_m")


# --------------------------------------------------------------------------- models


def _inverse(d: np.ndarray, a: float, d0: float) -> np.ndarray:
    return a / (d - d0)


def _double_exp(x: np.ndarray, a: float, b: float, c: float, d: float) -> np.ndarray:
    return a * np.exp(b * x) + c * np.exp(d * x)


_FUNCS: dict[str, Callable[..., np.ndarray]] = {
    "inverse": _inverse,
    "double_exp": _double_exp,
}


def _check_model(model: str) -> None:
    if model not in PARAM_NAMES:
        raise ValueError(f"unknown range model {model!r}; expected one of {', '.join(MODELS)}")


@dataclass(frozen=True)
class RangeCurve:
    """A fitted disparity-to-range curve.

    ``params`` follow ``PARAM_NAMES[model]``. ``residuals_m`` are per fitted
    point, *measured minus predicted* in metres (positive: the curve reads
    short). ``disparity_min``/``disparity_max`` bound the points the curve was
    fitted on: outside them the curve is an extrapolation, which
    :meth:`range_m` still evaluates (callers decide) but :meth:`in_fitted_range`
    lets them mask.
    """

    model: str
    params: tuple[float, ...]
    residuals_m: tuple[float, ...]
    rms_m: float
    disparity_min: float
    disparity_max: float
    created_at: str | None = None

    def __post_init__(self) -> None:
        _check_model(self.model)
        names = PARAM_NAMES[self.model]
        if len(self.params) != len(names):
            raise ValueError(
                f"the {self.model} model takes {len(names)} parameters "
                f"({', '.join(names)}), got {len(self.params)}"
            )
        # Plain floats so the curve hashes, compares and dumps to YAML cleanly
        # whatever (numpy scalars, lists) the caller built it from.
        object.__setattr__(self, "params", tuple(float(p) for p in self.params))
        object.__setattr__(self, "residuals_m", tuple(float(r) for r in self.residuals_m))
        object.__setattr__(self, "rms_m", float(self.rms_m))
        object.__setattr__(self, "disparity_min", float(self.disparity_min))
        object.__setattr__(self, "disparity_max", float(self.disparity_max))

    @property
    def param_names(self) -> tuple[str, ...]:
        return PARAM_NAMES[self.model]

    def params_by_name(self) -> dict[str, float]:
        return dict(zip(self.param_names, self.params, strict=True))

    @property
    def max_abs_residual_m(self) -> float:
        return max((abs(r) for r in self.residuals_m), default=0.0)

    def range_m(self, disparity: npt.ArrayLike) -> np.ndarray:
        """Range in metres for each disparity, same shape as the input.

        float32 in gives float32 out (disparity maps are float32 and a float64
        copy of a full frame is wasted memory); any other input gives float64.
        The arithmetic is float64 either way. A disparity with no valid range
        gives NaN: NaN or infinite input, ``d <= d0`` for the inverse model
        (at or behind the pole the formula gives infinite or negative ranges),
        and any non-positive or overflowing prediction.
        """
        d_in = np.asarray(disparity)
        out_dtype = np.float32 if d_in.dtype == np.float32 else np.float64
        d = d_in.astype(np.float64, copy=False)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            z = _FUNCS[self.model](d, *self.params)
            valid = np.isfinite(d) & np.isfinite(z) & (z > 0)
            if self.model == "inverse":
                valid &= d > self.params[1]
        return np.where(valid, z, np.nan).astype(out_dtype, copy=False)

    def in_fitted_range(self, disparity: npt.ArrayLike) -> np.ndarray:
        """Boolean mask: disparities inside the range the curve was fitted on."""
        d = np.asarray(disparity, dtype=np.float64)
        return (d >= self.disparity_min) & (d <= self.disparity_max)

    def residuals_for(self, disparity: npt.ArrayLike, range_m: npt.ArrayLike) -> np.ndarray:
        """Measured minus predicted range (metres) for other points, e.g. a
        validation scene ranged with another sensor; same sign as
        ``residuals_m`` so the two can be compared."""
        d, z = _as_points(disparity, range_m)
        return z - self.range_m(d).astype(np.float64)

    def report(self) -> str:
        """Human-readable summary: the formula, parameters and the fit's
        residuals, for a calibration log or a CLI to print."""
        formula = {
            "inverse": "z = a / (d - d0)",
            "double_exp": "z = a*exp(b*x) + c*exp(d*x)",
        }[self.model]
        lines = [
            f"range curve: {self.model} ({formula})",
            "  " + ", ".join(f"{k} = {v:.6g}" for k, v in self.params_by_name().items()),
            f"  fitted on disparity {self.disparity_min:g} .. {self.disparity_max:g} px, "
            f"{len(self.residuals_m)} points",
            f"  rms residual {self.rms_m:.4f} m, max |residual| {self.max_abs_residual_m:.4f} m",
            "  residuals (measured - predicted, m): "
            + ", ".join(f"{r:+.4f}" for r in self.residuals_m),
        ]
        return "\n".join(lines)


# --------------------------------------------------------------------------- fitting


def _as_points(disparity: npt.ArrayLike, range_m: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Validate a set of (disparity, range) points; the messages name the
    offending index so a person can find the bad row in their table."""
    d = np.asarray(disparity, dtype=np.float64)
    z = np.asarray(range_m, dtype=np.float64)
    if d.ndim != 1 or z.ndim != 1:
        raise ValueError(
            f"disparity and range_m must be 1-D, got shapes {list(d.shape)} and {list(z.shape)}"
        )
    if d.size != z.size:
        raise ValueError(f"disparity and range_m differ in length: {d.size} vs {z.size}")
    for name, values in (("disparity", d), ("range_m", z)):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise ValueError(
                f"{name} must be finite; index {bad[0]} is {values[bad[0]]!r}"
                + (f" ({bad.size} non-finite values)" if bad.size > 1 else "")
            )
    bad = np.flatnonzero(z <= 0)
    if bad.size:
        raise ValueError(f"range_m must be positive; index {bad[0]} is {z[bad[0]]!r}")
    return d, z


def _curve_fit(
    model: str,
    func: Callable[..., np.ndarray],
    x: np.ndarray,
    z: np.ndarray,
    p0: Sequence[float],
    **kwargs: Any,
) -> np.ndarray:
    """``curve_fit`` with its failures (RuntimeError, OptimizeWarning,
    non-finite output) turned into one ValueError that names the model."""
    try:
        with warnings.catch_warnings():
            # An exact fit (as many points as parameters) leaves the
            # covariance undefined; that is not a failure of the fit.
            warnings.simplefilter("ignore", OptimizeWarning)
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                p, _ = curve_fit(func, x, z, p0=list(p0), maxfev=20000, **kwargs)
    except (RuntimeError, ValueError, FloatingPointError) as exc:
        raise ValueError(f"the {model} range model did not converge: {exc}") from None
    if not np.all(np.isfinite(p)):
        raise ValueError(f"the {model} range model did not converge: non-finite parameters {p}")
    return p


def _single_exp(x: np.ndarray, a: float, b: float) -> np.ndarray:
    return a * np.exp(b * x)


def _log_linear(x: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """Single exponential ``z = A·e^(B·x)`` by a straight line through
    ``(x, ln z)``: closed form, so it always gives the optimiser a start."""
    slope, intercept = np.polyfit(x, np.log(z), 1)
    return float(math.exp(intercept)), float(slope)


def _fit_inverse(d: np.ndarray, z: np.ndarray) -> tuple[float, ...]:
    # 1/z = d/a - d0/a is a straight line in d, so linear least squares gives
    # a start without guessing; curve_fit then minimises the error in metres,
    # which the line (an error in 1/z) does not.
    slope, intercept = np.polyfit(d, 1.0 / z, 1)
    if slope <= 0:
        raise ValueError(
            "the inverse range model needs range to fall as disparity grows; in these "
            f"points 1/range rises with disparity at slope {slope:.3g} <= 0"
        )
    a0 = 1.0 / slope
    d00 = -intercept / slope
    # d0 must stay below every fitted disparity, or some of the points would
    # sit at or behind the pole, where the model has no positive range.
    span = float(np.ptp(d)) or 1.0
    d0_max = float(d.min()) - 1e-6 * max(span, 1.0)
    d00 = min(d00, d0_max - 1e-3 * span)
    p = _curve_fit(
        "inverse",
        _inverse,
        d,
        z,
        p0=[a0, d00],
        bounds=([np.finfo(float).tiny, -np.inf], [np.inf, d0_max]),
        method="trf",
        x_scale="jac",
    )
    return tuple(float(v) for v in p)


def _fit_double_exp(x: np.ndarray, z: np.ndarray) -> tuple[float, ...]:
    # Work in u = (x - x0) / s so the exponents are O(1) whatever units the
    # pixel values come in; a·e^(b·x) = (a·e^(b·x0))·e^((b·s)·u), converted
    # back at the end.
    x0 = float(x.mean())
    s = float(np.ptp(x)) / 2.0
    if s == 0:
        raise ValueError("the double_exp range model needs points at more than one disparity")
    u = (x - x0) / s

    # Start from one exponential through all points, then split it in two.
    # The principled split is curve peeling: the slower-decaying term rules
    # where the faster one has died away, so an exponential through the far
    # half of the points estimates it, and the near half's remainder gives
    # the other term. Symmetric splits of the single exponential back it up.
    big_a, big_b = _log_linear(u, z)
    with contextlib.suppress(ValueError):  # keep the log-linear start if refining fails
        big_a, big_b = (
            float(v) for v in _curve_fit("double_exp", _single_exp, u, z, p0=[big_a, big_b])
        )
    starts: list[list[float]] = []
    order = np.argsort(u)
    n = u.size
    for lo_idx, hi_idx in ((order[: n // 2], order[n // 2 :]), (order[n // 2 :], order[: n // 2])):
        # hi_idx: the half where the slow term is taken to dominate.
        if hi_idx.size < 2 or np.ptp(u[hi_idx]) == 0:
            continue
        c0, d0 = _log_linear(u[hi_idx], z[hi_idx])
        rest = z[lo_idx] - c0 * np.exp(d0 * u[lo_idx])
        if lo_idx.size >= 2 and np.all(rest > 0) and np.ptp(u[lo_idx]) > 0:
            a0, b0 = _log_linear(u[lo_idx], rest)
        else:
            a0, b0 = 0.1 * big_a, big_b * 2.0 - 0.5
        starts.append([a0, b0, c0, d0])
    spread = max(abs(big_b), 0.5)
    for k in (0.5, 0.2, 1.0):
        starts.append([big_a / 2, big_b - k * spread, big_a / 2, big_b + k * spread])

    best: tuple[float, np.ndarray] | None = None
    errors: list[str] = []
    for p0 in starts:
        try:
            p = _curve_fit("double_exp", _double_exp, u, z, p0=p0)
        except ValueError as exc:
            errors.append(str(exc))
            continue
        with np.errstate(over="ignore", invalid="ignore"):
            sse = float(np.sum((z - _double_exp(u, *p)) ** 2))
        if np.isfinite(sse) and (best is None or sse < best[0]):
            best = (sse, p)
    if best is None:
        raise ValueError(
            f"the double_exp range model did not converge from any of {len(starts)} "
            f"starting points; last error: {errors[-1] if errors else 'none'}"
        )
    alpha, beta, gamma, delta = (float(v) for v in best[1])
    b, d = beta / s, delta / s
    a, c = alpha * math.exp(-b * x0), gamma * math.exp(-d * x0)
    # Canonical order, fast-changing term first, so the same data always give
    # the same parameter list (the model is symmetric in its two terms).
    if b > d:
        a, b, c, d = c, d, a, b
    return (a, b, c, d)


def fit_range_curve(
    disparity: npt.ArrayLike,
    range_m: npt.ArrayLike,
    model: RangeModel | str,
) -> RangeCurve:
    """Fit ``model`` to reference points: disparity (px, or disparity-map
    pixel value for ``double_exp``) against measured range (m).

    Least squares in metres, so the residuals are range errors a person can
    judge. Raises ValueError for an unknown model, too few points (inverse:
    2, double_exp: 4), mismatched lengths, non-finite values, non-positive
    ranges, or a fit that does not converge (the message names the model).
    """
    _check_model(model)
    d, z = _as_points(disparity, range_m)
    need = MIN_POINTS[model]
    if d.size < need:
        better = {"inverse": " (3 or more to see a residual)", "double_exp": ""}[model]
        raise ValueError(
            f"the {model} range model needs at least {need} points{better}, got {d.size}"
        )
    distinct = np.unique(d).size
    if distinct < need:
        raise ValueError(
            f"the {model} range model needs at least {need} distinct disparities, got {distinct}"
        )
    params = _fit_inverse(d, z) if model == "inverse" else _fit_double_exp(d, z)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        predicted = _FUNCS[model](d, *params)
    if not np.all(np.isfinite(predicted)) or np.any(predicted <= 0):
        raise ValueError(
            f"the {model} range model did not converge: the fitted curve gives no "
            "positive range at some of the fitted points"
        )
    residuals = z - predicted
    return RangeCurve(
        model=model,
        params=params,
        residuals_m=tuple(residuals.tolist()),
        rms_m=float(np.sqrt(np.mean(residuals**2))),
        disparity_min=float(d.min()),
        disparity_max=float(d.max()),
    )


# --------------------------------------------------------------------------- files


def save_range_curve(path: Path | str, curve: RangeCurve) -> None:
    """Write ``curve`` as versioned YAML, atomically, so a reader never sees
    a torn file. Floats are written at full precision and load back exactly."""
    doc: dict[str, Any] = {
        FORMAT_KEY: FORMAT_VERSION,
        "created_at": curve.created_at or dt.datetime.now(dt.UTC).isoformat(),
        "rigsync_version": version(),
        "model": curve.model,
        "params": curve.params_by_name(),
        "residuals": list(curve.residuals_m),
        "rms": curve.rms_m,
        "fitted_on": {
            "disparity_min": curve.disparity_min,
            "disparity_max": curve.disparity_max,
        },
    }
    atomic_write_text(path, yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))


def _number(path: Path, key: str, value: Any) -> float:
    # bool is an int to Python; "true" in a params block is a typo, not 1.0.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CalibrationFileError(path, key, f"expected a number, got {value!r}")
    if not math.isfinite(value):
        raise CalibrationFileError(path, key, f"expected a finite number, got {value!r}")
    return float(value)


def _mapping(path: Path, doc: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    if key not in doc:
        raise CalibrationFileError(path, key, "missing")
    value = doc[key]
    if not isinstance(value, Mapping):
        raise CalibrationFileError(path, key, f"expected a mapping, got {value!r}")
    return value


def load_range_curve(path: Path | str) -> RangeCurve:
    """Read a curve written by :func:`save_range_curve` (or by hand).

    Every problem raises CalibrationFileError naming the key: missing or
    wrong version, missing or unknown model, parameters of the wrong number,
    name or type, malformed residuals, rms or fitted_on.
    """
    path = Path(path)
    doc = read_yaml(path)
    if not isinstance(doc, dict) or FORMAT_KEY not in doc:
        raise CalibrationFileError(path, FORMAT_KEY, "missing: not a rigsync range curve file")
    if doc[FORMAT_KEY] != FORMAT_VERSION or isinstance(doc[FORMAT_KEY], bool):
        raise CalibrationFileError(
            path, FORMAT_KEY, f"expected version {FORMAT_VERSION}, got {doc[FORMAT_KEY]!r}"
        )

    if "model" not in doc:
        raise CalibrationFileError(path, "model", "missing")
    model = doc["model"]
    if not isinstance(model, str) or model not in PARAM_NAMES:
        raise CalibrationFileError(
            path, "model", f"expected one of {', '.join(MODELS)}, got {model!r}"
        )

    names = PARAM_NAMES[model]
    raw = _mapping(path, doc, "params")
    if set(raw) != set(names):
        got = ", ".join(str(k) for k in raw) or "none"
        raise CalibrationFileError(
            path,
            "params",
            f"the {model} model takes {len(names)} parameters ({', '.join(names)}), "
            f"got {len(raw)} ({got})",
        )
    params = tuple(_number(path, f"params.{n}", raw[n]) for n in names)
    if model == "inverse" and params[0] <= 0:
        raise CalibrationFileError(
            path, "params.a", f"expected a positive number for the inverse model, got {params[0]}"
        )

    if "residuals" not in doc:
        raise CalibrationFileError(path, "residuals", "missing")
    residuals = doc["residuals"]
    if not isinstance(residuals, list):
        raise CalibrationFileError(
            path, "residuals", f"expected a list of numbers, got {residuals!r}"
        )
    res = tuple(_number(path, f"residuals[{i}]", r) for i, r in enumerate(residuals))

    if "rms" not in doc:
        raise CalibrationFileError(path, "rms", "missing")
    rms = _number(path, "rms", doc["rms"])
    if rms < 0:
        raise CalibrationFileError(path, "rms", f"expected a number >= 0, got {rms}")

    fitted = _mapping(path, doc, "fitted_on")
    bounds = []
    for k in ("disparity_min", "disparity_max"):
        if k not in fitted:
            raise CalibrationFileError(path, f"fitted_on.{k}", "missing")
        bounds.append(_number(path, f"fitted_on.{k}", fitted[k]))
    if bounds[0] > bounds[1]:
        raise CalibrationFileError(
            path,
            "fitted_on",
            f"expected disparity_min <= disparity_max, got {bounds[0]} > {bounds[1]}",
        )

    created = doc.get("created_at")
    return RangeCurve(
        model=model,
        params=params,
        residuals_m=res,
        rms_m=rms,
        disparity_min=bounds[0],
        disparity_max=bounds[1],
        created_at=None if created is None else str(created),
    )


def read_points_csv(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """Reference points from a CSV: ``(disparity, range_m)`` as float64 arrays.

    The first non-comment line is a header naming a ``disparity`` column (px;
    ``disparity_px`` also accepted) and a range column in metres
    (``range_m``, ``range`` or ``distance_m``); other columns are ignored, so
    a note or a timestamp can ride along. ``#`` starts a comment, on its own
    line or after the values. Errors raise CalibrationFileError naming the
    line, as ``<path>: line N: ...``, because these files are typed by hand.
    """
    path = Path(path)
    try:
        # utf-8-sig: spreadsheets like to start the file with a BOM.
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise CalibrationFileError(path, None, "file not found") from None

    header: list[str] | None = None
    d_col = z_col = -1
    disparity: list[float] = []
    ranges: list[float] = []
    for lineno, raw_line in enumerate(text.splitlines(), start=1):
        line = raw_line.split("#", 1)[0].strip()
        if not line:
            continue
        fields = [f.strip() for f in next(csv.reader([line], skipinitialspace=True))]
        where = f"line {lineno}"
        if header is None:
            header = [f.lower() for f in fields]
            d_cols = [i for i, h in enumerate(header) if h in DISPARITY_COLUMNS]
            z_cols = [i for i, h in enumerate(header) if h in RANGE_COLUMNS]
            for kind, cols, accepted in (
                ("disparity", d_cols, DISPARITY_COLUMNS),
                ("range", z_cols, RANGE_COLUMNS),
            ):
                if not cols:
                    raise CalibrationFileError(
                        path,
                        where,
                        f"header needs a {kind} column named one of {', '.join(accepted)}; "
                        f"got {', '.join(fields)}",
                    )
                if len(cols) > 1:
                    raise CalibrationFileError(
                        path,
                        where,
                        f"header has more than one {kind} column: "
                        + ", ".join(fields[i] for i in cols),
                    )
            d_col, z_col = d_cols[0], z_cols[0]
            continue
        if len(fields) != len(header):
            raise CalibrationFileError(
                path, where, f"expected {len(header)} fields, got {len(fields)}"
            )
        values = []
        for col in (d_col, z_col):
            name, cell = header[col], fields[col]
            try:
                value = float(cell)
            except ValueError:
                raise CalibrationFileError(
                    path, where, f"{name}: expected a number, got {cell!r}"
                ) from None
            if not math.isfinite(value):
                raise CalibrationFileError(
                    path, where, f"{name}: expected a finite number, got {cell!r}"
                )
            values.append(value)
        if values[1] <= 0:
            raise CalibrationFileError(
                path, where, f"{header[z_col]}: expected a positive range, got {fields[z_col]!r}"
            )
        disparity.append(values[0])
        ranges.append(values[1])
    if header is None:
        raise CalibrationFileError(path, None, "no header line (expected e.g. 'disparity,range_m')")
    if not disparity:
        raise CalibrationFileError(path, None, "no data rows after the header")
    return np.asarray(disparity, dtype=np.float64), np.asarray(ranges, dtype=np.float64)

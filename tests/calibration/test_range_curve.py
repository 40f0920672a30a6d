"""Fitted disparity-to-range curves: the panoramic rig's published points, a
double exponential recovered from samples, files, CSV input, NaN handling."""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest
import yaml
from rigsync.calibration.io import CalibrationFileError
from rigsync.calibration.range_curve import (
    RangeCurve,
    fit_range_curve,
    load_range_curve,
    read_points_csv,
    save_range_curve,
)
from scipy.optimize import curve_fit, minimize_scalar

from .edits import edited_file_error

# The catadioptric panoramic rig's source table: six reference points...
PANO_DISPARITY = np.array([135, 153, 184, 171, 197, 216], dtype=np.float64)
PANO_RANGE = np.array([5.39, 4.05, 2.87, 3.28, 2.75, 2.06])
# ...and its test scene, ranged with a Kinect. The source reports 0.05-0.53 m
# errors for its own curve on this scene.
SCENE_DISPARITY = np.array([127, 140, 134, 109, 130], dtype=np.float64)
SCENE_RANGE = np.array([4.18, 3.42, 3.52, 4.29, 3.63])
SOURCE_MAX_ERROR_M = 0.53


def pano_curve() -> RangeCurve:
    return fit_range_curve(PANO_DISPARITY, PANO_RANGE, "inverse")


# --------------------------------------------------------------------------- optimality
# The fit minimises the sum of squared range errors in metres (least squares
# in metres, fit_range_curve's docstring). These helpers judge a returned
# optimum by that loss alone, with the models written out again here, so they
# hold for any correct fit and fail for one that stops short or minimises
# something else.


def inverse(d: np.ndarray, a: float, d0: float) -> np.ndarray:
    return a / (d - d0)


def double_exp(x: np.ndarray, a: float, b: float, c: float, d: float) -> np.ndarray:
    return a * np.exp(b * x) + c * np.exp(d * x)


Model = Callable[..., np.ndarray]


def sse(model: Model, x: np.ndarray, z: np.ndarray, params: Sequence[float]) -> float:
    return float(np.sum((z - model(x, *params)) ** 2))


def gradient_cosines(
    model: Model, x: np.ndarray, z: np.ndarray, params: Sequence[float]
) -> np.ndarray:
    """Per parameter, |J_i . r| / (|J_i| |r|): the loss's gradient, -2 J^T r,
    relative to its scale, with J_i the model's derivative by central finite
    differences. Zero at an interior least-squares optimum (the normal
    equations), whatever the units of the parameter or the size of the loss."""
    p = np.asarray(params, dtype=np.float64)
    r = z - model(x, *p)
    out = []
    for i in range(p.size):
        step = np.zeros_like(p)
        step[i] = 1e-6 * max(abs(p[i]), 1e-12)
        J = (model(x, *(p + step)) - model(x, *(p - step))) / (2 * step[i])
        out.append(abs(J @ r) / (np.linalg.norm(J) * np.linalg.norm(r)))
    return np.array(out)


def lowered_by(
    model: Model, x: np.ndarray, z: np.ndarray, params: Sequence[float]
) -> list[tuple[int, float]]:
    """The (parameter index, relative step) pairs whose step, taken on its
    own in either direction, lowers the loss below its value at ``params``."""
    p = np.asarray(params, dtype=np.float64)
    at = sse(model, x, z, p)
    lowered = []
    for i in range(p.size):
        for rel in (1e-2, 1e-3, 1e-4, -1e-4, -1e-3, -1e-2):
            q = p.copy()
            q[i] += rel * abs(p[i])
            if sse(model, x, z, q) < at * (1 - 1e-12):
                lowered.append((i, rel))
    return lowered


def assert_least_squares_optimum(
    model: Model, x: np.ndarray, z: np.ndarray, params: Sequence[float]
) -> None:
    assert np.all(gradient_cosines(model, x, z, params) < 1e-6)
    assert lowered_by(model, x, z, params) == []


def reference_inverse_fit(d: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """The inverse model's least-squares optimum found without curve_fit.

    For a fixed d0 the model is linear in a, so the best a has a closed form
    and the loss becomes a function of d0 alone (variable projection). That
    profile is scanned on a fine grid over every d0 below the smallest
    disparity (the range the model is defined on) and its minimum refined."""

    def best_a(d0: float) -> float:
        g = 1.0 / (d - d0)
        return float(g @ z / (g @ g))

    def profile(d0: float) -> float:
        return sse(inverse, d, z, (best_a(d0), d0))

    grid = np.linspace(d.min() - 50 * np.ptp(d), d.min() - 1e-3, 20001)
    k = int(np.argmin([profile(t) for t in grid]))
    assert 0 < k < grid.size - 1, "the profile's minimum is at the edge of the scan"
    d0 = float(minimize_scalar(profile, bracket=tuple(grid[k - 1 : k + 2]), tol=1e-12).x)
    return best_a(d0), d0


def reference_double_exp_fit(
    x: np.ndarray, z: np.ndarray, starts: Sequence[Sequence[float]]
) -> tuple[float, ...]:
    """The lowest-loss curve_fit (Levenberg-Marquardt, in raw x) from ``starts``."""
    fits = [curve_fit(double_exp, x, z, p0=list(s), maxfev=20000)[0] for s in starts]
    return tuple(min(fits, key=lambda p: sse(double_exp, x, z, p)))


# --------------------------------------------------------------------------- panoramic


def test_inverse_fit_to_the_panoramic_reference_points() -> None:
    curve = pano_curve()
    assert curve.model == "inverse" and curve.param_names == ("a", "d0")
    # The least-squares optimum: no gradient, no step that lowers the loss,
    # and the optimum an independent search finds.
    assert_least_squares_optimum(inverse, PANO_DISPARITY, PANO_RANGE, curve.params)
    ref = reference_inverse_fit(PANO_DISPARITY, PANO_RANGE)
    np.testing.assert_allclose(curve.params, ref, rtol=1e-6)
    # Residuals are measured minus predicted at those parameters, rms and max of them.
    ref_residuals = PANO_RANGE - inverse(PANO_DISPARITY, *ref)
    np.testing.assert_allclose(curve.residuals_m, ref_residuals, atol=1e-6)
    assert curve.rms_m == pytest.approx(np.sqrt(np.mean(ref_residuals**2)), abs=1e-6)
    assert curve.max_abs_residual_m == pytest.approx(np.abs(ref_residuals).max(), abs=1e-6)
    assert (curve.disparity_min, curve.disparity_max) == (135.0, 216.0)
    # Least squares in metres beats the linear 1/z start it began from.
    slope, intercept = np.polyfit(PANO_DISPARITY, 1 / PANO_RANGE, 1)
    start = (1 / slope) / (PANO_DISPARITY + intercept / slope)
    assert curve.rms_m < np.sqrt(np.mean((PANO_RANGE - start) ** 2))


def test_optimality_checks_reject_the_linear_start() -> None:
    """Control: the 1/z line's parameters, a fit that minimises the error in
    1/range rather than in metres, fail both checks the fits are held to."""
    slope, intercept = np.polyfit(PANO_DISPARITY, 1 / PANO_RANGE, 1)
    start = (1 / slope, -intercept / slope)
    assert np.all(gradient_cosines(inverse, PANO_DISPARITY, PANO_RANGE, start) > 0.1)
    assert lowered_by(inverse, PANO_DISPARITY, PANO_RANGE, start) != []


def test_inverse_recovers_noise_free_points() -> None:
    """Points on a known curve, in no particular order: the fit returns that curve."""
    d = np.random.default_rng(4).permutation(np.linspace(110.0, 230.0, 9))
    curve = fit_range_curve(d, inverse(d, 300.0, 80.0), "inverse")
    np.testing.assert_allclose(curve.params, (300.0, 80.0), rtol=1e-6)
    assert curve.rms_m < 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_inverse_fit_is_the_optimum_on_noisy_points(seed: int) -> None:
    rng = np.random.default_rng(seed)
    d = np.linspace(110.0, 230.0, 12)
    z = inverse(d, 300.0, 80.0) + rng.normal(0.0, 0.05, d.size)
    curve = fit_range_curve(d, z, "inverse")
    assert_least_squares_optimum(inverse, d, z, curve.params)
    np.testing.assert_allclose(curve.params, reference_inverse_fit(d, z), rtol=1e-6)


def test_panoramic_test_scene_cannot_meet_the_sources_error_bound() -> None:
    """The source's 0.53 m bound is NOT met, and cannot be by this model.

    Fitted to the six reference points, the inverse curve predicts the test
    scene 1.5-5.7 m too far (mean 2.7 m). This is the data, not the fit: the
    test scene has 134 px at 3.52 m while the reference table has 135 px at
    5.39 m, and 109-140 px at 3.4-4.3 m, nearer than the reference's 135 px.
    Any curve whose range falls as disparity grows must therefore be off by
    at least (5.39 - 3.52) / 2 = 0.935 m somewhere on the eleven points, even
    one that gives up fit on the reference table. So we pin the errors we
    measured instead of the source's bound.
    """
    curve = pano_curve()
    ref = reference_inverse_fit(PANO_DISPARITY, PANO_RANGE)
    predicted = curve.range_m(SCENE_DISPARITY)
    np.testing.assert_allclose(predicted, inverse(SCENE_DISPARITY, *ref), atol=1e-5)
    errors = np.abs(curve.residuals_for(SCENE_DISPARITY, SCENE_RANGE))
    np.testing.assert_allclose(errors, np.abs(SCENE_RANGE - predicted), atol=1e-12)
    assert np.all(predicted > SCENE_RANGE)  # every scene point predicted too far
    assert errors.max() <= 5.70  # measured bound (109 px, far below the fitted 135 px)
    assert errors.mean() == pytest.approx(2.710, abs=2e-3)
    assert np.all(errors > SOURCE_MAX_ERROR_M)  # every point misses the source's bound
    # Four of the five lie below the fitted 135-216 px (extrapolation), but
    # 140 px is inside it and still misses by 1.5 m.
    np.testing.assert_array_equal(
        curve.in_fitted_range(SCENE_DISPARITY), [False, True, False, False, False]
    )

    # The lower bound for ANY non-increasing curve g, over reference and scene
    # points together: a scene point (t, zt) and a reference point (di, zi)
    # with t <= di force g(t) >= g(di), so one of them is off by (zi - zt) / 2.
    bound = max(
        (zi - zt) / 2
        for t, zt in zip(SCENE_DISPARITY, SCENE_RANGE, strict=True)
        for di, zi in zip(PANO_DISPARITY, PANO_RANGE, strict=True)
        if t <= di
    )
    assert bound == pytest.approx(0.935)
    assert bound > SOURCE_MAX_ERROR_M


# --------------------------------------------------------------------------- double exp

# The double-exponential paper's own table (pixel value against 0.3-4.5 m)
# was not available, so the model is tested on samples of a known double
# exponential spanning that range: 4.50 m at pixel value 30, 0.30 m at 250.
TRUE_DOUBLE_EXP = (8.57, -0.03, 1.2, -0.0056)


def true_double_exp(x: np.ndarray) -> np.ndarray:
    a, b, c, d = TRUE_DOUBLE_EXP
    return a * np.exp(b * x) + c * np.exp(d * x)


def test_known_double_exponential_spans_the_papers_range() -> None:
    z = true_double_exp(np.array([30.0, 250.0]))
    np.testing.assert_allclose(z, [4.5, 0.3], atol=0.002)


def test_double_exp_recovers_noise_free_samples_exactly() -> None:
    x = np.linspace(30, 250, 12)
    curve = fit_range_curve(x, true_double_exp(x), "double_exp")
    np.testing.assert_allclose(curve.params, TRUE_DOUBLE_EXP, rtol=1e-6)
    assert curve.rms_m < 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_double_exp_recovers_the_curve_from_noisy_samples(seed: int) -> None:
    """25 points with 1 cm noise: the fitted curve stays within 3 cm of the
    true one everywhere in the fitted range (the worst of 200 seeds was
    2.7 cm), and its rms residual is about the noise level."""
    rng = np.random.default_rng(seed)
    x = np.linspace(30, 250, 25)
    z = true_double_exp(x) + rng.normal(0.0, 0.01, x.size)
    curve = fit_range_curve(x, z, "double_exp")
    grid = np.linspace(30, 250, 500)
    assert np.max(np.abs(curve.range_m(grid) - true_double_exp(grid))) < 0.03
    assert 0.004 < curve.rms_m < 0.016
    _, b, _, d = curve.params
    assert b <= d  # canonical order: the fast-decaying term first
    assert b == pytest.approx(-0.03, rel=0.25) and d == pytest.approx(-0.0056, rel=0.25)
    # The least-squares optimum, and no worse than an independent fit from
    # the truth and from starts 20 % off it; the same curve as that fit.
    assert_least_squares_optimum(double_exp, x, z, curve.params)
    a, b, c, d = TRUE_DOUBLE_EXP
    starts = [
        TRUE_DOUBLE_EXP,
        (1.2 * a, 0.8 * b, 0.8 * c, 1.2 * d),
        (0.8 * a, 1.2 * b, 1.2 * c, 0.8 * d),
    ]
    ref = reference_double_exp_fit(x, z, starts)
    assert sse(double_exp, x, z, curve.params) <= sse(double_exp, x, z, ref) * (1 + 1e-9)
    np.testing.assert_allclose(curve.range_m(grid), double_exp(grid, *ref), atol=1e-6)


def test_optimality_checks_reject_the_true_double_exp_on_noisy_samples() -> None:
    """Control: on noisy samples the true parameters are not the least-squares
    optimum, and both checks say so."""
    rng = np.random.default_rng(0)
    x = np.linspace(30, 250, 25)
    z = true_double_exp(x) + rng.normal(0.0, 0.01, x.size)
    assert np.max(gradient_cosines(double_exp, x, z, TRUE_DOUBLE_EXP)) > 0.01
    assert lowered_by(double_exp, x, z, TRUE_DOUBLE_EXP) != []


def test_double_exp_fits_unsorted_points_the_same() -> None:
    x = np.linspace(30, 250, 15)
    z = true_double_exp(x)
    order = np.random.default_rng(3).permutation(x.size)
    curve = fit_range_curve(x[order], z[order], "double_exp")
    np.testing.assert_allclose(curve.params, TRUE_DOUBLE_EXP, rtol=1e-6)


# --------------------------------------------------------------------------- range_m


def test_range_m_keeps_float32_and_maps_nan_to_nan() -> None:
    curve = pano_curve()
    a, d0 = curve.params
    disp = np.array([[150.0, np.nan], [d0, d0 - 5.0], [np.inf, 200.0]], dtype=np.float32)
    z = curve.range_m(disp)
    assert z.dtype == np.float32 and z.shape == disp.shape
    assert z[0, 0] == pytest.approx(a / (150.0 - d0), rel=1e-6)
    assert z[2, 1] == pytest.approx(a / (200.0 - d0), rel=1e-6)
    # NaN in, at the pole, behind the pole and infinite disparity: no range.
    assert np.isnan(z[0, 1]) and np.isnan(z[1, 0]) and np.isnan(z[1, 1]) and np.isnan(z[2, 0])


def test_range_m_other_dtypes_give_float64() -> None:
    curve = pano_curve()
    for disp in (np.array([150, 200], dtype=np.int32), [150.0, 200.0], 150.0):
        z = curve.range_m(disp)
        assert z.dtype == np.float64
    assert curve.range_m(150.0).shape == ()


def test_double_exp_range_m_nan_and_non_positive() -> None:
    curve = RangeCurve("double_exp", (1.0, -0.01, -2.0, -0.02), (0.0,), 0.0, 0.0, 100.0)
    z = curve.range_m(np.array([np.nan, 0.0, 1e6, -1e6], dtype=np.float32))
    assert z.dtype == np.float32
    # NaN in, a negative prediction (1 - 2 at x = 0), an underflow to 0 and
    # an overflow: none is a range.
    assert np.all(np.isnan(z))


def test_report_lists_params_and_residuals() -> None:
    """The report's figures, read back from its text, are the optimum's."""
    text = pano_curve().report()
    assert "range curve: inverse (z = a / (d - d0))" in text
    a, d0 = reference_inverse_fit(PANO_DISPARITY, PANO_RANGE)
    residuals = PANO_RANGE - inverse(PANO_DISPARITY, a, d0)
    number = r"([-+]?[0-9.]+(?:e[-+]?[0-9]+)?)"
    shown = re.search(rf"a = {number}, d0 = {number}", text)
    assert shown is not None, text
    assert float(shown[1]) == pytest.approx(a, rel=1e-5)
    assert float(shown[2]) == pytest.approx(d0, rel=1e-5)
    rms = re.search(rf"rms residual {number} m, max \|residual\| {number} m", text)
    assert rms is not None, text
    assert float(rms[1]) == pytest.approx(np.sqrt(np.mean(residuals**2)), abs=5e-5)
    assert float(rms[2]) == pytest.approx(np.abs(residuals).max(), abs=5e-5)
    listed = text.split("residuals (measured - predicted, m): ")[1].split(", ")
    np.testing.assert_allclose([float(r) for r in listed], residuals, atol=5e-5)
    assert all(r[0] in "+-" for r in listed)  # signed, so the direction of each error shows


# --------------------------------------------------------------------------- fit errors


@pytest.mark.parametrize(
    ("disparity", "range_m", "model", "message"),
    [
        ([150.0], [3.0], "inverse", "inverse range model needs at least 2 points"),
        ([1.0, 2.0, 3.0], [3.0, 2.0, 1.0], "double_exp", "double_exp range model needs at least 4"),
        ([150.0, 150.0, 150.0], [3.0, 3.1, 2.9], "inverse", "at least 2 distinct disparities"),
        ([150.0, 160.0], [3.0, 2.0, 1.0], "inverse", "differ in length: 2 vs 3"),
        ([150.0, np.nan, 170.0], [3.0, 2.5, 2.0], "inverse", "disparity must be finite; index 1"),
        ([150.0, 160.0, 170.0], [3.0, np.inf, 2.0], "inverse", "range_m must be finite; index 1"),
        ([150.0, 160.0, 170.0], [3.0, 0.0, 2.0], "inverse", "range_m must be positive; index 1"),
        ([150.0, 160.0, 170.0], [3.0, 2.5, -2.0], "inverse", "range_m must be positive; index 2"),
        ([[150.0, 160.0]], [[3.0, 2.5]], "inverse", "must be 1-D"),
        ([150.0, 160.0], [3.0, 2.5], "cubic", "unknown range model 'cubic'"),
        ([150.0, 160.0, 170.0], [2.0, 2.5, 3.0], "inverse", "needs range to fall"),
    ],
)
def test_fit_rejects_bad_input(disparity, range_m, model: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        fit_range_curve(disparity, range_m, model)


def test_fit_that_does_not_converge_names_the_model(monkeypatch) -> None:
    import rigsync.calibration.range_curve as rc

    def no_convergence(*args, **kwargs):
        raise RuntimeError("Optimal parameters not found: maxfev reached")

    monkeypatch.setattr(rc, "curve_fit", no_convergence)
    for model, n in (("inverse", 3), ("double_exp", 6)):
        x = np.linspace(120, 220, n)
        with pytest.raises(ValueError, match=f"the {model} range model did not converge"):
            fit_range_curve(x, 300 / (x - 80), model)


def test_inverse_fit_through_two_points_is_exact() -> None:
    curve = fit_range_curve([100.0, 200.0], [3.0, 1.0], "inverse")
    a, d0 = curve.params
    assert (a, d0) == (pytest.approx(150.0), pytest.approx(50.0))
    assert curve.rms_m < 1e-9


# --------------------------------------------------------------------------- files


def test_save_load_round_trip(tmp_path: Path) -> None:
    curve = pano_curve()
    path = tmp_path / "pano" / "range.yaml"
    save_range_curve(path, curve)
    back = load_range_curve(path)
    assert back.model == curve.model
    assert back.params == curve.params  # full precision, exactly
    assert back.residuals_m == curve.residuals_m and back.rms_m == curve.rms_m
    assert (back.disparity_min, back.disparity_max) == (135.0, 216.0)
    assert back.created_at is not None
    doc = yaml.safe_load(path.read_text())
    assert doc["rigsync_range_curve"] == 1
    assert doc["params"] == {"a": curve.params[0], "d0": curve.params[1]}
    assert doc["fitted_on"] == {"disparity_min": 135.0, "disparity_max": 216.0}
    for key in ("created_at", "rigsync_version", "residuals", "rms"):
        assert key in doc
    assert doc["created_at"].endswith("+00:00")  # ISO, UTC
    # Saving again keeps the original creation time.
    save_range_curve(path, back)
    assert load_range_curve(path).created_at == back.created_at
    assert [p.name for p in path.parent.iterdir()] == ["range.yaml"]  # no temp file left


def test_double_exp_round_trip(tmp_path: Path) -> None:
    x = np.linspace(30, 250, 10)
    curve = fit_range_curve(x, true_double_exp(x), "double_exp")
    path = tmp_path / "r.yaml"
    save_range_curve(path, curve)
    back = load_range_curve(path)
    assert back.params == curve.params and back.param_names == ("a", "b", "c", "d")
    grid = np.linspace(30, 250, 7)
    np.testing.assert_array_equal(back.range_m(grid), curve.range_m(grid))


def _set(key: str, value):
    return lambda d: d.__setitem__(key, value)


def _set_param(name: str, value):
    return lambda d: d["params"].__setitem__(name, value)


@pytest.mark.parametrize(
    ("edit", "key", "message"),
    [
        (_set("rigsync_range_curve", 9), "rigsync_range_curve", "expected version 1, got 9"),
        (lambda d: d.pop("model"), "model", "missing"),
        (
            _set("model", "cubic"),
            "model",
            "expected one of inverse, double_exp, got 'cubic'",
        ),
        (lambda d: d.pop("params"), "params", "missing"),
        (_set("params", [300.0, 80.0]), "params", "expected a mapping, got [300.0, 80.0]"),
        (
            _set_param("e", 1.0),
            "params",
            "the inverse model takes 2 parameters (a, d0), got 3 (a, d0, e)",
        ),
        (
            lambda d: d["params"].pop("d0"),
            "params",
            "the inverse model takes 2 parameters (a, d0), got 1 (a)",
        ),
        (
            _set("model", "double_exp"),
            "params",
            "the double_exp model takes 4 parameters (a, b, c, d), got 2 (a, d0)",
        ),
        (_set_param("d0", "eighty"), "params.d0", "expected a number, got 'eighty'"),
        (_set_param("a", True), "params.a", "expected a number, got True"),
        (_set_param("a", float("nan")), "params.a", "expected a finite number, got nan"),
        (
            _set_param("a", -1.0),
            "params.a",
            "expected a positive number for the inverse model, got -1.0",
        ),
        (lambda d: d.pop("residuals"), "residuals", "missing"),
        (_set("residuals", "small"), "residuals", "expected a list of numbers, got 'small'"),
        (
            lambda d: d["residuals"].__setitem__(2, "x"),
            "residuals[2]",
            "expected a number, got 'x'",
        ),
        (lambda d: d.pop("rms"), "rms", "missing"),
        (_set("rms", -0.1), "rms", "expected a number >= 0, got -0.1"),
        (lambda d: d.pop("fitted_on"), "fitted_on", "missing"),
        (
            lambda d: d["fitted_on"].pop("disparity_max"),
            "fitted_on.disparity_max",
            "missing",
        ),
        (
            lambda d: d["fitted_on"].__setitem__("disparity_min", "low"),
            "fitted_on.disparity_min",
            "expected a number, got 'low'",
        ),
        (
            lambda d: d["fitted_on"].__setitem__("disparity_min", 300.0),
            "fitted_on",
            "expected disparity_min <= disparity_max, got 300.0 > 216.0",
        ),
    ],
)
def test_malformed_files_name_the_key(tmp_path: Path, edit, key: str, message: str) -> None:
    path = tmp_path / "range.yaml"
    save_range_curve(path, pano_curve())
    error = edited_file_error(path, edit, load_range_curve)
    assert str(error) == f"{path}: {key}: {message}"
    assert error.key == key


def test_not_a_range_curve_file(tmp_path: Path) -> None:
    path = tmp_path / "x.yaml"
    path.write_text("rigsync_calibration: 1\n")
    with pytest.raises(CalibrationFileError, match="rigsync_range_curve: missing"):
        load_range_curve(path)
    path.write_text("model: [inverse\n")
    with pytest.raises(CalibrationFileError, match="not valid YAML"):
        load_range_curve(path)
    with pytest.raises(CalibrationFileError, match="file not found"):
        load_range_curve(tmp_path / "none.yaml")


# --------------------------------------------------------------------------- CSV


def test_read_points_csv(tmp_path: Path) -> None:
    path = tmp_path / "points.csv"
    path.write_text(
        "# panoramic rig, reference points\n"
        "\n"
        "Disparity, range_m, note\n"
        "135, 5.39, door\n"
        "153,4.05,  # trailing comment\n"
        "  # indented comment\n"
        '184, 2.87, "chair, left"\n',
        encoding="utf-8-sig",  # as a spreadsheet saves it, with a BOM
    )
    d, z = read_points_csv(path)
    assert d.dtype == np.float64 and z.dtype == np.float64
    np.testing.assert_array_equal(d, [135, 153, 184])
    np.testing.assert_array_equal(z, [5.39, 4.05, 2.87])


@pytest.mark.parametrize("column", ["range", "distance_m", "RANGE_M"])
def test_read_points_csv_accepts_range_aliases(tmp_path: Path, column: str) -> None:
    path = tmp_path / "p.csv"
    path.write_text(f"{column},disparity\n2.5,150\n2.0,170\n")
    d, z = read_points_csv(path)
    np.testing.assert_array_equal(d, [150, 170])
    np.testing.assert_array_equal(z, [2.5, 2.0])


def test_points_from_csv_fit_like_the_arrays(tmp_path: Path) -> None:
    path = tmp_path / "pano.csv"
    rows = "".join(f"{d:g},{z}\n" for d, z in zip(PANO_DISPARITY, PANO_RANGE, strict=True))
    path.write_text("disparity,range_m\n" + rows)
    curve = fit_range_curve(*read_points_csv(path), "inverse")
    assert curve.params == pytest.approx(pano_curve().params)


@pytest.mark.parametrize(
    ("text", "key", "message"),
    [
        (
            "# header next\ndisparity,range_m\n135,5.39\n153,far\n",
            "line 4",
            "range_m: expected a number, got 'far'",
        ),
        ("disparity,range_m\n1x5,5.39\n", "line 2", "disparity: expected a number, got '1x5'"),
        ("disparity,range_m\n135,nan\n", "line 2", "range_m: expected a finite number, got 'nan'"),
        ("disparity,range_m\n135,0\n", "line 2", "range_m: expected a positive range, got '0'"),
        ("disparity,range_m\n135\n", "line 2", "expected 2 fields, got 1"),
        (
            "\n\ndisp,range_m\n135,5.39\n",
            "line 3",
            "header needs a disparity column named one of disparity, disparity_px; "
            "got disp, range_m",
        ),
        (
            "disparity,z\n135,5.39\n",
            "line 1",
            "header needs a range column named one of range_m, range, distance_m; got disparity, z",
        ),
        (
            "disparity,range,range_m\n135,5.39,5.39\n",
            "line 1",
            "header has more than one range column: range, range_m",
        ),
    ],
)
def test_read_points_csv_errors_name_the_line(
    tmp_path: Path, text: str, key: str, message: str
) -> None:
    path = tmp_path / "p.csv"
    path.write_text(text)
    with pytest.raises(CalibrationFileError) as info:
        read_points_csv(path)
    assert str(info.value) == f"{path}: {key}: {message}"


def test_read_points_csv_empty_files(tmp_path: Path) -> None:
    path = tmp_path / "p.csv"
    path.write_text("# nothing yet\n\n")
    with pytest.raises(CalibrationFileError, match="no header line"):
        read_points_csv(path)
    path.write_text("disparity,range_m\n# rows to come\n")
    with pytest.raises(CalibrationFileError, match="no data rows"):
        read_points_csv(path)
    with pytest.raises(CalibrationFileError, match="file not found"):
        read_points_csv(tmp_path / "none.csv")

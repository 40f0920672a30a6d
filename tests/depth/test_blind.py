"""A blinded camera is not a clear road: uniform, black, saturated and
one-camera-blind pairs through the whole pipeline are flagged, carry no
depth, give NaN scans (REP 117: invalid, not +inf) and an ``unknown`` hint;
a normal sim pair is not flagged."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from rigsync.depth.obstacles import ObstacleParams, hint_for
from rigsync.depth.panoramic import PanoramicPipeline
from rigsync.depth.params import MatcherParams, ScanParams
from rigsync.depth.pipeline import Pipeline, Result
from rigsync.drivers.sim import SimConfig

from .test_accuracy import ROI, Rendered
from .test_panoramic import fitted
from .test_panoramic import pair as panoramic_pair


@functools.cache
def scene() -> tuple[Rendered, tuple[np.ndarray, np.ndarray]]:
    s = Rendered(SimConfig())
    return s, s.pair(0.0)


def uniform(value: int, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    _, (left, _) = scene()
    img = np.full(left.shape, float(value))
    if noise:
        img += np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def pairs() -> dict[str, tuple[tuple[np.ndarray, np.ndarray], str]]:
    """name -> (pair, what the reason must say)."""
    _, (left, right) = scene()
    return {
        "black": ((uniform(0), uniform(0)), "left view uniform"),
        "grey": ((uniform(128), uniform(128)), "left view uniform"),
        "saturated": ((uniform(255), uniform(255)), "left view uniform"),
        # a covered lens: dark, and the sensor's noise is all the "texture"
        "covered, sensor noise": ((uniform(3, 1.5, 1), uniform(3, 1.5, 2)), "left view uniform"),
        "right camera black": ((left, uniform(0)), "right view uniform"),
        "left camera black": ((uniform(0), right), "left view uniform"),
    }


def process(pipe: Pipeline, pair: tuple[np.ndarray, np.ndarray]) -> Result:
    return pipe.process(*pair, stamp_ns=7)


@pytest.mark.parametrize("name", list(pairs()))
def test_blind_pairs_are_flagged_and_say_nothing(name: str) -> None:
    s, _ = scene()
    pair, reason = pairs()[name]
    with Pipeline(s.calib, roi=ROI, obstacles=ObstacleParams()) as pipe:
        res = process(pipe, pair)
    assert res.blind is not None and res.blind.startswith(reason), res.blind
    assert res.valid_fraction == 0.0
    assert np.isnan(res.disparity_roi).all() and np.isnan(res.depth_roi).all()
    for scan in (res.horizontal, res.vertical):
        assert scan.ranges.size > 100 and np.isnan(scan.ranges).all()  # NaN, not +inf
    assert res.obstacles == []
    hint = hint_for(res.horizontal, ObstacleParams(), blind=res.blind)
    assert hint["action"] == "unknown" and res.blind in hint["reason"]
    # the scan alone says unknown too, for callers that do not pass the flag
    assert hint_for(res.horizontal, ObstacleParams())["action"] == "unknown"


def test_the_contrast_figures_name_the_blind_side() -> None:
    s, (left, _) = scene()
    res = Pipeline(s.calib, roi=ROI).process(left, uniform(0))
    assert res.contrast is not None
    c_left, c_right = res.contrast
    assert c_left > 5.0 and c_right == 0.0
    assert res.blind == "right view uniform (contrast 0.0 < 2)"


def test_a_normal_pair_is_not_flagged() -> None:
    s, pair = scene()
    res = Pipeline(s.calib, roi=ROI).process(*pair)
    assert res.blind is None
    assert res.contrast is not None and min(res.contrast) > 5.0
    assert res.valid_fraction > 0.9
    assert np.isfinite(res.horizontal.ranges).mean() > 0.95
    # the box at 4 m ahead and the wall at 12 m (inside the 15 m clear range)
    # block every way: a measured stop, not an unknown
    hint = hint_for(res.horizontal, ObstacleParams(), blind=res.blind)
    assert hint["action"] == "stop"
    assert hint["nearest_m"] == pytest.approx(4.0, rel=0.02)


def test_without_the_checks_a_black_pair_reads_as_a_dense_far_surface() -> None:
    """The control: the flags above are what stops a black pair from being
    read as free space (the issue's 99 % valid at 29.5 m)."""
    s, _ = scene()
    off = MatcherParams(min_contrast=0, blind_contrast=0, blind_valid_fraction=0)
    res = Pipeline(s.calib, off, ROI).process(uniform(0), uniform(0))
    assert res.blind is None
    assert res.valid_fraction > 0.9
    assert np.nanmedian(res.depth_roi) == pytest.approx(29.5, abs=0.1)
    assert hint_for(res.horizontal, ObstacleParams())["action"] == "steer"


def test_a_view_of_noise_is_blind_by_its_valid_share() -> None:
    """The right camera sends garbage with plenty of contrast: hardly anything
    matches, and that collapse is the flag."""
    s, (left, _) = scene()
    rng = np.random.default_rng(3)
    garbage = rng.integers(0, 256, left.shape).astype(np.uint8)
    res = Pipeline(s.calib, roi=ROI).process(left, garbage)
    assert res.contrast is not None and min(res.contrast) > 5.0
    assert res.blind is not None and res.blind.startswith("valid share ")
    assert res.blind.endswith("< 5 %")
    assert np.isnan(res.horizontal.ranges).all()


def test_untextured_pixels_are_invalid_and_far_texture_is_inf() -> None:
    """Per ray, REP 117: the covered left half of both views gives NaN rays;
    the textured wall at 12 m beyond a 10 m range_max gives +inf rays."""
    s, (left, right) = scene()
    a, b = left.copy(), right.copy()
    a[:, :376] = 0  # the left half of the image: the scan's positive angles
    b[:, :376] = 0
    res = Pipeline(s.calib, roi=ROI, scan=ScanParams(range_max=10.0)).process(a, b)
    assert res.blind is None  # half a view is still a view
    assert np.isnan(res.disparity_roi[:, :300]).all()
    deg = np.degrees(res.horizontal.angles)
    ranges = res.horizontal.ranges
    assert np.isnan(ranges[deg > 5.0]).all()
    assert np.isposinf(ranges[deg < -15.0]).all()  # the wall, seen, beyond range
    # the only open side is the wall's: steer there, never into the unknown half
    hint = hint_for(res.horizontal, ObstacleParams())
    assert hint["action"] == "steer" and hint["bearing_deg"] < -10.0
    # with the wall inside the clear range nothing is known to be free, and the
    # unknown half is not taken for blocked either
    near = Pipeline(s.calib, roi=ROI, scan=ScanParams(range_max=30.0)).process(a, b)
    hint = hint_for(near.horizontal, ObstacleParams())
    assert hint["action"] == "unknown" and hint["unknown_deg"] > 30.0


@pytest.mark.slow
def test_the_panoramic_pipeline_flags_blind_pairs_too() -> None:
    pipe, _ = fitted()
    top, bottom = panoramic_pair(4.0)
    fine = pipe.process(top, bottom)
    assert fine.blind is None and fine.valid_fraction > 0.4
    black = np.zeros_like(bottom)
    for pair in ((top, black), (black, black), (np.full_like(top, 255), top)):
        res = PanoramicPipeline(pipe.range_curve, vfov_deg=60.0).process(*pair)
        assert res.blind is not None and "uniform" in res.blind
        assert res.valid_fraction == 0.0
        assert np.isnan(res.horizontal.ranges).all() and np.isnan(res.vertical.ranges).all()
        assert hint_for(res.horizontal, ObstacleParams(), blind=res.blind)["action"] == "unknown"

"""The panoramic path on a simulated pair of equirectangular cameras mounted
one above the other: reference distances -> fitted curve -> range."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from rigsync.calibration.autorect import row_homographies
from rigsync.calibration.range_curve import fit_range_curve
from rigsync.depth.panoramic import PanoramicPipeline, rotate_in
from rigsync.drivers.sim import BoxConfig, EquirectCamera, Scene, SceneView, SimConfig

W, H, VFOV = 1920, 320, 60.0
HALF_BASELINE = 0.15  # metres above and below the rig's centre
BOX_ROWS, BOX_COLS = slice(150, 171), slice(945, 976)


@functools.cache
def pair(distance: float, tilt_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    cfg = SimConfig(ground=True, box=BoxConfig(x=(-0.6, 0.6), y=(-0.5, 0.5), z=distance))
    scene = Scene(cfg)
    rng = np.random.default_rng(int(distance * 10))
    out = []
    for y in (-HALF_BASELINE, HALF_BASELINE):
        cam = EquirectCamera(W, H, VFOV, np.array([0.0, y, 0.0]))
        radiance, _ = SceneView(scene, cam, 1).render(0.0)
        img = np.clip(radiance * 200 + rng.normal(0, 1.5, radiance.shape), 0, 255).astype(np.uint8)
        out.append(img)
    if tilt_px:  # the bottom camera's mount rolled: its image shifts sideways
        out[1] = np.roll(out[1], int(tilt_px), axis=1)
    return out[0], out[1]


def box_disparity(pipe: PanoramicPipeline, distance: float) -> float:
    res = pipe.process(*pair(distance))
    return float(np.nanmedian(res.disparity[BOX_ROWS, BOX_COLS]))


@functools.cache
def fitted() -> tuple[PanoramicPipeline, list[float]]:
    """As the panoramic rig was calibrated: targets at known distances, their
    disparities measured, the inverse model fitted."""
    provisional = fit_range_curve([10.0, 20.0, 40.0], [9.0, 4.5, 2.25], "inverse")
    probe = PanoramicPipeline(provisional, vfov_deg=VFOV)
    refs = [2.0, 3.0, 5.0, 8.0]
    disp = [box_disparity(probe, z) for z in refs]
    curve = fit_range_curve(disp, refs, "inverse")
    return PanoramicPipeline(curve, vfov_deg=VFOV), disp


@pytest.mark.slow
def test_disparity_is_vertical_parallax() -> None:
    _, disp = fitted()
    px_per_rad = H / np.radians(VFOV)
    for z, d in zip([2.0, 3.0, 5.0, 8.0], disp, strict=True):
        assert d == pytest.approx(2 * HALF_BASELINE / z * px_per_rad, rel=0.05)


@pytest.mark.parametrize("distance", [2.5, 4.0, 6.0])
@pytest.mark.slow
def test_fitted_curve_gives_the_range(distance: float) -> None:
    pipe, _ = fitted()
    res = pipe.process(*pair(distance))
    assert np.nanmedian(res.depth[BOX_ROWS, BOX_COLS]) == pytest.approx(distance, rel=0.04)
    # the horizontal scan covers the whole circle, the box dead ahead at azimuth 0
    scan = res.horizontal
    assert scan.angle_min == pytest.approx(-np.pi, abs=0.01)
    assert scan.angle_max == pytest.approx(np.pi, abs=0.01)
    assert scan.range_at(0.0) == pytest.approx(distance, rel=0.04)


@pytest.mark.slow
def test_row_homographies_straighten_a_rolled_pair() -> None:
    pipe, _ = fitted()
    top, bottom = pair(4.0, tilt_px=3.0)
    h_top, h_bottom, before, after = row_homographies(rotate_in(top), rotate_in(bottom))
    assert before.error_px > 2.0 and after.error_px < 0.5
    fixed = PanoramicPipeline(pipe.range_curve, vfov_deg=VFOV, homographies=(h_top, h_bottom))
    res = fixed.process(top, bottom)
    assert np.nanmedian(res.depth[BOX_ROWS, BOX_COLS]) == pytest.approx(4.0, rel=0.05)

"""The refinement of depth.refine: the noise-aware texture gate on synthetic
noise levels, the left-right check and row hole filling, against what each
is defined to do."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from rigsync.depth.matcher import Matcher
from rigsync.depth.params import MatcherParams
from rigsync.depth.refine import fill_rows, left_right_check, noise_level, untextured
from rigsync.depth.texture import local_contrast

H, W, SHIFT = 240, 320, 12  # a fronto-parallel plane 12 px of disparity away
PARAMS = dict(min_disparity=0, num_disparities=32, block_size=5, strips=1)


def texture(seed: int, blur: float, contrast: float) -> np.ndarray:
    """A random texture wide enough for the shift: white noise, blurred (so it
    carries low frequencies, as a surface does), scaled to ``contrast`` grey
    levels of standard deviation around 128; float, not yet quantised."""
    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.normal(0, 1, (H, W + SHIFT)), (0, 0), blur)
    return 128 + t * (contrast / t.std())


def plane_pair(tex: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left and right views of the textured plane: the right view sees each
    point SHIFT px further left."""
    q = np.clip(np.rint(tex), 0, 255).astype(np.uint8)
    return q[:, :W].copy(), q[:, SHIFT:].copy()


def with_noisy_region(
    pair: tuple[np.ndarray, np.ndarray], region: np.ndarray, sigma: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Both views with ``region`` replaced by uniform grey plus white noise of
    ``sigma`` grey levels, drawn apart for each view, as two sensors would."""
    rng = np.random.default_rng(seed)
    out = []
    for view in pair:
        v = view.copy()
        v[region] = np.clip(np.rint(128 + rng.normal(0, sigma, int(region.sum()))), 0, 255)
        out.append(v)
    return out[0], out[1]


def disparity(pair: tuple[np.ndarray, np.ndarray], **changes: object) -> np.ndarray:
    with Matcher(MatcherParams(**{**PARAMS, **changes})) as m:
        return m.compute(*pair)


def test_the_high_pass_reads_white_noise_at_its_level() -> None:
    rng = np.random.default_rng(3)
    for sigma in (0.5, 1.0, 4.0):
        view = 128 + rng.normal(0, sigma, (H, W)).astype(np.float32)
        assert np.median(noise_level(view, 5)) == pytest.approx(sigma, rel=0.1)


def test_the_gate_reads_views_of_any_memory_layout() -> None:
    """A column slice, a transposed (panoramic) view and a BGR view gate as
    their contiguous grey copies do."""
    region = np.zeros((H, W), bool)
    region[:, W // 2 :] = True
    left, _ = with_noisy_region(plane_pair(texture(1, 1.0, 12.0)), region, 1.0, seed=5)
    wide = np.ascontiguousarray(np.hstack([left[:, :7], left, left[:, :7]]))
    views = {
        "slice": wide[:, 7 : 7 + W],
        "transposed": np.ascontiguousarray(left.T).T,
        "bgr": cv2.cvtColor(left, cv2.COLOR_GRAY2BGR),
    }
    want = untextured(left, local_contrast(left, 5), 5, 1.3)
    assert 0.3 < want.mean() < 0.7  # the noisy half, and not the textured one
    for name, view in views.items():
        got = untextured(view, local_contrast(view, 5), 5, 1.3)
        assert np.array_equal(got, want), name


@pytest.mark.parametrize(("lr_check", "mode"), [(True, "3way"), (True, "sgbm"), (False, "sgbm")])
@pytest.mark.parametrize("sigma", [0.5, 1.0, 2.0, 4.0, 8.0])
@pytest.mark.parametrize("shape", ["half", "square"])
def test_a_uniform_noisy_region_stays_without_disparity(
    sigma: float, shape: str, lr_check: bool, mode: str
) -> None:
    """Whatever the noise level, at most 2 % of the region gets a disparity,
    and the textured rest keeps its depth: as rigsync depth matches (3way,
    with the left-right check), and as a running sim rig does (sgbm, without)."""
    region = np.zeros((H, W), bool)
    if shape == "half":
        region[:, W // 2 :] = True
    else:
        region[60:180, 100:220] = True
    pair = with_noisy_region(plane_pair(texture(1, 1.0, 12.0)), region, sigma, seed=int(sigma * 10))
    d = disparity(pair, lr_check=lr_check, mode=mode)
    assert np.isfinite(d[region]).mean() <= 0.02
    rest = ~cv2.dilate(region.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    rest[:, : PARAMS["num_disparities"]] = False  # the left edge band is its own case
    ok = np.isfinite(d[rest])
    assert ok.mean() > 0.9
    assert (np.abs(d[rest][ok] - SHIFT) <= 1.0).mean() > 0.99


def test_a_fixed_threshold_cannot_serve_faint_texture_and_noise_alike() -> None:
    """Faint texture and noise of the same spread (1.5 grey levels): the gate
    keeps the first and removes the second; a fixed threshold of 2.0 (the old
    default) loses the texture, one of 1.0 lets the noise through (the gates
    alone: no left-right check, no filling)."""
    faint = plane_pair(texture(2, 2.0, 1.5))
    noise = with_noisy_region(faint, np.ones((H, W), bool), 1.5, seed=5)
    body = (slice(None), slice(PARAMS["num_disparities"], None))

    def density(pair: tuple[np.ndarray, np.ndarray], **changes: object) -> float:
        d = disparity(pair, lr_check=False, fill_gap=0, **changes)
        return float(np.isfinite(d[body]).mean())

    assert density(faint) > 0.9
    assert density(noise) < 0.02
    assert density(faint, min_contrast=2.0) < 0.5
    assert density(noise, min_contrast=1.0) > 0.1


def test_min_contrast_overrides_the_noise_gate_as_a_fixed_threshold() -> None:
    pair = plane_pair(texture(4, 1.0, 6.0))
    c = local_contrast(pair[0], 5)
    threshold = float(np.percentile(c, 40))
    d = disparity(pair, min_contrast=threshold, lr_check=False, fill_gap=0)
    assert not np.isfinite(d[c < threshold]).any()
    assert np.isfinite(d[c >= threshold]).mean() > 0.5
    # and 0 turns every gate off: a uniform noisy view is matched
    noise = with_noisy_region(pair, np.ones((H, W), bool), 1.0, seed=6)
    assert np.isfinite(disparity(noise, min_contrast=0.0, lr_check=False)).mean() > 0.1


def test_a_faint_patch_inside_texture_is_not_gated() -> None:
    """SGBM fills a small flat patch from its textured borders correctly, so
    the gate leaves it: only large uniform regions are untextured."""
    view = np.clip(texture(7, 1.0, 10.0)[:, :W], 0, 255).astype(np.float32)
    view[100:106, 150:156] = 128.0
    mask = untextured(view, local_contrast(view, 5), 5, 1.3)
    assert not mask[100:106, 150:156].any()
    region = np.zeros((H, W), bool)
    region[60:180, 100:220] = True
    view[region] = 128.0
    mask = untextured(view, local_contrast(view, 5), 5, 1.3)
    assert mask[region].mean() > 0.99  # the rim included
    assert mask[~region].mean() < 0.03


def test_a_flat_patch_four_blocks_wide_keeps_its_disparity() -> None:
    """A flat 20x20 patch of a textured plane (a label, a painted panel) is
    matched right from its borders; the gate's neighbourhood, five blocks
    wide, leaves it to SGBM (three blocks would have gated its middle)."""
    tex = texture(3, 1.0, 10.0)
    tex[110:130, 150:170] = 128.0  # on the surface: both views see it, shifted
    pair = plane_pair(tex)
    mask = untextured(pair[0], local_contrast(pair[0], 5), 5, 1.3)
    assert not mask[110:130, 150:170].any()
    d = disparity(pair, lr_check=True)[110:130, 150:170]
    assert (np.abs(d - SHIFT) <= 1).mean() > 0.95


def test_the_left_right_check_keeps_only_pixels_that_map_back() -> None:
    left = np.array([[np.nan, 2.0, 2.0, 2.0, 3.0, 1.0]], np.float32)
    right = np.array([[2.0, 2.0, 2.6, 9.0, 2.0, 2.0]], np.float32)
    left_right_check(left, right, 0.5)
    # x=1: partner -1, outside: unchecked; x=2: right[0]=2 agrees; x=3: right[1]=2
    # agrees; x=4 (d 3): right[1]=2 is 1 px off; x=5 (d 1): right[4]=2 is 1 px off
    assert np.array_equal(np.isfinite(left), [[False, True, True, True, False, False]])
    assert left[0, 3] == 2.0  # kept values are untouched


def test_the_check_removes_what_an_occlusion_leaves() -> None:
    """A foreground strip in front of the plane: the background it hides in
    the right view has no partner; the check leaves fewer false matches."""
    tex = texture(8, 1.0, 12.0)
    front = np.clip(np.rint(texture(9, 1.0, 12.0)), 0, 255).astype(np.uint8)
    left, right = plane_pair(tex)
    left[:, 150:190] = front[:, 150:190]
    right[:, 150 - 24 : 190 - 24] = front[:, 150:190]  # 24 px of disparity
    truth = np.full((H, W), float(SHIFT))
    truth[:, 150:190] = 24
    body = (slice(None), slice(PARAMS["num_disparities"], None))

    def bad(**changes: object) -> int:
        d = disparity((left, right), fill_gap=0, **changes)[body]
        return int((np.abs(d - truth[body]) > 2).sum())  # NaN compares False

    assert bad(lr_check=True) < 0.7 * bad(lr_check=False)


def test_row_gaps_take_the_farther_neighbour_and_long_ones_stay() -> None:
    n = np.nan
    d = np.array(
        [
            [40, 40, 10, n, n, n, 20, 30],  # a 3 px gap between 10 and 20
            [40, 40, 10, n, n, n, n, 20],  # 4 px: longer than the gap allowed
        ],
        np.float32,
    )
    fill_rows(d, 3, first_column=100, block_size=5)
    assert d[0].tolist() == [40, 40, 10, 10, 10, 10, 20, 30]
    assert np.isnan(d[1, 3:7]).all()


def test_the_left_edge_takes_the_first_disparity_only_where_partners_are_out_of_view() -> None:
    n = np.nan
    d = np.array(
        [
            [n, n, n, n, n, n, 7.5, 7.5],  # column 6, d 7.5: its left neighbours' partners are out
            [n, n, n, n, n, n, 2.0, 2.0],  # d 2 at column 6: they could have been matched
            [n] * 8,  # nothing to extend
        ],
        np.float32,
    )
    fill_rows(d, 2, first_column=0, block_size=5)
    assert d[0].tolist()[2:] == [7.5] * 6  # 2 * gap = 4 px, no further
    assert np.isnan(d[0, :2]).all()
    assert np.isnan(d[1, :6]).all() and np.isnan(d[2]).all()

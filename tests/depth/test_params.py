"""The matcher defaults of each rig kind, from one place, as the DESIGN
table states them; the texture and blindness fields' checks."""

from __future__ import annotations

import pytest
from pydantic import ValidationError
from rigsync.depth import params as P
from rigsync.depth.params import MatcherParams, matcher_preset
from rigsync.rig.config import kind_matcher_defaults

# The DESIGN table, written out here rather than read from the code under test.
UAV = {
    "algorithm": "sgbm",
    "mode": "sgbm",  # full DP off
    "min_disparity": 3,
    "num_disparities": 64,
    "block_size": 5,
    "p1_value": 10 * 1 * 5 * 5,
    "p2_value": 32 * 1 * 5 * 5,
    "disp12_max_diff": 1,
    "pre_filter_cap": 63,
    "uniqueness_ratio": 10,
    "speckle_window_size": 125,
    "speckle_range": 1,
}
ZED = {"algorithm": "bm", "block_size": 21, "num_disparities": 64}
PANORAMIC = {
    "algorithm": "sgbm",
    "mode": "hh",  # full DP
    "min_disparity": -39,
    "num_disparities": 96,
    "block_size": 5,
    "p1_value": 432,
    "p2_value": 1728,
    "uniqueness_ratio": 10,
    "speckle_window_size": 100,
    "speckle_range": 2,
}


@pytest.mark.parametrize(
    ("kind", "table"),
    [
        ("ueye_pair", UAV),
        ("sim", UAV),
        ("uvc_pair", UAV),
        ("zed", ZED),
        ("panoramic_pair", PANORAMIC),
    ],
)
def test_each_kind_starts_from_its_design_values(kind: str, table: dict) -> None:
    p = MatcherParams(**kind_matcher_defaults(kind))
    assert {k: getattr(p, k) for k in table} == table


def test_defaults_are_fresh_copies_and_partial_blocks_merge_over_them() -> None:
    d = matcher_preset("zed")
    d["block_size"] = 7
    assert matcher_preset("zed")["block_size"] == 21  # the one place is not mutated
    merged = MatcherParams(**{**matcher_preset("zed"), "num_disparities": 128})
    assert (merged.algorithm, merged.block_size, merged.num_disparities) == ("bm", 21, 128)


def test_unknown_presets_and_kinds_are_named_with_those_there_are() -> None:
    with pytest.raises(
        ValueError, match=r"no matcher preset 'stereo' \(presets: uav, zed, panoramic\)"
    ):
        matcher_preset("stereo")
    with pytest.raises(ValueError, match=r"rig kind 'stereo' has no family \(kinds: .*sim"):
        kind_matcher_defaults("stereo")


def test_the_old_names_are_the_same_values() -> None:
    assert matcher_preset("uav") == P.UAV_MATCHER
    assert matcher_preset("zed") == P.ZED_MATCHER
    assert matcher_preset("panoramic") == P.PANORAMIC_MATCHER
    assert matcher_preset("uav") == P.UAV_MATCHER


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("min_contrast", -1.0, "greater than or equal to 0"),
        ("blind_contrast", 300.0, "less than or equal to 255"),
        ("blind_valid_fraction", 1.5, "less than or equal to 1"),
    ],
)
def test_texture_fields_are_checked(field: str, value: float, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        MatcherParams(**{field: value})

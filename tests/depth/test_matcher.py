"""The matcher's strips: rows matched in parallel must give what one OpenCV
call gives, and the strip count must follow the mode and the cores."""

from __future__ import annotations

import functools
import gc
import itertools
import threading

import cv2
import numpy as np
import pytest
from pydantic import ValidationError
from rigsync.depth.cores import CoreShare
from rigsync.depth.matcher import Matcher, plan_strips
from rigsync.depth.params import PANORAMIC_MATCHER, UAV_MATCHER, ZED_MATCHER, MatcherParams
from rigsync.depth.pipeline import Pipeline
from rigsync.drivers.sim import SimConfig

from tests.waiting import wait_until

from .test_accuracy import ROI, Rendered


@functools.cache
def rectified_band() -> tuple[np.ndarray, np.ndarray]:
    scene = Rendered(SimConfig())
    rectifier = Pipeline(scene.calib, roi=ROI).rectifier
    assert rectifier is not None
    return rectifier.rectify(*scene.pair(0.0), rows=(ROI[1], ROI[1] + ROI[3]))


def band_disparity(**changes: object) -> np.ndarray:
    left, right = rectified_band()
    params = MatcherParams(**{**UAV_MATCHER, **changes})
    with Matcher(params) as m:
        return m.compute_band(left, right, 0, left.shape[1])


def differing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return ~((a == b) | (np.isnan(a) & np.isnan(b)))


@pytest.mark.parametrize("mode", ["sgbm", "hh"])
@pytest.mark.parametrize("left_edge", ["pad", "none"])
@pytest.mark.slow
def test_two_strips_give_what_one_opencv_call_gives(mode: str, left_edge: str) -> None:
    one = band_disparity(mode=mode, left_edge=left_edge, strips=1)
    two = band_disparity(mode=mode, left_edge=left_edge, strips=2)
    assert np.isfinite(one).mean() > 0.8
    assert not differing(one, two).any()


@pytest.mark.slow
def test_the_overlap_is_what_makes_strips_exact() -> None:
    """Without the warm-up rows, the rows below the split start their paths
    from nothing and come out different: the test above could fail."""
    one = band_disparity(strips=1)
    bare = band_disparity(strips=2, strip_overlap=0)
    rows = np.nonzero(differing(one, bare).any(axis=1))[0]
    split = plan_strips(one.shape[0], 2, MatcherParams(**UAV_MATCHER, strip_overlap=0))[1]
    assert rows.size > 0
    assert rows.min() >= split.out_start  # the first strip is exact by construction


def test_a_narrowed_range_reaches_every_strip() -> None:
    left, right = rectified_band()
    with Matcher(MatcherParams(**UAV_MATCHER, strips=2)) as m:
        m.compute_band(left, right, 0, left.shape[1])
        m.set_num_disparities(32)
        narrowed = m.compute_band(left, right, 0, left.shape[1])
    assert not differing(narrowed, band_disparity(num_disparities=32, strips=1)).any()


@pytest.mark.parametrize("mode", ["sgbm", "hh"])
@pytest.mark.parametrize("rows", [240, 241, 1920])
@pytest.mark.parametrize("strips", [2, 3, 8])
def test_strip_plans_cover_every_row_once_with_their_context(
    mode: str, rows: int, strips: int
) -> None:
    p = MatcherParams(**{**UAV_MATCHER, "mode": mode})
    plan = plan_strips(rows, strips, p)
    assert plan[0].out_start == 0 and plan[-1].out_stop == rows
    for a, b in itertools.pairwise(plan):
        assert a.out_stop == b.out_start
    tail = p.block_size // 2 + 2
    for i, s in enumerate(plan):
        assert 0 <= s.start <= s.out_start < s.out_stop <= s.stop <= rows
        if i > 0:
            assert s.out_start - s.start == p.strip_overlap + tail
        if i < len(plan) - 1:
            assert s.stop - s.out_stop == tail + (p.strip_overlap if mode == "hh" else 0)
    work = [s.stop - s.start for s in plan]
    assert max(work) - min(work) <= 1  # equal work, so no strip waits on another


def test_short_bands_use_fewer_strips() -> None:
    """A strip that would keep fewer rows than it recomputes is not worth it."""
    p = MatcherParams(**UAV_MATCHER)
    assert len(plan_strips(240, 8, p)) == 3
    assert len(plan_strips(60, 2, p)) == 1


@pytest.mark.parametrize(
    ("params", "cores", "expected"),
    [
        (UAV_MATCHER, 4, 4),  # mode sgbm: one OpenCV thread, so one strip per core
        (UAV_MATCHER, 1, 1),
        ({**UAV_MATCHER, "mode": "3way"}, 4, 1),  # OpenCV parallelizes 3way itself
        (PANORAMIC_MATCHER, 2, 2),  # mode hh
        (ZED_MATCHER, 4, 1),  # StereoBM runs in parallel inside OpenCV
        ({**UAV_MATCHER, "strips": 3}, 1, 3),  # explicit counts are kept
    ],
)
def test_auto_strips_follow_the_mode_and_the_cores(params: dict, cores: int, expected: int) -> None:
    assert Matcher(MatcherParams(**params), cores=cores).strips == expected


def test_a_share_takes_what_is_free_and_at_least_one() -> None:
    share = CoreShare(4)
    assert share.take(3) == 3 and share.free == 1
    assert share.take(3) == 1 and share.free == 0
    assert share.take(2) == 1 and share.free == 0  # a worker always has its own core
    for n in (3, 1, 1):
        share.give(n)
    assert share.free == 4
    with pytest.raises(ValueError, match="at least 1 core"):
        CoreShare(0)


def test_shared_strips_are_the_free_cores_and_leave_the_result_alone() -> None:
    """A pair matched alone takes every core of the share; one matched while
    another match holds cores takes what is left; either way the disparity is
    the one-strip disparity, and the cores come back."""
    left, right = rectified_band()
    share = CoreShare(3)
    one = band_disparity(strips=1)
    with Matcher(MatcherParams(**UAV_MATCHER), share=share) as m:
        assert m.strips == 3
        alone = m.compute_band(left, right, 0, left.shape[1])
        assert m.last_strips == 3 and share.free == 3
        with share.cores(2):
            beside = m.compute_band(left, right, 0, left.shape[1])
            assert m.last_strips == 1
        assert share.free == 3
    assert not differing(alone, one).any()
    assert not differing(beside, one).any()


class CountingShare(CoreShare):
    def __init__(self, total: int) -> None:
        super().__init__(total)
        self.taken: list[int] = []

    def take(self, want: int) -> int:
        self.taken.append(super().take(want))
        return self.taken[-1]


def test_a_failed_match_gives_its_cores_back() -> None:
    left, right = rectified_band()
    share = CountingShare(2)
    with Matcher(MatcherParams(**UAV_MATCHER), share=share) as m, pytest.raises(cv2.error):
        m.compute_band(left, right[:, :-8], 0, left.shape[1])  # sizes differ
    assert share.taken == [2]  # it failed holding them
    assert share.free == 2


def test_explicit_strips_ignore_the_share() -> None:
    left, right = rectified_band()
    share = CoreShare(2)
    with Matcher(MatcherParams(**UAV_MATCHER, strips=2), share=share) as m, share.cores(2):
        m.compute_band(left, right, 0, left.shape[1])
        assert m.last_strips == 2


@pytest.mark.parametrize("value", [0, -1, 65, "many"])
def test_bad_strip_counts_are_refused_by_name(value: object) -> None:
    with pytest.raises(ValidationError, match="strips"):
        MatcherParams(strips=value)


@pytest.mark.parametrize(
    ("params", "what"), [({"mode": "3way"}, "SGBM mode 3way"), (ZED_MATCHER, "StereoBM")]
)
def test_strips_are_refused_where_opencv_runs_its_own_stripes(params: dict, what: str) -> None:
    with pytest.raises(ValidationError, match=f"must be 'auto' or 1 for {what}"):
        MatcherParams(**{**params, "strips": 2})


# --- the strip pool's lifetime ---------------------------------------------------


def strip_threads(prefix: str) -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith(prefix + "_")]


def test_close_ends_the_strip_threads_and_refuses_more_work() -> None:
    left, right = rectified_band()
    m = Matcher(MatcherParams(**UAV_MATCHER, strips=3))
    m.compute_band(left, right, 0, left.shape[1])
    assert strip_threads(m.thread_name_prefix), "three strips run on pool threads"
    m.close()
    assert strip_threads(m.thread_name_prefix) == []
    with pytest.raises(RuntimeError, match="matcher is closed"):
        m.compute_band(left, right, 0, left.shape[1])
    m.close()  # twice is fine


def test_each_matcher_has_its_own_pool() -> None:
    left, right = rectified_band()
    with Matcher(MatcherParams(**UAV_MATCHER, strips=2)) as a:
        with Matcher(MatcherParams(**UAV_MATCHER, strips=2)) as b:
            a.compute_band(left, right, 0, left.shape[1])
            b.compute_band(left, right, 0, left.shape[1])
            assert a.thread_name_prefix != b.thread_name_prefix
        assert strip_threads(b.thread_name_prefix) == []
        assert strip_threads(a.thread_name_prefix)  # closing b left a's alone


def test_a_dropped_matcher_shuts_its_pool_down() -> None:
    left, right = rectified_band()
    m = Matcher(MatcherParams(**UAV_MATCHER, strips=2))
    m.compute_band(left, right, 0, left.shape[1])
    prefix = m.thread_name_prefix
    assert strip_threads(prefix)
    del m
    gc.collect()
    wait_until(lambda: not strip_threads(prefix), 10, "the dropped matcher's threads to end")


@pytest.mark.slow
def test_a_closed_pipeline_leaves_no_threads() -> None:
    scene = Rendered(SimConfig())
    pair = scene.pair(0.0)
    with Pipeline(scene.calib, MatcherParams(**UAV_MATCHER, strips=2), ROI) as pipe:
        pipe.process(*pair)
        prefix = pipe.matcher.thread_name_prefix
        assert strip_threads(prefix)
    assert pipe.matcher.closed and strip_threads(prefix) == []
    with pytest.raises(RuntimeError, match="matcher is closed"):
        pipe.process(*pair)

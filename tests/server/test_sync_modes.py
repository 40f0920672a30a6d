"""Every ``sim.sync`` mode end to end: the sim family builds the rig, the rig
runtime pairs it with the mode's strategy, and the exposure number the sim
burns into every image (which no pairing reads) says whether a pair is true."""

from __future__ import annotations

import itertools
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import pytest
from rigsync.drivers.clock import SimClock
from rigsync.drivers.families import RigParts, build_rig
from rigsync.drivers.sim import code
from rigsync.rig.config import rig_model
from rigsync.sync.pairing import StereoPair
from rigsync.sync.runtime import RigRuntime, RigState

from tests.recording import Recording
from tests.waiting import step_until, wait_until

SimRig = rig_model("sim")

MODES = ("trigger", "frame_counter", "free_run", "side_by_side")
WRAP = 2**32


@dataclass
class Run:
    rt: RigRuntime
    parts: RigParts
    sources: dict[str, Recording]
    clock: SimClock
    t0: float  # simulated time at the start
    pairs: list[StereoPair] = field(default_factory=list)


@contextmanager
def sim_rig(
    name: str,
    sync: str,
    runtime: dict[str, object] | None = None,
    paused: bool = False,
    **sim: object,
) -> Iterator[Run]:
    """The rig on simulated time; ``paused``: it moves only when the test steps it."""
    rig = SimRig.model_validate(
        {
            "kind": "sim",
            "name": name.replace("_", "-"),
            "cameras": {"width": 256, "height": 192, "fps": 20.0},
            "trigger": {"port": "sim://", "rate_hz": 20.0},
            "sim": {"sync": sync, "noise_std": 0.0, "supersample": 1, **sim},
        }
    )
    clock = SimClock(paused=paused)  # simulated time: as fast as the work allows
    parts = build_rig(rig, clock)
    assert parts.pairing == sync
    sources = {k: Recording(cam) for k, cam in parts.sources.items()}
    for key, rec in sources.items():
        setattr(parts, key, rec)
    pairs: list[StereoPair] = []
    lock = threading.Lock()

    def publish(pair: StereoPair, _result: object) -> None:
        with lock:
            pairs.append(pair)

    rt = RigRuntime.from_parts(
        parts, lambda pair: pair, publish, gain_mirroring=False, **(runtime or {})
    )
    rt.start()
    run = Run(rt, parts, sources, clock, clock.monotonic(), pairs)
    try:
        yield run
    finally:
        clock.resume()  # a test may have paused it to step; the threads end in time
        rt.stop()
        parts.release()


def codes(pair: StereoPair) -> tuple[int, int]:
    return code.decode(pair.left.image), code.decode(pair.right.image)


def assert_no_mixed_pair(pairs: list[StereoPair]) -> list[int]:
    """Both halves of every pair show one exposure; pairs in exposure order."""
    assert pairs, "no pair at all"
    mixed = [codes(p) for p in pairs if codes(p)[0] != codes(p)[1]]
    assert not mixed, f"mixed pairs (left, right exposure): {mixed[:5]}"
    seen = [codes(p)[0] for p in pairs]
    assert all((b - a) % WRAP in range(1, 1000) for a, b in itertools.pairwise(seen)), (
        f"pairs out of order or repeated: {seen}"
    )
    return seen


def missing(seen: set[int], lo: int, hi: int) -> set[int]:
    return {k for k in range(lo, hi + 1) if k not in seen}


@pytest.mark.parametrize("sync", MODES)
def test_independent_drops_never_mix_a_pair_and_are_counted(sync: str) -> None:
    with sim_rig(f"drops-{sync}", sync, drop_left=0.05, drop_right=0.05, seed=5) as run:
        wait_until(lambda: len(run.pairs) >= 70, 60, "70 pairs")
    seen = assert_no_mixed_pair(run.pairs)
    lo, hi = seen[0], seen[-1]
    stats = run.rt.pairer.stats
    # the books balance: every frame that reached the pairing is paired, dropped or waiting
    assert stats.balance("left") + stats.balance("right") == run.rt.pairer.pending
    if sync == "side_by_side":
        cam = run.sources["stereo"]
        # one device: a missed trigger loses both views, so the host never sees it
        gaps = missing(set(cam.seen), lo, hi)
        assert gaps, "seed gave no drop in range: the test would prove nothing"
        assert len(gaps) <= cam.missed_triggers <= len(gaps) + 3
        assert stats.pairs == stats.frames_in["left"] == stats.frames_in["right"]
        return
    left, right = run.sources["left"], run.sources["right"]
    seen_l, seen_r = set(left.seen), set(right.seen)
    miss_l, miss_r = missing(seen_l, lo, hi), missing(seen_r, lo, hi)
    assert miss_l and miss_r, "seed gave no drop on a side: the test would prove nothing"
    # the cameras counted what they missed (a few more may fall outside the paired range)
    assert len(miss_l) <= left.missed_triggers <= len(miss_l) + 4
    assert len(miss_r) <= right.missed_triggers <= len(miss_r) + 4
    # every exposure both cameras delivered in the range was paired (frame_counter: relocks
    # after a drop cost a few)
    paired, both = set(seen), {k for k in range(lo, hi + 1) if k in seen_l and k in seen_r}
    assert paired <= both
    if sync != "frame_counter":
        assert paired == both
    lone_r, lone_l = len(miss_l - miss_r), len(miss_r - miss_l)
    orphans = stats.dropped["right"]["orphan"], stats.dropped["left"]["orphan"]
    if sync == "frame_counter":
        # a missed trigger moves the counters' offset: the lock is lost (never a wrong
        # pair) and taken again, so more frames go unpaired than were lost
        lost = {s: sum(stats.dropped[s].values()) for s in ("left", "right")}
        assert lost["right"] >= lone_r and lost["left"] >= lone_l
        assert run.rt.pairer.losses >= 1  # type: ignore[attr-defined]
    else:
        # a lone frame in range is an orphan of its side; at most one more at each end
        assert lone_r <= orphans[0] <= lone_r + 2, (orphans, lone_r)
        assert lone_l <= orphans[1] <= lone_l + 2, (orphans, lone_l)


@pytest.mark.parametrize("sync", MODES)
def test_a_stale_first_frame_gives_no_off_by_one(sync: str) -> None:
    with sim_rig(f"stale-{sync}", sync, stale_first_frame=True) as run:
        wait_until(lambda: len(run.pairs) >= 30, 60, "30 pairs")
    first = run.sources["stereo" if sync == "side_by_side" else "left"].frames
    # the camera did hand out a stale image first: its device stamp is an hour old
    assert first[1].device_ts_ns - first[0].device_ts_ns > 3000 * 10**9
    seen = assert_no_mixed_pair(run.pairs)
    if sync != "side_by_side":
        # from the first pair on, every exposure both cameras delivered was paired
        both = set(run.sources["left"].seen) & set(run.sources["right"].seen)
        assert {k for k in both if (k - seen[0]) % WRAP <= (seen[-1] - seen[0]) % WRAP} == set(seen)


@pytest.mark.parametrize("sync", ("free_run", "trigger"))
def test_skewed_cameras_pair_correctly_and_the_skew_is_measured(sync: str) -> None:
    with sim_rig(f"skew-{sync}", sync, skew_ms=3.0, skew_jitter_ms=1.0, seed=3) as run:
        wait_until(lambda: len(run.pairs) >= 60, 60, "60 pairs")
    seen = assert_no_mixed_pair(run.pairs)
    assert len(seen) >= 60
    stats = run.rt.pairer.stats
    skews = stats.recent_skews_ms()
    # right exposes 3 ms (sd 1 ms) after left; both deliver with the same latency
    assert 2.0 <= float(np.median(skews)) <= 4.5, float(np.median(skews))
    hist = stats.as_dict()["skew_ms"]["histogram"]  # type: ignore[index]
    near = hist["le_2ms"] + hist["le_5ms"]
    assert near >= 0.8 * stats.pairs, hist


def test_a_silent_trigger_degrades_the_rig_and_it_recovers() -> None:
    # exposures 30..89 are never fired: the trigger is silent for 3 s from scene time 1.5 s
    silent = {"trigger_silent_at_s": 1.5, "trigger_silent_for_s": 3.0}
    with sim_rig("silent-trigger", "trigger", paused=True, **silent) as run:
        rt, clock, t0 = run.rt, run.clock, run.t0  # in steps: the same on a loaded machine
        step_until(clock, lambda: rt.state is RigState.RUNNING, 1.5, "the rig to run")
        reason = step_until(
            clock, lambda: rt.state is RigState.DEGRADED and rt.reason, 4.5, "the rig to degrade"
        )
        assert clock.monotonic() - t0 >= 1.5 + rt.STALL_S  # once no pair came for the limit
        assert "no stereo pair" in reason, reason
        assert f"trigger {rt.trigger.name}: no pulse for " in reason, reason  # what went quiet
        step_until(clock, lambda: rt.state is RigState.RUNNING, 3.0, "the rig to recover")
        assert clock.monotonic() - t0 >= 4.5  # not before the pulses came back
        step_until(clock, lambda: run.pairs and codes(run.pairs[-1])[0] >= 110, 3, "pairs past 110")
        timeouts = rt.health["trigger"].timeouts
    seen = assert_no_mixed_pair(run.pairs)
    assert seen[0] < 30, f"no pair before the silence: the test proves nothing ({seen[:3]})"
    assert not {k for k in seen if 30 <= k < 90}, "a pair from a pulse never fired"
    assert sum(k >= 90 for k in seen) >= 15, f"too few pairs after the silence: {seen[-5:]}"
    # the trigger stopped reporting: its reads timed out (1 s each) while it was silent
    assert timeouts >= 1
    # after the silence every exposure both cameras delivered was paired again
    both = set(run.sources["left"].seen) & set(run.sources["right"].seen)
    assert {k for k in both if 90 <= k <= seen[-1]} == {k for k in seen if k >= 90}


@pytest.mark.parametrize("sync", ("free_run", "frame_counter", "side_by_side"))
def test_a_disconnected_camera_degrades_the_rig_and_it_recovers(sync: str) -> None:
    # the left camera (the stereo device, side by side) is off the bus for exposures 30..69
    gone = {"disconnect_left_at_s": 1.5, "disconnect_for_s": 2.0}
    with sim_rig(f"disc-{sync}", sync, runtime={"retry_s": 0.2}, paused=True, **gone) as run:
        rt = run.rt
        key = "stereo" if sync == "side_by_side" else "left"
        camera = run.parts.sources[key].name
        clock, t0 = run.clock, run.t0  # in steps: the same states on a loaded machine
        step_until(clock, lambda: rt.state is RigState.RUNNING, 1.5, "the rig to run")
        reason = step_until(
            clock, lambda: rt.state is RigState.DEGRADED and rt.reason, 3.0, "the rig to degrade"
        )
        assert camera in reason and "disconnect" in reason, reason
        assert clock.monotonic() - t0 >= 1.5  # not before the camera went
        step_until(clock, lambda: rt.state is RigState.RUNNING, 3.0, "the rig to recover")
        assert rt.reason is None
        assert clock.monotonic() - t0 >= 3.5  # not before the camera was back
        step_until(clock, lambda: run.pairs and codes(run.pairs[-1])[0] >= 100, 5, "pairs past 100")
    assert rt.health[key].reconnects >= 1
    seen = assert_no_mixed_pair(run.pairs)
    assert seen[0] < 30, f"no pair before the disconnect: the test proves nothing ({seen[:3]})"
    assert not {k for k in seen if 30 <= k < 70}, "a pair from while the camera was gone"
    assert sum(k >= 70 for k in seen) >= 15, f"too few pairs after the gap: {seen[-5:]}"


@pytest.mark.parametrize("sync", ("trigger", "free_run"))
def test_every_frame_is_accounted_for_under_drops(sync: str) -> None:
    with sim_rig(f"books-{sync}", sync, drop_left=0.05, drop_right=0.05, seed=7) as run:
        wait_until(lambda: len(run.pairs) >= 60, 60, "60 pairs")
    rt = run.rt
    queued = rt.queued_frames()
    rt.pairer.flush()  # the stream ended: whatever waits is paired or dropped now
    assert rt.pairer.pending == 0
    stats = rt.pairer.stats
    for side in ("left", "right"):
        cam = run.sources[side]
        dropped = sum(stats.dropped[side].values())
        assert dropped > 0, f"{side}: nothing dropped, the test would prove nothing"
        # frames that reached the pairer: in a pair or dropped with a cause
        assert stats.frames_in[side] == stats.pairs + dropped, (side, stats.as_dict())
        # frames the camera delivered: reached the pairer, fell off the runtime's full
        # queue, or were still queued at the stop
        lost = getattr(rt.counters, f"queue_drops_{side}")
        assert cam.stats.frames == len(cam.frames) == stats.frames_in[side] + lost + queued[side]

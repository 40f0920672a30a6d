"""A live sim rig with ``sim.motion``: its exposures are rendered from the
rig's pose at their scene time, the world's ground truth is the scripted path
(checked against a path built here, not the world's own), a rig without
motion renders as it did, and bad motion fields are refused by name."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from pydantic import ValidationError
from rigsync.drivers.families import RigParts, build_rig
from rigsync.drivers.sim import SceneView, SimConfig, SimWorld, code
from rigsync.drivers.sim.motion import (
    Arc,
    ScriptedMotion,
    ScriptedPath,
    Straight,
    render_sequence,
    room_around,
)
from rigsync.drivers.sim.scene import Scene
from rigsync.rig.config import rig_model
from rigsync.sync.pairing import StereoPair
from rigsync.sync.runtime import RigRuntime

from tests.waiting import wait_until

pytestmark = pytest.mark.slow  # runs a rig or a whole pipeline: not in make test-fast

SimRig = rig_model("sim")
SPEED = 0.5
RATE = 20.0
SIZE = (320, 240)
# what the rig is told, and the same path built here from motion.py's pieces
MOTION = {"path": "straight", "speed_mps": SPEED, "length_m": 6.0, "roll_deg": 3.0}
PATH = ScriptedPath((Straight(6.0),), roll_deg=3.0, pitch_deg=1.5, bob_m=0.03)


def sim_rig(name: str, sim: dict) -> SimRig:
    return SimRig.model_validate(
        {
            "kind": "sim",
            "name": name,
            "cameras": {"width": SIZE[0], "height": SIZE[1], "fps": RATE},
            "trigger": {"port": "sim://", "rate_hz": RATE},
            "sim": sim,
        }
    )


def run_rig(
    config: SimRig, pairs_wanted: int, render_s: float = 0.0
) -> tuple[list[StereoPair], SimWorld, RigParts]:
    """Pairs from the rig the sim family builds, run by the rig runtime; the
    world is returned for its ground truth (read after the rig has stopped).
    ``render_s`` makes every view take that much longer to render."""
    parts = build_rig(config)
    world = SimWorld.get(config.name)
    if render_s > 0.0:
        radiance = world.radiance

        def slow(side: str, scene_t: float) -> np.ndarray:
            time.sleep(render_s)  # a render slower than the trigger, on any machine
            return radiance(side, scene_t)

        world.radiance = slow  # type: ignore[method-assign]
    pairs: list[StereoPair] = []
    lock = threading.Lock()

    def record(pair: StereoPair, result: object) -> None:
        with lock:
            pairs.append(pair)

    rt = RigRuntime.from_parts(parts, lambda pair: pair, record)
    rt.start()
    try:
        wait_until(lambda: len(pairs) >= pairs_wanted, 60, f"{pairs_wanted} pairs")
    finally:
        rt.stop()
    with lock:
        got = list(pairs)
    parts.release()
    return got, world, parts


def without_code(image: np.ndarray) -> np.ndarray:
    return image[code.BLOCK :]


@pytest.fixture(scope="module")
def moving() -> tuple[list[StereoPair], SimWorld]:
    cfg = sim_rig("live-motion", {"noise_std": 0.0, "supersample": 1, "motion": MOTION})
    pairs, world, _ = run_rig(cfg, 12)
    return pairs, world


def test_each_pair_is_rendered_from_the_true_pose_of_its_exposure(moving) -> None:
    pairs, world = moving
    assert len(pairs) >= 12
    # the same room and cameras, built here from the path above
    scene = room_around(PATH, seed=0)
    geometry = world.geometry
    for pair in pairs[-3:]:
        seq = code.decode(pair.left.image)
        assert code.decode(pair.right.image) == seq == pair.seq
        t = world.exposure_time(seq)
        pose = PATH.pose_at(SPEED * t)
        (want,) = render_sequence(scene, geometry, [pose], noise_std=0.0)
        assert np.array_equal(without_code(pair.left.image), without_code(want.left))
        assert np.array_equal(without_code(pair.right.image), without_code(want.right))
    # and the images do change as the rig moves (a control for the check above)
    first, last = pairs[0].left.image, pairs[-1].left.image
    assert np.mean(np.abs(first.astype(int) - last.astype(int))) > 5.0


def test_the_true_pose_advances_by_speed_times_the_trigger_period(moving) -> None:
    pairs, world = moving
    seqs = [p.seq for p in pairs]
    times = [world.exposure_time(s) for s in seqs]
    # the sim trigger's scene time runs a period per pulse
    np.testing.assert_allclose(np.diff(times), np.diff(seqs) / RATE, atol=1e-9)
    centres = np.array([world.true_pose_of(s).C for s in seqs])
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    expected = SPEED * np.diff(seqs) / RATE
    # a straight path: the step is the speed's, give or take the 3 cm bob
    np.testing.assert_allclose(steps, expected, rtol=0.05)
    for s in seqs:  # the accessor is the path built here, rotation included
        got, want = world.true_pose_of(s), PATH.pose_at(SPEED * s / RATE)
        np.testing.assert_allclose(got.C, want.C, atol=1e-9)
        np.testing.assert_allclose(got.R, want.R, atol=1e-9)
    np.testing.assert_array_equal(world.true_pose(0.0).C, np.zeros(3))
    with pytest.raises(KeyError, match="seq 999999: no exposure"):
        world.exposure_time(999_999)


def test_a_render_slower_than_the_trigger_misses_triggers_on_both_cameras() -> None:
    """Cameras that each dropped their own backlog would pair few triggers;
    the moving rig's cameras miss the same ones, so what comes is paired."""
    cfg = sim_rig("live-slow", {"supersample": 1, "motion": MOTION})
    pairs, world, parts = run_rig(cfg, 5, render_s=3.0 / RATE)
    left, right = parts.left, parts.right
    assert left.missed_triggers > 0 and right.missed_triggers > 0
    assert left.overruns == right.overruns == 0  # no camera dropped a backlog of its own
    for pair in pairs:
        assert code.decode(pair.left.image) == code.decode(pair.right.image) == pair.seq
    seqs = [p.seq for p in pairs]
    assert seqs[-1] - seqs[0] > len(seqs) - 1  # triggers were skipped between pairs
    # and the rig moved on through the skipped ones: the pose is the exposure time's
    centres = np.array([world.true_pose_of(s).C for s in seqs])
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    np.testing.assert_allclose(steps, SPEED * np.diff(seqs) / RATE, rtol=0.05)


def test_the_pose_loops_or_stops_at_the_end_of_the_path() -> None:
    path = ScriptedPath((Arc(2.0, 90.0),))
    length = path.length_m  # pi m
    end = path.pose_at(length)
    looping = ScriptedMotion(path, 1.0, loop=True)
    stopping = ScriptedMotion(path, 1.0, loop=False)
    np.testing.assert_allclose(looping.pose(length + 0.5).C, path.pose_at(0.5).C, atol=1e-12)
    np.testing.assert_allclose(stopping.pose(length + 0.5).C, end.C, atol=1e-12)
    np.testing.assert_allclose(end.C, [2.0, 0.0, 2.0], atol=1e-12)  # a quarter circle
    # an arc rig's world is that arc's room, at the configured speed
    world = SimWorld(
        "live-arc", SimConfig(motion={"path": "arc", "radius_m": 2.0, "speed_mps": 1.0}), 64, 48
    )
    want = ScriptedPath((Arc(2.0, 90.0),), 2.0, 1.5, 0.03).pose_at(np.pi / 2)
    np.testing.assert_allclose(world.true_pose(np.pi / 2).C, want.C, atol=1e-12)


def test_a_rig_without_motion_renders_the_static_scene_as_before() -> None:
    cfg = SimConfig()
    assert cfg.motion is None
    world = SimWorld("live-static", cfg, *SIZE)
    reference, _ = SceneView(Scene(cfg), world.geometry.left, cfg.supersample).render(0.0)
    assert np.array_equal(world.radiance("left", 3.0), reference)
    np.testing.assert_array_equal(world.true_pose(3.0).C, np.zeros(3))
    assert np.array_equal(world.true_pose(3.0).R, np.eye(3))
    # and a running rig's raw images are that scene's, as the sensor records it
    pairs, _, _ = run_rig(sim_rig("live-static-run", {"noise_std": 0.0}), 2)
    for side, view in (("left", world.geometry.left), ("right", world.geometry.right)):
        radiance, _ = SceneView(Scene(cfg), view, cfg.supersample).render(0.0)
        expected = np.clip(radiance * np.float32(200.0) + 0.5, 0, 255).astype(np.uint8)
        image = getattr(pairs[-1], side).image
        assert np.array_equal(without_code(image), without_code(expected))
    # a moving world's first view is the room's, not the static scene's (a control)
    moving = SimWorld("live-static-m", SimConfig(motion={}, supersample=1), *SIZE)
    assert not np.array_equal(moving.radiance("left", 0.0), reference)


@pytest.mark.parametrize(
    "motion, extra, field",
    [
        ({"speed_mps": 0}, {}, "sim.motion.speed_mps"),
        ({"path": "circle"}, {}, "sim.motion.path"),
        ({"roll_deg": 30}, {}, "sim.motion.roll_deg"),
        ({"loop": "sometimes"}, {}, "sim.motion.loop"),
        ({"speed": 1.0}, {}, "sim.motion.speed"),
        ({"path": "arc", "length_m": 3.0}, {}, "length_m applies to path straight only"),
        ({"path": "straight", "radius_m": 3.0}, {}, "radius_m applies to path arc only"),
        ({"path": "arc", "angle_deg": 0}, {}, "angle_deg must turn the arc"),
        ({}, {"board": {}}, "board: a sim rig with motion"),
        ({}, {"box": None}, "box: a sim rig with motion"),
        ({}, {"supersample": 2}, "supersample: a moving camera"),
    ],
)
def test_bad_motion_fields_are_refused_by_name(motion: dict, extra: dict, field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        sim_rig("live-bad", {"motion": motion, **extra})
    sim_rig("live-good", {"motion": {}})  # the control: the defaults are accepted

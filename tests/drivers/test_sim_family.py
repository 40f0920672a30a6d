"""The sim family builds what the service ran for a sim rig: two triggered
sim cameras on the rig's channel, its sim trigger, their latencies, and the
world's exact geometry (or the calibration file the config names)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rigsync.drivers.base import DeviceConfigError, DeviceNotFound
from rigsync.drivers.families import build_rig
from rigsync.drivers.sim import SimCamera, SimConfig, SimTrigger, SimWorld
from rigsync.drivers.sim.family import EXACT
from rigsync.drivers.sim.scene import stereo_geometry
from rigsync.rig.config import rig_model

SimRig = rig_model("sim")


def sim_rig(name: str, **fields) -> SimRig:
    return SimRig.model_validate({"kind": "sim", "name": name, **fields})


def test_the_parts_are_the_sim_devices_the_config_describes() -> None:
    rig = sim_rig(
        "fam-a",
        cameras={"width": 320, "height": 240, "fps": 25.0, "exposure_ms": 1.5, "gain": 12.0},
        trigger={"port": "sim://", "rate_hz": 25.0, "width_us": 300.0},
        sim={"seed": 7, "baseline_m": 0.3},
    )
    parts = build_rig(rig)
    try:
        assert (parts.name, parts.kind, parts.pairing) == ("fam-a", "sim", "trigger")
        left, right, trig = parts.left, parts.right, parts.trigger
        assert isinstance(left, SimCamera) and isinstance(right, SimCamera)
        assert isinstance(trig, SimTrigger) and parts.stereo is None
        assert (left.name, left.channel, left.side) == ("fam-a.left", "fam-a", "left")
        assert (right.name, right.channel, right.side) == ("fam-a.right", "fam-a", "right")
        for cam in (left, right):
            assert (cam.fps, cam.get_exposure_ms(), cam.get_gain()) == (25.0, 1.5, 12.0)
            assert not cam.is_open  # built, not opened
        assert left.get_auto_gain() and not right.get_auto_gain()  # the right one is mirrored
        assert (trig.name, trig.rate_hz, trig.width_us) == ("sim://fam-a", 25.0, 300.0)
        assert trig.state == "closed"
        # exposure + 752x480 read-out at 20 MHz (18 ms) + USB transfer (2 ms)
        assert parts.nominal_latency_ms == pytest.approx({"left": 21.5, "right": 21.5})
        cal = parts.calibration
        assert (cal.kind, cal.image_size, cal.description) == ("geometry", (320, 240), EXACT)
        want = stereo_geometry(rig.sim, 320, 240)
        assert cal.geometry is SimWorld.get("fam-a").geometry
        for got, exp in ((cal.geometry.left, want.left), (cal.geometry.right, want.right)):
            assert (got.width, got.height) == (exp.width, exp.height)
            for a in ("K", "D", "R", "C"):
                np.testing.assert_array_equal(getattr(got, a), getattr(exp, a))
        np.testing.assert_allclose(np.linalg.norm(cal.geometry.T), 0.3)  # the configured baseline
    finally:
        parts.release()
    with pytest.raises(DeviceNotFound):
        SimWorld.get("fam-a")  # release removed the world


def test_the_devices_meet_on_the_world_the_family_made() -> None:
    parts = build_rig(sim_rig("fam-run", cameras={"width": 320, "height": 240}))
    try:
        for dev in (parts.left, parts.right, parts.trigger):
            dev.open()
        parts.left.start()
        parts.trigger.start()
        frame = parts.left.read(10.0)
        assert frame.image.shape == (240, 320) and frame.camera == "fam-run.left"
    finally:
        for dev in (parts.trigger, parts.left, parts.right):
            dev.close()
        parts.release()


def test_a_configured_calibration_file_is_the_source() -> None:
    parts = build_rig(sim_rig("fam-file", calibration="cal/rig.yaml"))
    try:
        cal = parts.calibration
        assert (cal.kind, cal.path, cal.image_size) == ("file", Path("cal/rig.yaml"), (752, 480))
        assert cal.geometry is None
    finally:
        parts.release()


def test_release_of_old_parts_keeps_a_rebuilt_rigs_world() -> None:
    old = build_rig(sim_rig("fam-re"))
    new = build_rig(sim_rig("fam-re"))
    try:
        old.release()
        assert SimWorld.get("fam-re").geometry is new.calibration.geometry
    finally:
        new.release()
    with pytest.raises(DeviceNotFound):
        SimWorld.get("fam-re")


def test_a_trigger_on_another_channel_is_refused_not_ignored() -> None:
    rig = sim_rig("fam-port", trigger={"port": "sim://other"})
    with pytest.raises(
        DeviceConfigError,
        match=r"trigger.port: a sim trigger must be this rig's channel \(sim://fam-port\), "
        r"got 'sim://other'",
    ):
        build_rig(rig)
    parts = build_rig(sim_rig("fam-port", trigger={"port": "sim://fam-port"}))
    parts.release()
    assert parts.trigger.name == "sim://fam-port"


def test_a_trigger_block_without_a_port_keeps_the_simulated_trigger() -> None:
    """``trigger: {rate_hz: 10}`` changes the rate of the sim rig's own trigger; it
    does not go looking for a trigger board (``auto``, the general default)."""
    rig = sim_rig("fam-rate", cameras={"fps": 10.0}, trigger={"rate_hz": 10.0})
    assert rig.trigger.port == "sim://"
    parts = build_rig(rig)
    parts.release()
    assert isinstance(parts.trigger, SimTrigger) and parts.trigger.rate_hz == 10.0
    assert rig_model("ueye_pair").model_fields["trigger"].default_factory().port == "auto"


def test_the_world_is_the_configured_scene() -> None:
    cfg = SimConfig(seed=3, hfov_deg=60.0)
    parts = build_rig(sim_rig("fam-scene", sim=cfg.model_dump()))
    try:
        world = SimWorld.get("fam-scene")
        assert world.config == cfg and (world.width, world.height) == (752, 480)
    finally:
        parts.release()


def test_sim_images_too_narrow_for_the_trigger_code_are_refused() -> None:
    """Narrower than 256 pixels the sensor thread could not stamp its image
    and no frame would ever come: refused at config load and at open."""
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=r"must be at least 256 .* got 255"):
        sim_rig("fam-narrow", cameras={"width": 255, "height": 240})
    assert sim_rig("fam-narrow", cameras={"width": 256, "height": 240}).cameras.width == 256
    SimWorld.create("fam-narrow", SimConfig(), 64, 48)
    try:
        cam = SimCamera("fam-narrow.left", channel="fam-narrow", side="left")
        with pytest.raises(DeviceConfigError, match="image 64x48 cannot hold the trigger code"):
            cam.open()
        assert cam.state == "closed"
    finally:
        SimWorld.remove("fam-narrow")


@pytest.mark.parametrize(
    ("sync", "sources", "has_trigger", "params"),
    [
        ("trigger", {"left", "right"}, True, {}),
        ("frame_counter", {"left", "right"}, True, {"fps": 20.0}),
        ("free_run", {"left", "right"}, False, {"fps": 25.0}),
        ("side_by_side", {"stereo"}, True, {}),
    ],
)
@pytest.mark.slow
def test_sim_sync_gives_the_parts_of_each_rig_shape(
    sync: str, sources: set[str], has_trigger: bool, params: dict
) -> None:
    from rigsync.drivers.sim import SimStereoCamera

    rig = sim_rig(
        f"fam-sync-{sync.replace('_', '-')}",
        cameras={"width": 256, "height": 192, "fps": 25.0},
        trigger={"port": "sim://", "rate_hz": 20.0},
        sim={"sync": sync},
    )
    parts = build_rig(rig)
    try:
        assert parts.pairing == sync
        assert set(parts.sources) == sources == set(parts.nominal_latency_ms)
        assert (parts.trigger is not None) == has_trigger
        assert parts.pairing_params == params
        if sync == "side_by_side":
            assert isinstance(parts.stereo, SimStereoCamera)
        else:
            free = [cam.free_run for cam in parts.sources.values()]  # type: ignore[attr-defined]
            assert free == [sync == "free_run"] * 2
    finally:
        parts.release()

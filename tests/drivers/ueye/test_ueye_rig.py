"""The uEye pair end to end on the fake SDK, through the service.

Two ways the pair is synchronised, both as the UAV rig wires them: a trigger
board (the protocol-level fake of the Arduino on a pty, through real
pyserial) pulses both cameras, its pulse numbers burnt into the fake
cameras' images; or the left camera free-runs and its flash output fires the
right one. Either way a served pair shows one number in both halves, the
right camera's gain follows the left's auto gain through is_SetHardwareGain,
and a camera unplugged for 2 s makes the rig degraded, then running again
with true pairs.
"""

from __future__ import annotations

import ctypes
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from rigsync.calibration.io import save_calibration
from rigsync.calibration.model import StereoCalibration
from rigsync.drivers.base import DeviceConfigError
from rigsync.drivers.families import build_rig
from rigsync.drivers.sim import code
from rigsync.drivers.sim.config import SimConfig
from rigsync.drivers.sim.scene import stereo_geometry
from rigsync.drivers.sim.trigger_board import FakeTriggerBoard
from rigsync.drivers.ueye import api as ueye_api
from rigsync.rig.config import ConfigFile, rig_model
from rigsync.server.app import create_app

from tests.waiting import wait_until

SERIALS = ("4102701234", "4102701235")


@pytest.fixture
def sdk(fake_ueye: ctypes.CDLL, fake_ueye_lib: Path, monkeypatch) -> Iterator[ctypes.CDLL]:
    """The driver pointed at the fake SDK (the same library, so the same cameras)."""
    monkeypatch.setenv(ueye_api.ENV_VAR, str(fake_ueye_lib))
    ueye_api.reset_api()
    try:
        yield fake_ueye
    finally:
        ueye_api.reset_api()


@pytest.fixture
def calibration(tmp_path: Path) -> Path:
    path = tmp_path / "uav.yaml"
    cfg = SimConfig()
    geometry = stereo_geometry(cfg, 752, 480)
    save_calibration(path, StereoCalibration.of_geometry(geometry, source="test"))
    return path


def served_codes(client: TestClient, base: str) -> tuple[int, int]:
    resp = client.get(f"{base}/images/pair/latest")
    assert resp.status_code == 200, resp.text
    img = cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_UNCHANGED)
    return code.decode(img[:, :752]), code.decode(img[:, 752:])


def master_gain(lib: ctypes.CDLL, client: TestClient, base: str) -> tuple[float, float]:
    g = client.get(f"{base}/health").json()["gain"]
    return g["master"], g["slave"]


def uav_rig(calibration: Path, **fields) -> ConfigFile:
    cameras = {
        "left": {"serial": SERIALS[0]},
        "right": {"serial": SERIALS[1]},
        "pixel_clock_mhz": 20.0,
        "fps": 20.0,
        "exposure_ms": 0.2,
        **fields.pop("cameras", {}),
    }
    rig = rig_model("ueye_pair")(
        name="uav", kind="ueye_pair", calibration=calibration, cameras=cameras, **fields
    )
    return ConfigFile(rigs=[rig])


def left_frames_without_partner(client: TestClient, base: str) -> int:
    """Left frames the pairer gave up on for want of a right one (orphans) or
    still holds waiting for one; those are orphans once a later pair comes."""
    pairing = client.get(base).json()["health"]["pairing"]
    dropped = pairing["dropped"]["left"]
    pending = pairing["frames_in"]["left"] - pairing["pairs"] - sum(dropped.values())
    return dropped["orphan"] + pending


def run_and_unplug(
    client: TestClient, sdk: ctypes.CDLL, base: str, left_alone: int | None = None
) -> None:
    """True pairs, gain mirrored, then the right camera off the bus for 2 s
    (and, with ``left_alone``, until that many left frames came without it)."""
    wait_until(lambda: client.get(base).json()["state"] == "running", 60, "the rig running")
    wait_until(lambda: client.get(f"{base}/scans/latest").status_code == 200, 60, "a pair")
    for _ in range(5):
        left, right = served_codes(client, base)
        assert left == right, (left, right)
    # the left camera's auto gain moves with the scene; the mirror makes the right follow
    sdk.fake_ueye_set_brightness(1, 0.3)
    sdk.fake_ueye_set_brightness(2, 0.3)
    moved = wait_until(
        lambda: (g := master_gain(sdk, client, base))[0] and g[0] > 5.0 and g, 60, "auto gain up"
    )
    wait_until(
        lambda: abs((g := master_gain(sdk, client, base))[0] - g[1]) <= 1.0, 30, "gain mirrored"
    )
    assert moved[0] > 5.0
    before = client.get(f"{base}/health").json()["devices"]["right"]["reconnects"]
    assert sdk.fake_ueye_unplug(2) == 0
    reason = wait_until(
        lambda: (d := client.get(base).json())["state"] == "degraded" and d["reason"],
        30,
        "the rig degraded",
    )
    assert "uav.right" in reason, reason
    time.sleep(2.0)  # the camera stays off the bus for 2 s, as the fault
    if left_alone is not None:  # 40 at 20 Hz, unless a loaded machine lost or delayed some
        wait_until(
            lambda: left_frames_without_partner(client, base) >= left_alone,
            60,
            f"{left_alone} left frames without a right one",
        )
    assert sdk.fake_ueye_replug(2) == 0
    wait_until(lambda: client.get(base).json()["state"] == "running", 60, "the rig recovered")
    after = client.get(f"{base}/health").json()["devices"]["right"]["reconnects"]
    assert after > before
    paired = client.get(f"{base}/health").json()["pairs"]
    first = served_codes(client, base)[0]
    wait_until(lambda: served_codes(client, base)[0] > first + 5, 30, "new pairs after replug")
    wait_until(
        lambda: client.get(f"{base}/health").json()["pairs"] >= paired + 5, 30, "5 pairs more"
    )
    for _ in range(5):
        left, right = served_codes(client, base)
        assert left == right, (left, right)


def test_a_trigger_board_pulses_both_cameras(sdk, calibration: Path) -> None:
    board = FakeTriggerBoard(banner=False).start()
    try:
        config = uav_rig(
            calibration,
            trigger={"port": board.port, "rate_hz": 20.0, "ready_timeout_s": 0.3},
        )
        with TestClient(create_app(config)) as client:
            run_and_unplug(client, sdk, "/rigs/uav", left_alone=30)
            detail = client.get("/rigs/uav").json()
            pairing = detail["health"]["pairing"]
            assert pairing["pairs"] >= 6  # at least one before the unplug, 5 after the replug
            # the triggers of the 2 s without the right camera: its partners are orphans
            assert pairing["dropped"]["left"]["orphan"] >= 30, pairing
            # the codes are the board's pulse numbers: no larger than what it fired
            assert served_codes(client, "/rigs/uav")[0] < board.state.count
    finally:
        board.stop()


def test_the_left_cameras_flash_output_fires_the_right(sdk, calibration: Path) -> None:
    config = uav_rig(calibration, cameras={"sync": "flash"})
    with TestClient(create_app(config)) as client:
        run_and_unplug(client, sdk, "/rigs/uav")
        health = client.get("/rigs/uav/health").json()
        assert health["trigger_clock"] is None and "trigger" not in health["devices"]


def test_a_ueye_pair_without_its_calibration_file_is_a_config_error() -> None:
    """No factory calibration, no exact geometry: the rig names the field it lacks
    before any camera is opened."""
    rig = rig_model("ueye_pair")(
        name="uav",
        kind="ueye_pair",
        cameras={"left": {"serial": SERIALS[0]}, "right": {"serial": SERIALS[1]}},
    )
    with pytest.raises(DeviceConfigError, match="calibration: a ueye_pair rig needs its"):
        build_rig(rig)


def test_the_simulated_trigger_pulses_both_fake_cameras(sdk, calibration: Path) -> None:
    """``trigger: {port: sim://}`` on a uEye pair: the board's settings a family
    passes with every trigger do not trip the simulated one, and its pulses
    expose both fake cameras."""
    config = uav_rig(calibration, trigger={"port": "sim://", "rate_hz": 20.0})
    with TestClient(create_app(config)) as client:
        wait_until(lambda: client.get("/rigs/uav").json()["state"] == "running", 60, "running")
        wait_until(lambda: client.get("/rigs/uav/scans/latest").status_code == 200, 60, "a pair")
        codes = [served_codes(client, "/rigs/uav") for _ in range(3)]
        assert all(left == right for left, right in codes), codes

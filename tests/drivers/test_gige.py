"""The GigE Vision driver against Aravis's own fake camera: an independent
device speaking the real protocol (GVCP control, GVSP stream) over UDP on
loopback, as simavr is for the trigger firmware.

Two fakes serve GV01 on 127.0.0.1 and GV02 on 127.0.0.2 (the fake binds to an
interface address, so 127.0.0.2 is added to ``lo`` first, which needs root);
a third with packet loss serves GV03 on 127.0.0.3. Every test of the module
runs on one worker: GigE Vision's port (UDP 3956) on those addresses is one.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from rigsync.cli.main import app
from rigsync.drivers.base import DeviceDisconnected, DeviceNotFound
from typer.testing import CliRunner

from tests.conftest import require_tools
from tests.serving import first_scan, serve
from tests.waiting import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("gige")]

FAKE = "arv-fake-gv-camera-0.8"
WAIT_S = 60.0  # the most any event is waited for on a loaded machine


def _on_lo(address: str) -> bool:
    out = subprocess.run(["ip", "-o", "addr", "show", "dev", "lo"], capture_output=True, text=True)
    return f"inet {address}/" in out.stdout


def _ensure_address(address: str) -> None:
    if address == "127.0.0.1" or _on_lo(address):
        return
    if os.geteuid() != 0:
        reason = f"needs {address} on lo (as root: ip addr add {address}/8 dev lo)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true and {reason}", pytrace=False)
        pytest.skip(reason)
    subprocess.run(["ip", "addr", "add", f"{address}/8", "dev", "lo"], check=True)


class FakeCamera:
    """One ``arv-fake-gv-camera-0.8`` process; ``start`` again after ``stop``."""

    def __init__(self, address: str, serial: str, lost_per_thousand: int = 0) -> None:
        self.address, self.serial, self.lost = address, serial, lost_per_thousand
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        args = [FAKE, "-i", self.address, "-s", self.serial]
        if self.lost:
            args += ["-r", str(self.lost)]
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        # listening once Aravis's discovery finds it
        from rigsync.drivers.gige.api import get_api
        from rigsync.drivers.gige.camera import list_devices

        def listed() -> bool:
            assert self.proc is not None and self.proc.poll() is None, self.proc.stderr
            return any(d.serial == self.serial for d in list_devices(get_api()))

        wait_until(listed, WAIT_S, f"the fake camera {self.serial} on {self.address}")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.proc = None


@pytest.fixture(scope="module")
def fakes() -> Iterator[dict[str, FakeCamera]]:
    require_tools(FAKE, "ip")
    for address in ("127.0.0.2", "127.0.0.3"):
        _ensure_address(address)
    cams = {
        "GV01": FakeCamera("127.0.0.1", "GV01"),
        "GV02": FakeCamera("127.0.0.2", "GV02"),
        "GV03": FakeCamera("127.0.0.3", "GV03", lost_per_thousand=10),
    }
    try:
        for cam in cams.values():
            cam.start()
        yield cams
    finally:
        for cam in cams.values():
            cam.stop()


def test_devices_lists_the_fake_cameras_with_serial_model_and_address(
    fakes: dict[str, FakeCamera],
) -> None:
    result = CliRunner().invoke(app, ["devices", "--json"])
    assert result.exit_code == 0, result.output
    import json

    gige = {d["serial"]: d for d in json.loads(result.stdout) if d["kind"] == "gige"}
    assert {"GV01", "GV02"} <= set(gige)
    assert gige["GV01"]["address"]["address"] == "127.0.0.1"
    assert gige["GV02"]["address"]["address"] == "127.0.0.2"
    assert gige["GV02"]["model"] == "Fake" and gige["GV02"]["vendor"] == "Aravis"
    assert gige["GV02"]["address"]["device_id"] == "Aravis-Fake-GV02"


def test_a_camera_opens_by_serial_takes_its_settings_and_gives_a_frame_per_trigger(
    fakes: dict[str, FakeCamera],
) -> None:
    from rigsync.drivers.gige.camera import GigECamera

    cam = GigECamera("t.left", serial="GV01", exposure_ms=3.0, gain=2.0)
    with cam:
        cam.start()
        assert abs(cam.get_exposure_ms() - 3.0) < 1e-6 and cam.get_gain() == pytest.approx(2.0)
        cam.set_exposure_ms(4.5)
        assert cam.get_exposure_ms() == pytest.approx(4.5)
        numbers = []
        for _ in range(3):
            assert cam.fire()
            frame = cam.read(WAIT_S)
            assert frame.image.shape == (512, 512) and frame.image.dtype == np.uint8
            assert frame.image.std() > 0  # the fake's pattern, not an empty buffer
            numbers.append(frame.frame_no)
        assert numbers == sorted(set(numbers))  # one new frame per trigger
        info = cam.info()
        assert (info.serial, info.model, info.width, info.height) == ("GV01", "Fake", 512, 512)
        assert info.extra["address"] == "127.0.0.1" and info.extra["trigger"] == "Software"
        stats = cam.device_stats
        assert stats["software_triggers"] == 3 and stats["completed_buffers"] == 3


def test_a_camera_another_application_controls_is_refused_naming_it(
    fakes: dict[str, FakeCamera],
) -> None:
    """GigE Vision gives a camera's control channel to one application: a
    second open says so instead of timing out on every setting."""
    from rigsync.drivers.gige.camera import GigECamera

    with GigECamera("first", serial="GV01"):
        second = GigECamera("second", serial="GV01")
        with pytest.raises(
            DeviceDisconnected, match=r"GV01 at 127\.0\.0\.1: controlled by another"
        ):
            second.open()
        assert not second.is_open
    with GigECamera("third", serial="GV01") as third:  # free again once the first closed
        assert third.is_open


def test_a_camera_of_another_size_than_the_rigs_is_refused_naming_both(
    fakes: dict[str, FakeCamera],
) -> None:
    from rigsync.drivers.base import DeviceConfigError
    from rigsync.drivers.gige.camera import GigECamera

    cam = GigECamera("t.left", serial="GV01", size=(1360, 1024))  # the fake gives 512x512
    with pytest.raises(DeviceConfigError, match="gives 512x512, the rig expects 1360x1024"):
        cam.open()
    assert not cam.is_open
    with GigECamera("t.left", serial="GV01", region=(0, 0, 640, 480), size=(640, 480)) as ok:
        assert (ok.info().width, ok.info().height) == (640, 480)
    with GigECamera("t.left", serial="GV01", region=(0, 0, 512, 512), size=(512, 512)):
        pass  # the fake keeps its settings: back to its own size for the other tests


def test_an_absent_serial_is_not_found_naming_what_is_there(fakes: dict[str, FakeCamera]) -> None:
    from rigsync.drivers.gige.camera import GigECamera

    with pytest.raises(DeviceNotFound) as info:
        GigECamera("t.left", serial="NOPE").open()
    assert "no GigE Vision camera with serial NOPE" in str(info.value)
    assert "GV01 at 127.0.0.1" in str(info.value)


def test_lost_packets_are_counted_and_no_broken_frame_is_handed_on(
    fakes: dict[str, FakeCamera],
) -> None:
    """GV03 loses 1 % of its stream packets: a frame with a packet that never
    came is dropped and counted, and the stream's packet counters say so."""
    from rigsync.drivers.base import DeviceTimeout
    from rigsync.drivers.gige.camera import GigECamera

    cam = GigECamera("t.lossy", serial="GV03")
    got = 0
    with cam:
        cam.start()

        def lost_some() -> bool:
            nonlocal got
            cam.fire()
            try:
                frame = cam.read(2.0)
            except DeviceTimeout:
                return cam.device_stats["incomplete_buffers"] > 0
            got += 1
            assert frame.image.shape == (512, 512)
            return cam.device_stats["incomplete_buffers"] > 0

        wait_until(lost_some, WAIT_S, "a frame that lost packets")
        stats = cam.device_stats
    assert stats["missing_packets"] > 0 and stats["received_packets"] > 0
    assert stats["incomplete_buffers"] >= 1
    assert {"resend_requests", "resent_packets"} <= set(stats)


@pytest.fixture
def gige_config(tmp_path: Path) -> Path:
    from rigsync.calibration.io import save_calibration
    from rigsync.calibration.model import StereoCalibration

    K = np.array([[500.0, 0, 255.5], [0, 500.0, 255.5], [0, 0, 1]])
    calib = StereoCalibration(
        (512, 512), K, np.zeros(5), K.copy(), np.zeros(5), np.eye(3), np.array([-0.1, 0, 0])
    )
    save_calibration(tmp_path / "calib.yaml", calib)
    config = tmp_path / "rigs.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "rigs": [
                    {
                        "name": "gige",
                        "kind": "gige_pair",
                        "cameras": {"left": {"serial": "GV01"}, "right": {"serial": "GV02"}},
                        "trigger": {"port": "sim://", "rate_hz": 10},
                        "calibration": "calib.yaml",
                    }
                ]
            }
        )
    )
    return config


def test_a_gige_pair_pairs_at_the_trigger_rate_and_recovers_a_lost_camera(
    fakes: dict[str, FakeCamera], gige_config: Path
) -> None:
    def health() -> dict:
        return service.client.get("/rigs/gige/health").json()

    with serve(
        gige_config, until=first_scan("gige"), what="the GigE pair's first scan", timeout_s=WAIT_S
    ) as service:

        def books() -> tuple[int, int]:
            h = health()
            return h["pairs"], h["devices"]["trigger"]["counters"]["pulses"]

        wait_until(lambda: books()[0] >= 5, WAIT_S, "the first pairs")
        pairs0, pulses0 = books()  # from here on both cameras are up

        def one_pair_per_pulse() -> bool:  # pairs trail pulses by the ones in flight
            pairs, pulses = books()
            return pulses - pulses0 >= 30 and pairs - pairs0 >= 0.9 * (pulses - pulses0)

        wait_until(one_pair_per_pulse, WAIT_S, "a pair for each of 30 trigger pulses")
        h = health()
        left = h["devices"]["left"]["counters"]
        assert left["software_triggers"] >= h["pairs"] and "missing_packets" in left
        image = service.client.get("/rigs/gige/images/pair/latest")
        assert image.status_code == 200
        metrics = service.client.get("/metrics").text
        assert 'rigsync_camera_packets_total{device="left",outcome="missing",rig="gige"}' in metrics
        assert 'rigsync_camera_incomplete_frames_total{device="right",rig="gige"}' in metrics

        fakes["GV02"].stop()

        def degraded_naming_gv02() -> bool:
            rig = service.client.get("/rigs/gige").json()
            return rig["state"] == "degraded" and "GV02" in (rig["reason"] or "")

        wait_until(degraded_naming_gv02, WAIT_S, "the rig degraded, naming GV02")
        fakes["GV02"].start()
        before = health()["pairs"]

        def running_again() -> bool:
            rig = service.client.get("/rigs/gige").json()
            return rig["state"] == "running" and rig["pairs"] > before + 10

        wait_until(running_again, WAIT_S, "the rig running again on GV02")
        assert health()["devices"]["right"]["reconnects"] >= 1


def test_a_side_names_its_camera_once() -> None:
    from pydantic import ValidationError
    from rigsync.drivers.gige.family import GigESide

    assert GigESide(serial="GV01").identity() == {"serial": "GV01"}
    with pytest.raises(ValidationError, match="exactly one of serial, device_id, address"):
        GigESide(serial="GV01", address="127.0.0.1")
    with pytest.raises(ValidationError, match="got none"):
        GigESide()


def test_no_aravis_is_a_clear_not_found(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from rigsync.drivers.gige import api
    from rigsync.drivers.gige.camera import GigECamera

    monkeypatch.setenv(api.ENV_VAR, str(tmp_path / "libaravis-missing.so"))
    api.reset_api()
    with pytest.raises(DeviceNotFound, match=r"no such file; install Aravis 0\.8"):
        GigECamera("t.left", serial="GV01").open()
    monkeypatch.delenv(api.ENV_VAR)
    api.reset_api()


def test_check_config_names_a_side_that_names_two_cameras(tmp_path: Path) -> None:
    config = tmp_path / "rigs.yaml"
    config.write_text(
        "rigs:\n"
        "  - name: uw\n"
        "    kind: gige_pair\n"
        "    cameras:\n"
        "      left: {serial: GV01, address: 127.0.0.1}\n"
        "      right: {serial: GV02}\n"
        "    calibration: nope.yaml\n"
    )
    result = CliRunner().invoke(app, ["check-config", str(config)])
    assert result.exit_code == 2
    lines = result.stderr.splitlines()
    assert any(
        line.startswith(f"{config}:5: rigs[0].cameras.left: ")
        and "exactly one of serial, device_id, address, got serial, address" in line
        for line in lines
    ), lines


def test_the_right_camera_follows_the_left_cameras_gain(
    fakes: dict[str, FakeCamera], gige_config: Path
) -> None:
    """Gain mirroring on a GigE pair: the left's gain changed over HTTP, the
    runtime writes it to the right camera, whose frames then carry it."""
    doc = yaml.safe_load(gige_config.read_text())
    doc["rigs"][0]["cameras"].update(gain=3.0, auto_gain=False)
    gige_config.write_text(yaml.safe_dump(doc))
    with serve(
        gige_config, until=first_scan("gige"), what="the GigE pair's first scan", timeout_s=WAIT_S
    ) as service:
        resp = service.client.patch("/rigs/gige/camera", json={"side": "left", "gain": 6.0})
        assert resp.status_code == 200, resp.text

        def mirrored() -> bool:
            gain = service.client.get("/rigs/gige/health").json()["gain"]
            return gain["master"] == 6.0 and gain["slave"] == 6.0 and gain["writes"] >= 1

        wait_until(mirrored, WAIT_S, "the right camera at the left's gain")

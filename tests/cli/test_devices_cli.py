"""``rigsync devices``: nothing attached is an empty list and exit 0, missing
libusb or SDK is a reason in the answer (never a traceback), and the table."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
from rigsync.cli.main import app
from rigsync.drivers import discovery
from typer.testing import CliRunner

from tests.drivers.test_discovery import FakeSysfs, StubBackend

runner = CliRunner()


@pytest.fixture
def nothing_attached(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> FakeSysfs:
    """Every source stubbed empty: an empty sysfs, pyusb with no devices, no
    ports, and an SDK library path that does not exist."""
    from rigsync.drivers.ueye import api

    sysfs = FakeSysfs(tmp_path / "sys")
    monkeypatch.setattr(discovery, "SYSFS_ROOT", sysfs.root)
    monkeypatch.setattr(discovery, "USB_BACKEND", StubBackend([]))
    monkeypatch.setattr(discovery, "COMPORTS", lambda: [])
    monkeypatch.setenv("RIGSYNC_UEYE_LIB", str(tmp_path / "libueye_api.so"))
    api.reset_api()
    yield sysfs
    api.reset_api()


def test_json_with_nothing_attached(nothing_attached: FakeSysfs) -> None:
    result = runner.invoke(app, ["devices", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == []  # an empty list
    # the SDK is missing (said on stderr); everything else looked
    (why,) = result.stderr.splitlines()
    assert why.startswith("warning: ueye: not searched: ") and "IDS" in why


def test_table_with_nothing_attached(nothing_attached: FakeSysfs) -> None:
    result = runner.invoke(app, ["devices"])
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0] == "no devices found"
    assert lines[1].startswith("ueye: not searched: ")
    assert "Traceback" not in result.output


def test_json_entries_carry_path_and_warnings(
    nothing_attached: FakeSysfs, monkeypatch: pytest.MonkeyPatch
) -> None:
    sysfs = nothing_attached
    zed = sysfs.usb_device("1-3", 0x2B03, 0xF582, speed="480", serial="12345")
    sysfs.uvc(0, zed, 0x2B03, 0xF582, "ZED")
    port = SimpleNamespace(
        device="/dev/ttyACM0",
        vid=0x2341,
        pid=0x0043,
        serial_number="A1",
        manufacturer="Arduino",
        product="Uno",
        location="1-1:1.0",
    )
    monkeypatch.setattr(discovery, "COMPORTS", lambda: [port])

    result = runner.invoke(app, ["devices", "--json"])
    assert result.exit_code == 0, result.output
    devs = {d["path"]: d for d in json.loads(result.stdout)}
    assert set(devs) == {"/dev/video0", "/dev/ttyACM0"}
    zed_d = devs["/dev/video0"]
    assert set(zed_d) == {"kind", "vendor", "model", "serial", "address", "path", "warnings"}
    assert zed_d["kind"] == "zed" and zed_d["serial"] == "12345"
    assert zed_d["address"]["device"] == "/dev/video0"
    assert len(zed_d["warnings"]) == 1 and "USB 2" in zed_d["warnings"][0]
    assert devs["/dev/ttyACM0"]["address"]["port"] == "/dev/ttyACM0"
    assert devs["/dev/ttyACM0"]["warnings"] == []


def test_no_libusb_in_a_fresh_process_is_a_reason_not_a_traceback(tmp_path: Path) -> None:
    """The real command in its own interpreter, pyusb's backends all missing
    (as on a host without libusb) and no SDK."""
    code = (
        "import usb.backend.libusb1 as a, usb.backend.libusb0 as b, usb.backend.openusb as c\n"
        "for m in (a, b, c): m.get_backend = lambda *x, **k: None\n"
        "from rigsync.cli.main import app\n"
        "app(['devices', '--json'])\n"
    )
    env = {**os.environ, "RIGSYNC_UEYE_LIB": str(tmp_path / "libueye_api.so")}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr
    assert json.loads(out.stdout) == []
    said = out.stderr.splitlines()
    assert any(s.startswith("warning: usb: not searched: ") and "libusb" in s for s in said), said
    assert any(s.startswith("warning: ueye: not searched: ") for s in said), said

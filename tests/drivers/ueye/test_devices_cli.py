"""``rigsync devices --json`` lists the uEye cameras the SDK sees (the fake's
two here) and, where no SDK is installed, says so instead of failing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path


def devices(env: dict[str, str]) -> tuple[list[dict], str]:
    """The JSON list on stdout, and what stderr said."""
    out = subprocess.run(
        [sys.executable, "-m", "rigsync.cli.main", "devices", "--json"],
        capture_output=True,
        text=True,
        env={**os.environ, **env},
        check=True,
        timeout=60,
    )
    return json.loads(out.stdout), out.stderr


def test_devices_lists_the_fake_sdks_cameras(fake_ueye_lib: Path) -> None:
    found, said = devices({"RIGSYNC_UEYE_LIB": str(fake_ueye_lib)})
    cams = [d for d in found if d["kind"] == "ueye"]
    assert [(c["serial"], c["camera_id"]) for c in cams] == [("4102701234", 1), ("4102701235", 2)]
    assert [c["address"]["camera_id"] for c in cams] == [1, 2]  # as a rig config names it
    assert {c["model"] for c in cams} == {"UI-1221LE-M"}
    assert all(c["vendor"].startswith("IDS") and not c["address"]["in_use"] for c in cams)
    assert "ueye: not searched" not in said


def test_without_an_sdk_devices_says_what_to_install(tmp_path: Path) -> None:
    missing = tmp_path / "libueye_api.so"
    found, said = devices({"RIGSYNC_UEYE_LIB": str(missing)})
    assert not [d for d in found if d["kind"] == "ueye"]
    (why,) = [s for s in said.splitlines() if s.startswith("warning: ueye: not searched: ")]
    assert str(missing) in why and "IDS" in why

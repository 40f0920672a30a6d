"""Persisted changes survive a restart: a real uvicorn service started with a
config file takes a change with ``?persist=true``, is stopped, started again
from the same file, and runs with the change; and the document helpers
refuse what the file would refuse."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
import yaml
from rigsync.rig.config import load_config
from rigsync.rig.persist import (
    PersistError,
    persist_block,
    validate_posted_rig,
    validate_rig,
)

from tests.serving import serve

TOKEN = "persist-test-token-0123456789"
CONFIG = """\
# the bench rig
rigs:
  - kind: sim
    name: sim
    trigger: {port: "sim://", rate_hz: 5.0}
    cameras: {width: 376, height: 240}
    sim: {supersample: 1}
"""


@contextmanager
def service(config: Path) -> Iterator[httpx.Client]:
    """``rigsync serve --config config``, its client carrying the token (and
    patience: adding a rig builds and starts it within the request)."""
    with serve(config, token=TOKEN, timeout_s=30.0) as running:
        yield running.client


def test_persisted_settings_survive_a_restart(tmp_path: Path) -> None:
    config = tmp_path / "rigs.yaml"
    config.write_text(CONFIG)
    with service(config) as c:
        resp = c.patch("/rigs/sim/matcher?persist=true", json={"num_disparities": 96})
        assert resp.status_code == 200, resp.text
        resp = c.patch("/rigs/sim/camera?persist=true", json={"auto_gain": False, "gain": 25.0})
        assert resp.status_code == 200, resp.text
        resp = c.patch("/rigs/sim/trigger?persist=true", json={"rate_hz": 4.0})
        assert resp.status_code == 200, resp.text
        # a second rig, added and kept
        resp = c.post(
            "/rigs?persist=true",
            json={"kind": "sim", "name": "two", "trigger": {"port": "sim://", "rate_hz": 2.0}},
        )
        assert resp.status_code == 201, resp.text
    assert (tmp_path / "rigs.yaml.bak").is_file()
    loaded = load_config(config)
    assert [r.name for r in loaded.rigs] == ["sim", "two"]
    with service(config) as c:
        cams = c.patch("/rigs/sim/camera", json={}).json()["cameras"]
        assert cams["left"]["gain"] == 25.0 and cams["left"]["auto_gain"] is False
        trig = c.patch("/rigs/sim/trigger", json={}).json()
        assert trig["rate_hz"] == 4.0 and trig["running"] is True
        matcher = c.patch("/rigs/sim/matcher", json={}).json()["settings"]
        assert matcher["num_disparities"] == 96
        assert sorted(r["name"] for r in c.get("/rigs").json()) == ["sim", "two"]
        resp = c.delete("/rigs/two?persist=true")
        assert resp.status_code == 200
    assert [r.name for r in load_config(config).rigs] == ["sim"]


def test_a_persisted_change_the_file_refuses_leaves_it_alone(tmp_path: Path) -> None:
    config = tmp_path / "rigs.yaml"
    config.write_text(CONFIG)
    with pytest.raises(PersistError) as err:
        persist_block(config, "sim", "matcher", {"block_size": 4}, {})
    assert "block_size" in str(err.value)
    assert config.read_text() == CONFIG and not (tmp_path / "rigs.yaml.bak").exists()
    with pytest.raises(PersistError, match="no rig named 'other'"):
        persist_block(config, "other", "matcher", {"block_size": 5}, {})
    backup = persist_block(config, "sim", "scan", {"range_max": 20.0}, {})
    assert backup.read_text() == CONFIG
    assert yaml.safe_load(config.read_text())["rigs"][0]["scan"] == {"range_max": 20.0}
    assert load_config(config).rigs[0].scan.range_max == 20.0


def test_validate_rig_names_fields_inside_the_rig(tmp_path: Path) -> None:
    rig, problems = validate_rig({"kind": "sim", "name": "a", "cameras": {"exposure_ms": -1}})
    assert rig is None and [p.field for p in problems] == ["cameras.exposure_ms"]
    rig, problems = validate_rig({"kind": "sim", "name": "a", "calibration": "x.yaml"}, tmp_path)
    assert rig is None and problems[0].field == "calibration"
    assert "file not found" in problems[0].message
    rig, problems = validate_rig({"kind": "sim", "name": "a"})
    assert problems == [] and rig is not None and rig.name == "a"


def test_a_sinks_file_named_over_http_is_taken_inside_the_data_folder(tmp_path: Path) -> None:
    root = tmp_path / "data"
    root.mkdir()
    body = {
        "kind": "sim",
        "name": "a",
        "sinks": [{"kind": "mcap", "path": "flights/{rig}-{index}.mcap", "split_mb": 64}],
    }
    rig, problems, stored = validate_posted_rig(body, root, tmp_path)
    assert problems == [] and rig is not None
    (sink,) = rig.sinks
    assert sink.options() == {
        "path": str(root.resolve() / "flights" / "{rig}-{index}.mcap"),
        "split_mb": 64,
    }
    assert stored["sinks"][0]["path"] == "data/flights/{rig}-{index}.mcap"


def test_devices_and_replays_named_over_http_stay_in_the_data_folder(tmp_path: Path) -> None:
    """Camera devices may be /dev nodes; a replayed video, a serial port's
    path and a parameter folder are files, held inside the data folder."""
    root = tmp_path / "data"
    (root / "videos").mkdir(parents=True)
    (root / "cal.yaml").write_text("placeholder")  # existence is all validation asks here
    uvc = {
        "kind": "uvc_pair",
        "name": "u",
        "calibration": "cal.yaml",
        "cameras": {"left": {"device": "/dev/video0"}, "right": {"device": "videos/r.mp4"}},
        "trigger": {"port": "serial:///dev/ttyACM0"},
    }
    rig, problems, stored = validate_posted_rig(uvc, root, tmp_path)
    assert problems == [] and rig is not None
    assert rig.cameras.left.device == "/dev/video0"  # a device node, as given
    assert rig.cameras.right.device == str((root / "videos" / "r.mp4").resolve())
    assert rig.calibration == (root / "cal.yaml").resolve()
    # what goes into a config file in tmp_path names the same files from there
    assert stored["cameras"]["right"]["device"] == "data/videos/r.mp4"
    assert stored["calibration"] == "data/cal.yaml"
    assert uvc["cameras"]["right"]["device"] == "videos/r.mp4"  # the body is left as it was

    for where, value in [
        (("cameras", "right", "device"), "../elsewhere.mp4"),
        (("cameras", "left", "device"), "/var/lib/x.mp4"),
        (("trigger", "port"), "serial:///tmp/fake-port"),
    ]:
        body = yaml.safe_load(yaml.safe_dump(uvc))  # a deep copy
        target = body
        for key in where[:-1]:
            target = target[key]
        target[where[-1]] = value
        rig, problems, _ = validate_posted_rig(body, root, tmp_path)
        assert rig is None and [p.field for p in problems] == [".".join(where)], value
        assert repr(value) in problems[0].message

    # /dev holds devices, not everything under it: a disk, the world-writable
    # /dev/shm, a NUL byte (which no path has) are refused naming the field
    disk = next(
        e.path for e in os.scandir("/dev") if stat.S_ISBLK(e.stat(follow_symlinks=False).st_mode)
    )  # every machine has one (a loop device at least)
    for value in (disk, "/dev/shm", "/dev/shm/x", "/dev/ttyACM\x000"):
        body = yaml.safe_load(yaml.safe_dump(uvc))
        body["cameras"]["left"]["device"] = value
        rig, problems, _ = validate_posted_rig(body, root, tmp_path)
        assert rig is None and [p.field for p in problems] == ["cameras.left.device"], value
    # a character device reached through a link outside /dev is opened as checked
    link = root / "port"
    link.symlink_to("/dev/null")  # a character device every machine has
    body = yaml.safe_load(yaml.safe_dump(uvc))
    body["trigger"]["port"] = str(link)
    rig, problems, _ = validate_posted_rig(body, root, tmp_path)
    assert problems == [] and rig is not None and rig.trigger.port == "/dev/null"

    zed = {"kind": "zed", "name": "z", "cameras": {"factory_calibration_dir": "/etc"}}
    rig, problems, _ = validate_posted_rig(zed, root, tmp_path)
    assert rig is None and [p.field for p in problems] == ["cameras.factory_calibration_dir"]


def test_a_replays_recordings_named_over_http_stay_in_the_data_folder(tmp_path: Path) -> None:
    """A replay's file is held inside the data folder, and nothing outside it
    is read or told of: the same answer for a file there or not."""
    root = tmp_path / "data"
    root.mkdir()
    (tmp_path / "secret.mcap").write_text("not a recording")
    answers = []
    for name in (str(tmp_path / "secret.mcap"), str(tmp_path / "absent.mcap"), "../secret.mcap"):
        rig, problems, _ = validate_posted_rig({"kind": "replay", "name": "r", "file": name}, root)
        assert rig is None
        ((field, message),) = [(p.field, p.message) for p in problems]
        answers.append(message.replace(repr(name), "NAME"))
        assert field == "file" and "data folder" in message
    assert len(set(answers)) == 1  # nothing says whether the file exists
    # a symlink inside the folder that a glob finds, leading out of it
    (root / "flights").mkdir()
    (root / "flights" / "a.mcap").symlink_to(tmp_path / "secret.mcap")
    rig, problems, _ = validate_posted_rig(
        {"kind": "replay", "name": "r", "file": ["flights/*.mcap"]}, root
    )
    assert rig is None and "leads out of the service's data folder" in problems[0].message


def test_a_persisted_change_keeps_the_files_comments_style_and_layout(tmp_path: Path) -> None:
    """Only the changed value differs: comments, key order, flow mappings,
    quoting, the 4-space indent and the last newline stay as the user wrote them."""
    path = tmp_path / "rigs.yaml"
    before = (
        "# the bench rig\n"
        "rigs:\n"
        "    - name: sim  # the built-in one\n"
        "      kind: 'sim'\n"
        "      matcher: {block_size: 7, uniqueness_ratio: 10}  # tuned on the bench\n"
        "      scan:\n"
        "          range_max: 20.0  # the lab is small\n"
        "          range_min: 0.3\n"
    )
    path.write_text(before)
    persist_block(path, "sim", "matcher", {"uniqueness_ratio": 12}, {})
    after = path.read_text()
    assert after == before.replace("uniqueness_ratio: 10", "uniqueness_ratio: 12")
    assert load_config(path).rigs[0].matcher.uniqueness_ratio == 12
    assert (tmp_path / "rigs.yaml.bak").read_text() == before

    persist_block(path, "sim", "obstacles", {"stop_distance_m": 0.8}, {})
    assert after.splitlines()[:8] == path.read_text().splitlines()[:8]
    assert load_config(path).rigs[0].obstacles.stop_distance_m == 0.8


@pytest.mark.parametrize(
    "layout",
    [
        "rigs:\n  - name: sim\n    kind: sim\n    scan:\n      range_min: 0.3\n",
        "rigs:\n- name: sim\n  kind: sim\n  scan:\n    range_min: 0.3\n",
        "rigs:\n    -   name: sim\n        kind: sim\n        scan:\n            range_min: 0.3\n",
    ],
    ids=["dash-offset-2", "dash-at-parent", "four-spaces"],
)
def test_a_persisted_change_keeps_the_files_indentation(tmp_path: Path, layout: str) -> None:
    path = tmp_path / "rigs.yaml"
    path.write_text(layout)
    persist_block(path, "sim", "scan", {"range_min": 0.4}, {})
    assert path.read_text() == layout.replace("0.3", "0.4")

"""Changing rigs over HTTP (TestClient, the sim rig): every route's success
and failure bodies, and each change seen in the pairs that follow it."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from fastapi import FastAPI
from fastapi.testclient import TestClient
from rigsync.rig.config import load_config
from rigsync.server.app import create_app
from rigsync.server.routes.manage import router

from tests.waiting import wait_until

CONFIG = """\
rigs:
  - kind: sim
    name: sim
    trigger: {port: "sim://", rate_hz: 5.0}
"""


def with_manage(app: FastAPI) -> FastAPI:
    """The app with the management routes (until the app includes them itself)."""
    if not any(getattr(r, "path", "") == "/rigs/{rig}/camera" for r in app.routes):
        app.include_router(router)
    return app


@pytest.fixture(scope="module")
def config_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("manage") / "rigs.yaml"
    path.write_text(CONFIG)
    return path


@pytest.fixture(scope="module")
def app(config_file: Path) -> Iterator[FastAPI]:
    application = with_manage(create_app(load_config(config_file)))
    with TestClient(application):
        yield application


@pytest.fixture(scope="module")
def client(app: FastAPI) -> Iterator[TestClient]:
    c = TestClient(app)
    c.headers["Authorization"] = f"Bearer {app.state.token}"
    wait_until(lambda: c.get("/rigs/sim").json()["last_seq"] is not None, 60, "a first pair")
    yield c


def fields(resp) -> list[str]:
    return [d["field"] for d in resp.json()["detail"]]


def next_seq(client: TestClient, after: int, timeout: float = 30, rig: str = "sim") -> int:
    return wait_until(
        lambda: (
            (s := client.get(f"/rigs/{rig}").json()["last_seq"]) is not None and s > after and s
        ),
        timeout,
        f"a pair after {after}",
    )


def left_image(client: TestClient) -> np.ndarray:
    resp = client.get("/rigs/sim/images/left/latest")
    return cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_GRAYSCALE)


# -- auth and validation ------------------------------------------------------------------


def test_every_change_needs_the_token(app: FastAPI, client: TestClient) -> None:
    bare = TestClient(app)
    for method, path, body in [
        ("post", "/rigs/sim/stop", None),
        ("post", "/rigs/sim/start", None),
        ("patch", "/rigs/sim/camera", {"gain": 1.0}),
        ("patch", "/rigs/sim/matcher", {"num_disparities": 96}),
        ("delete", "/rigs/sim", None),
        ("post", "/rigs", {"kind": "sim", "name": "x"}),
    ]:
        resp = bare.request(method, path, json=body)
        assert resp.status_code == 401, (method, path, resp.text)
    assert client.get("/rigs/sim").json()["state"] == "running"  # nothing was stopped


def test_negative_exposure_is_422_naming_exposure_ms(client: TestClient) -> None:
    resp = client.patch("/rigs/sim/camera", json={"exposure_ms": -1})
    assert resp.status_code == 422
    detail = resp.json()["detail"]
    assert detail[0]["field"] == "cameras.exposure_ms"
    assert "-1" in detail[0]["message"]


def test_exposure_longer_than_a_frame_is_refused_by_the_config_rule(client: TestClient) -> None:
    resp = client.patch("/rigs/sim/camera", json={"exposure_ms": 60.0})  # 50 ms frame at 20 fps
    assert resp.status_code == 422 and fields(resp) == ["cameras.exposure_ms"]
    assert "shorter than one frame" in resp.json()["detail"][0]["message"]


def test_unknown_camera_key_and_wrong_type(client: TestClient) -> None:
    resp = client.patch("/rigs/sim/camera", json={"shutter": 1})
    assert resp.status_code == 422 and "shutter" in fields(resp)[0]
    resp = client.patch("/rigs/sim/camera", json={"gain": "5"})
    assert resp.status_code == 422 and fields(resp) == ["gain"]


def test_fps_cannot_change_live(client: TestClient) -> None:
    resp = client.patch("/rigs/sim/camera", json={"fps": 15.0})
    assert resp.status_code == 409 and fields(resp) == ["cameras.fps"]
    assert "cannot change its frame rate while running" in resp.json()["detail"][0]["message"]


def test_unknown_rig_is_404(client: TestClient) -> None:
    assert client.patch("/rigs/nope/camera", json={"gain": 1.0}).status_code == 404
    assert client.post("/rigs/nope/start").status_code == 404


# -- camera settings, live -----------------------------------------------------------------


def test_gain_under_auto_gain_is_409(client: TestClient) -> None:
    assert client.patch("/rigs/sim/camera", json={"auto_gain": True}).status_code == 200
    resp = client.patch("/rigs/sim/camera", json={"gain": 10.0})
    assert resp.status_code == 409 and fields(resp) == ["cameras.gain"]
    assert "auto_gain" in resp.json()["detail"][0]["message"]


def test_gain_is_applied_live_and_read_back_from_the_frames(client: TestClient) -> None:
    seq = client.get("/rigs/sim").json()["last_seq"]
    before = float(left_image(client)[120:360].mean())
    resp = client.patch("/rigs/sim/camera", json={"auto_gain": False, "gain": 40.0})
    assert resp.status_code == 200, resp.text
    cams = resp.json()["cameras"]
    assert cams["left"]["gain"] == 40.0 and cams["left"]["auto_gain"] is False
    next_seq(client, seq + 3)
    # both frames of the newest pairs carry the new gain (the right one through the mirror)
    health = wait_until(
        lambda: (
            (g := client.get("/rigs/sim/health").json()["gain"])["master"] == 40.0
            and g["slave"] == 40.0
            and g
        ),
        30,
        "pairs with gain 40 on both sides",
    )
    assert health["mismatch"] == 0.0
    after = float(left_image(client)[120:360].mean())
    assert after > 1.5 * before  # gain 40 is 2.2x the signal of gain 0
    client.patch("/rigs/sim/camera", json={"gain": 0.0})


def test_right_gain_under_mirroring_is_refused(client: TestClient) -> None:
    resp = client.patch("/rigs/sim/camera", json={"gain": 5.0, "side": "right"})
    assert resp.status_code == 422 and fields(resp) == ["cameras.gain"]
    assert "gain_mirroring" in resp.json()["detail"][0]["message"]


def test_exposure_on_one_side(client: TestClient) -> None:
    resp = client.patch("/rigs/sim/camera", json={"exposure_ms": 0.3, "side": "left"})
    assert resp.status_code == 200, resp.text
    cams = resp.json()["cameras"]
    assert cams["left"]["exposure_ms"] == 0.3 and cams["right"]["exposure_ms"] == 0.2
    resp = client.patch("/rigs/sim/camera", json={"exposure_ms": 0.2})
    assert {c["exposure_ms"] for c in resp.json()["cameras"].values()} == {0.2}


# -- matcher, scan, obstacles: from the next pair on ---------------------------------------


def test_matcher_num_disparities_changes_the_next_pairs(app: FastAPI, client: TestClient) -> None:
    rig = app.state.manager.get("sim")
    assert rig.latest.result.num_disparities == 64
    resp = client.patch("/rigs/sim/matcher", json={"num_disparities": 128})
    assert resp.status_code == 200, resp.text
    assert resp.json()["settings"]["num_disparities"] == 128
    seq = client.get("/rigs/sim").json()["last_seq"]
    next_seq(client, seq + 2)
    # every worker rebuilt its matcher: the newest pairs were matched over 128
    assert [rig.wait_result(s, 10).result.num_disparities for s in range(seq + 2, seq + 5)] == [
        128
    ] * 3
    assert client.get("/rigs/sim").json()["state"] == "running"
    client.patch("/rigs/sim/matcher", json={"num_disparities": 64})


def test_settings_are_read_with_a_get_that_needs_no_token(app: FastAPI, client: TestClient) -> None:
    """What an empty PATCH answers, without changing anything (and without the
    token, where reading is open)."""
    anonymous = TestClient(app)
    for block in ("camera", "trigger", "matcher", "scan", "obstacles"):
        read = anonymous.get(f"/rigs/sim/{block}")
        assert read.status_code == 200, (block, read.text)
        assert read.json() == client.patch(f"/rigs/sim/{block}", json={}).json(), block
    changed = client.patch("/rigs/sim/scan", json={"range_max": 25.0})
    try:
        assert anonymous.get("/rigs/sim/scan").json()["settings"]["range_max"] == 25.0
    finally:
        client.patch("/rigs/sim/scan", json={"range_max": 30.0})
    assert changed.status_code == 200
    assert anonymous.get("/rigs/nope/camera").status_code == 404


def test_matcher_values_the_config_refuses(client: TestClient) -> None:
    resp = client.patch("/rigs/sim/matcher", json={"block_size": 4})
    assert resp.status_code == 422 and fields(resp) == ["matcher.block_size"]
    assert "odd" in resp.json()["detail"][0]["message"]
    resp = client.patch("/rigs/sim/matcher", json={"bogus": 1})
    assert resp.status_code == 422 and fields(resp) == ["matcher.bogus"]
    # a range wider than the image would stall every pair for minutes
    resp = client.patch("/rigs/sim/matcher", json={"num_disparities": 100000})
    assert resp.status_code == 422 and fields(resp) == ["matcher"], resp.text
    assert "must be below the image width" in resp.json()["detail"][0]["message"]
    resp = client.patch("/rigs/sim/matcher", json={"algorithm": "bm", "block_size": 3})
    assert resp.status_code == 422 and fields(resp) == ["matcher.block_size"], resp.text
    assert "5..255 for StereoBM" in resp.json()["detail"][0]["message"]
    assert client.get("/rigs/sim").json()["state"] == "running"  # nothing was applied


def test_scan_range_max_in_the_next_scans(client: TestClient) -> None:
    resp = client.patch("/rigs/sim/scan", json={"range_max": 10.0})
    assert resp.status_code == 200 and resp.json()["settings"]["range_max"] == 10.0
    wait_until(
        lambda: client.get("/rigs/sim/scans/latest").json()["horizontal"]["range_max"] == 10.0,
        30,
        "a scan with range_max 10",
    )
    resp = client.patch("/rigs/sim/scan", json={"range_max": -1.0})
    assert resp.status_code == 422 and fields(resp) == ["scan.range_max"]
    client.patch("/rigs/sim/scan", json={"range_max": 30.0})


def test_an_empty_patch_reads_the_settings_and_touches_nothing(
    app: FastAPI, client: TestClient
) -> None:
    """The dashboard reads the settings with an empty PATCH: the rig's
    processing (its matcher, its pipeline's state) must stay as it is."""
    rig = app.state.manager.get("sim")
    pipeline, config = rig.pipeline, rig.config
    for block in ("matcher", "scan", "obstacles", "odometry"):
        resp = client.patch(f"/rigs/sim/{block}", json={})
        assert resp.status_code == 200, resp.text
        assert resp.json()["settings"] == getattr(config, block).model_dump(mode="json")
    assert rig.pipeline is pipeline and rig.config is config


def test_obstacles_block(app: FastAPI, client: TestClient) -> None:
    resp = client.patch("/rigs/sim/obstacles", json={"stop_distance_m": 1.25})
    assert resp.status_code == 200 and resp.json()["settings"]["stop_distance_m"] == 1.25
    assert app.state.manager.get("sim").config.obstacles.stop_distance_m == 1.25
    resp = client.patch("/rigs/sim/obstacles", json={"outlier_k": 0})
    assert resp.status_code == 422 and fields(resp) == ["obstacles.outlier_k"]


# -- trigger ----------------------------------------------------------------------------------


def test_trigger_limits(client: TestClient) -> None:
    resp = client.patch("/rigs/sim/trigger", json={"width_us": 200_000.0})
    assert resp.status_code == 422 and fields(resp)[0].startswith("trigger")
    assert "width_us" in resp.json()["detail"][0]["field"] + resp.json()["detail"][0]["message"]
    resp = client.patch("/rigs/sim/trigger", json={"rate_hz": 50.0})  # cameras run 20 fps
    assert resp.status_code == 422 and "rate_hz" in resp.json()["detail"][0]["message"]


def test_trigger_hold_and_resume(client: TestClient) -> None:
    resp = client.patch("/rigs/sim/trigger", json={"running": False})
    assert resp.status_code == 200 and resp.json()["running"] is False
    held = wait_until(
        lambda: (d := client.get("/rigs/sim").json())["state"] == "degraded" and d,
        30,
        "the rig degraded with its trigger held",
    )
    assert "stopped by request" in held["reason"]
    seq = held["last_seq"]
    resp = client.patch("/rigs/sim/trigger", json={"running": True, "rate_hz": 8.0})
    assert resp.status_code == 200 and resp.json() == {
        "rig": "sim",
        "rate_hz": 8.0,
        "width_us": 500.0,
        "running": True,
    }
    next_seq(client, seq)
    client.patch("/rigs/sim/trigger", json={"rate_hz": 5.0})


# -- rigs: add, stop, start, remove --------------------------------------------------------------


def test_add_a_rig_refused_like_the_file(client: TestClient) -> None:
    resp = client.post("/rigs", json={"kind": "sim", "name": "sim"})
    assert resp.status_code == 409 and fields(resp) == ["name"]
    resp = client.post("/rigs", json={"kind": "sim", "name": "two", "matcher": {"block_size": 4}})
    assert resp.status_code == 422 and fields(resp) == ["matcher.block_size"]
    resp = client.post("/rigs", json={"kind": "nosuch", "name": "two"})
    assert resp.status_code == 422 and fields(resp) == ["kind"]
    assert [r["name"] for r in client.get("/rigs").json()] == ["sim"]


def test_add_stop_start_remove(client: TestClient) -> None:
    body = {"kind": "sim", "name": "two", "trigger": {"port": "sim://", "rate_hz": 4.0}}
    resp = client.post("/rigs", json=body)
    assert resp.status_code == 201 and resp.json()["name"] == "two"
    wait_until(lambda: client.get("/rigs/two").json()["state"] == "running", 60, "two running")
    resp = client.post("/rigs/two/stop")
    assert resp.status_code == 200 and resp.json()["state"] == "stopped"
    seq = client.get("/rigs/two").json()["last_seq"]
    resp = client.post("/rigs/two/start")
    assert resp.status_code == 200
    wait_until(
        lambda: (client.get("/rigs/two").json()["last_seq"] or -1) > seq, 60, "pairs after restart"
    )
    resp = client.delete("/rigs/two")
    assert resp.status_code == 200 and resp.json() == {"name": "two", "removed": True}
    assert [r["name"] for r in client.get("/rigs").json()] == ["sim"]
    assert client.get("/rigs/two").status_code == 404


# -- persistence -------------------------------------------------------------------------------


def test_persist_without_a_config_file_is_409() -> None:
    app = with_manage(create_app())
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {app.state.token}"
        resp = c.patch("/rigs/sim/matcher?persist=true", json={"num_disparities": 96})
        assert resp.status_code == 409 and fields(resp) == ["persist"]
        assert "without a config file" in resp.json()["detail"][0]["message"]
        # refused before anything changed
        assert app.state.manager.get("sim").config.matcher.num_disparities == 64


def test_persist_writes_the_file_with_a_backup(
    app: FastAPI, client: TestClient, config_file: Path
) -> None:
    app.state.config_path = config_file
    before = config_file.read_text()
    resp = client.patch("/rigs/sim/matcher?persist=true", json={"uniqueness_ratio": 12})
    assert resp.status_code == 200, resp.text
    assert (config_file.parent / "rigs.yaml.bak").read_text() == before
    written = yaml.safe_load(config_file.read_text())
    assert written["rigs"][0]["matcher"] == {"uniqueness_ratio": 12}
    loaded = load_config(config_file).rigs[0]
    assert loaded.matcher == app.state.manager.get("sim").config.matcher
    resp = client.patch("/rigs/sim/camera?persist=true", json={"exposure_ms": 0.2, "side": "left"})
    assert resp.status_code == 409 and fields(resp) == ["side"]


# -- calibration ----------------------------------------------------------------------------------


def test_calibration_get_and_put(client: TestClient, app: FastAPI, tmp_path: Path) -> None:
    app.state.config_path = tmp_path / "rigs.yaml"
    resp = client.get("/rigs/sim/calibration")
    assert resp.status_code == 200 and resp.headers["content-type"].startswith("application/yaml")
    doc = yaml.safe_load(resp.text)
    assert doc["image_size"] == [752, 480]
    assert float(np.linalg.norm(doc["T"])) == pytest.approx(0.2155, rel=1e-6)

    wrong = {**doc, "image_size": [640, 480]}
    resp = client.put("/rigs/sim/calibration", content=yaml.safe_dump(wrong))
    assert resp.status_code == 422 and fields(resp)[0].startswith("calibration")
    resp = client.put("/rigs/sim/calibration", content=b"not: a calibration")
    assert resp.status_code == 422 and fields(resp) == ["calibration"]
    # impossible geometry: no baseline, a zero focal length, R not a rotation
    for key, value in (
        ("T", [0.0, 0.0, 0.0]),
        ("K1", [[0.0, 0, 376], [0, 0.0, 240], [0, 0, 1]]),
        ("R", [[2.0, 0, 0], [0, 1, 0], [0, 0, 1]]),
    ):
        bad = {**doc, key: value}
        for derived in ("E", "F", "R1", "R2", "P1", "P2", "Q"):
            bad.pop(derived, None)
        resp = client.put("/rigs/sim/calibration", content=yaml.safe_dump(bad))
        assert resp.status_code == 422 and fields(resp) == [f"calibration.{key}"], resp.text
    # and the rig kept the calibration it had
    kept = yaml.safe_load(client.get("/rigs/sim/calibration").text)
    assert float(np.linalg.norm(kept["T"])) == pytest.approx(0.2155, rel=1e-6)

    # twice the baseline: the box 4 m ahead must read 8 m once the maps switch
    doubled = {**doc, "T": (2 * np.asarray(doc["T"], dtype=float)).tolist()}
    for key in ("E", "F", "R1", "R2", "P1", "P2", "Q"):
        doubled.pop(key, None)
    resp = client.put("/rigs/sim/calibration", content=yaml.safe_dump(doubled))
    assert resp.status_code == 200, resp.text
    assert resp.json()["baseline_m"] == pytest.approx(2 * 0.2155, rel=1e-6)
    assert Path(resp.json()["stored"]).is_file()

    def box_m() -> float:
        r = client.get("/rigs/sim/depth/latest")
        depth = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)
        box = depth[200:280, 320:400]
        return float(np.median(box[box > 0])) / 1000.0

    wait_until(lambda: abs(box_m() - 8.0) < 0.3, 30, "the box at 8 m with twice the baseline")
    resp = client.put("/rigs/sim/calibration", content=yaml.safe_dump(doc))
    assert resp.status_code == 200
    wait_until(lambda: abs(box_m() - 4.0) < 0.15, 30, "the box back at 4 m")


def test_calibration_views_and_solve_refusals(client: TestClient) -> None:
    resp = client.post("/rigs/sim/calibration/views", json={"board": "9x6", "square_m": 0.06})
    assert resp.status_code == 200
    body = resp.json()
    assert body["kept"] is False and "no 9x6 board" in body["reason"] and body["views"] == 0
    resp = client.post("/rigs/sim/calibration/solve", json={"board": "9x6", "square_m": 0.06})
    assert resp.status_code == 422 and fields(resp) == ["views"]
    assert "at least 6" in resp.json()["detail"][0]["message"]
    resp = client.post("/rigs/sim/calibration/views", json={"board": "nine", "square_m": 0.06})
    assert resp.status_code == 422 and fields(resp) == ["board"]


# -- files named by a rig added over HTTP ---------------------------------------------------


def sim_calibration(client: TestClient, scale: float) -> str:
    """The sim rig's own calibration as YAML, its baseline ``scale`` times."""
    doc = yaml.safe_load(client.get("/rigs/sim/calibration").text)
    doc["T"] = (scale * np.asarray(doc["T"], dtype=float)).tolist()
    for key in ("E", "F", "R1", "R2", "P1", "P2", "Q"):
        doc.pop(key, None)
    return yaml.safe_dump(doc)


@pytest.fixture
def sandbox(app: FastAPI, tmp_path: Path) -> Iterator[Path]:
    """The service started from ``tmp_path/etc/rigs.yaml`` with ``data_dir: data``;
    ``tmp_path/outside.yaml`` lies outside both."""
    folder = tmp_path / "etc"
    (folder / "data" / "cal").mkdir(parents=True)
    (folder / "rigs.yaml").write_text(CONFIG)
    service = app.state.manager.config.service
    before = (app.state.config_path, service.data_dir)
    app.state.config_path = folder / "rigs.yaml"
    service.data_dir = Path("data")
    try:
        yield folder / "data"
    finally:
        app.state.config_path, service.data_dir = before


def test_files_outside_the_data_folder_are_refused(
    client: TestClient, sandbox: Path, tmp_path: Path
) -> None:
    outside = tmp_path / "outside.yaml"
    outside.write_text(sim_calibration(client, 1.0))
    (sandbox / "link.yaml").symlink_to(outside)
    (sandbox.parent / "beside.yaml").write_text(outside.read_text())  # the config's folder
    for field, value in [
        ("calibration", str(outside)),  # absolute, outside
        ("calibration", "../../outside.yaml"),  # .. out of the folder
        ("calibration", "cal/../../beside.yaml"),  # .. into the config's folder, not data_dir
        ("calibration", "link.yaml"),  # a symlink leading out
        ("calibration", "../../no-such-file.yaml"),  # same answer whether it exists or not
        ("range_curve", "../../outside.yaml"),
        ("trigger.port", "/etc/hostname"),  # a port is a device under /dev
        ("sinks[0].path", "../../flight.mcap"),  # a recorder's file, a sink option
        ("sinks[0].path", "/etc/cron.d/x.mcap"),
    ]:
        body: dict = {"kind": "sim", "name": "boxed"}
        if field == "trigger.port":
            body["trigger"] = {"port": value}
        elif field.startswith("sinks"):
            body["sinks"] = [{"kind": "mcap", "path": value}]
        else:
            body[field] = value
        resp = client.post("/rigs", json=body)
        assert resp.status_code == 422, (field, value, resp.text)
        (problem,) = resp.json()["detail"]
        assert problem["field"] == field
        assert repr(value) in problem["message"] and "data folder" in problem["message"]
    assert client.get("/rigs/boxed").status_code == 404


def test_a_relative_file_is_taken_inside_the_data_folder_and_used(
    client: TestClient, sandbox: Path
) -> None:
    (sandbox / "cal" / "doubled.yaml").write_text(sim_calibration(client, 2.0))
    body = {
        "kind": "sim",
        "name": "boxed",
        "calibration": "cal/doubled.yaml",
        "trigger": {"port": "sim://", "rate_hz": 4.0},
    }
    resp = client.post("/rigs?persist=true", json=body)
    assert resp.status_code == 201, resp.text
    try:
        wait_until(
            lambda: client.get("/rigs/boxed/calibration").status_code == 200, 60, "boxed started"
        )
        used = yaml.safe_load(client.get("/rigs/boxed/calibration").text)
        assert float(np.linalg.norm(used["T"])) == pytest.approx(2 * 0.2155, rel=1e-6)
        # the file written back names the same file, relative to its own folder
        written = yaml.safe_load((sandbox.parent / "rigs.yaml").read_text())
        assert written["rigs"][-1]["calibration"] == "data/cal/doubled.yaml"
    finally:
        client.delete("/rigs/boxed")


# -- guided calibration, from the board the sim rig holds up ---------------------------------

BOARD_CONFIG = """\
rigs:
  - kind: sim
    name: cal
    trigger: {port: "sim://", rate_hz: 5.0}
    sim: {box: null, board: {hold_s: 0.5, poses: 40}}
"""
# each pose is held longer than a view request takes on a loaded machine, so
# every pose is seen and the views kept depend on the poses, not on the speed
WANTED_VIEWS = 15


def test_guided_calibration_keeps_views_and_solves_the_sims_geometry(tmp_path: Path) -> None:
    """Views kept as the board moves, solved, checked against the sim's exact
    calibration (what the rig runs with before), and the rig switched to it."""
    config = tmp_path / "rigs.yaml"
    config.write_text(BOARD_CONFIG)
    app = with_manage(create_app(load_config(config), config))
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {app.state.token}"
        wait_until(lambda: c.get("/rigs/cal/calibration").status_code == 200, 60, "cal running")
        exact = yaml.safe_load(c.get("/rigs/cal/calibration").text)
        board = {"board": "9x6", "square_m": 0.06}
        seq, views, kept_seqs = -1, 0, []
        deadline = time.monotonic() + 240  # the 40 poses go round in 20 s
        while views < WANTED_VIEWS:
            assert time.monotonic() < deadline, f"only {views} views kept"
            next_seq(c, seq, rig="cal")
            resp = c.post("/rigs/cal/calibration/views", json=board)
            assert resp.status_code == 200, resp.text
            body = resp.json()
            seq = body["seq"]
            if body["kept"]:
                kept_seqs.append(seq)
            else:  # a pose already kept, or the board half out of view: say why
                assert body["reason"], body
            assert body["views"] == len(kept_seqs)
            views = body["views"]
        assert len(set(kept_seqs)) == WANTED_VIEWS  # each view its own pair

        resp = c.post("/rigs/cal/calibration/solve", json=board)
        assert resp.status_code == 200, resp.text
        solved = resp.json()
        assert solved["applied"] is True
        assert solved["report"]["rms"] < 0.5, solved["report"]

        used = yaml.safe_load(c.get("/rigs/cal/calibration").text)
        assert used != exact  # the rig now runs the solved calibration, not its own
        fx, fx_exact = used["K1"][0][0], exact["K1"][0][0]
        assert fx == pytest.approx(fx_exact, rel=0.01)
        baseline = float(np.linalg.norm(used["T"]))
        assert baseline == pytest.approx(float(np.linalg.norm(exact["T"])), rel=0.01)
        stored = tmp_path / "cal.calibration.yaml"  # beside the config file
        assert yaml.safe_load(stored.read_text())["K1"] == used["K1"]


def test_a_trigger_change_keeps_the_implicit_port_through_a_restart(tmp_path: Path) -> None:
    """A sim rig whose file has no trigger block runs on its implicit trigger
    (``port: sim://``): a rate change merged into an empty block must not turn
    it into the trigger block's own default (``auto``, a board search), neither
    live after a stop and start nor in the file written with ``?persist=true``."""
    path = tmp_path / "rigs.yaml"
    path.write_text("rigs:\n  - kind: sim\n    name: plain\n")
    app = with_manage(create_app(load_config(path), config_path=path))
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {app.state.token}"
        wait_until(lambda: c.get("/rigs/plain").json()["state"] == "running", 60, "running")
        resp = c.patch("/rigs/plain/trigger?persist=true", json={"rate_hz": 15.0})
        assert resp.status_code == 200, resp.text
        assert c.post("/rigs/plain/stop").status_code == 200
        assert c.post("/rigs/plain/start").status_code == 200
        seq = c.get("/rigs/plain").json()["last_seq"] or 0
        next_seq(c, seq, rig="plain")  # new pairs: the trigger was found again
        detail = c.get("/rigs/plain").json()
        assert detail["state"] == "running", detail.get("reason")
    written = load_config(path).rigs[0]
    assert written.trigger is not None
    assert (written.trigger.port, written.trigger.rate_hz) == ("sim://", 15.0)

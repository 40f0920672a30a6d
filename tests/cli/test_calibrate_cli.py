"""rigsync calibrate / convert-calib / fit-range, as a person runs them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from rigsync.calibration.io import load_any, load_calibration, save_as
from rigsync.calibration.model import StereoCalibration
from rigsync.cli.main import app
from rigsync.drivers.sim import SimConfig, stereo_geometry
from rigsync.drivers.sim.board import Board, BoardRenderer, board_poses, render_pair
from typer.testing import CliRunner

from tests.conftest import free_port

W, H = 752, 480
runner = CliRunner()


def truth() -> StereoCalibration:
    g = stereo_geometry(SimConfig(), W, H)
    return StereoCalibration.of_geometry(g)


@pytest.fixture(scope="module")
def board_images(tmp_path_factory) -> Path:
    """16 good pairs, one pair without a board and one with the board cut off."""
    root = tmp_path_factory.mktemp("boards")
    (root / "left").mkdir()
    (root / "right").mkdir()
    g = stereo_geometry(SimConfig(), W, H)
    board = Board(9, 6, 0.06)
    renderers = (BoardRenderer(g.left), BoardRenderer(g.right))
    for k, pose in enumerate(
        board_poses(board, [g.left, g.right], 16, seed=5, distance_m=(0.6, 1.3))
    ):
        left, right = render_pair(board, pose, renderers, seed=k)
        cv2.imwrite(str(root / "left" / f"l{k:02d}.png"), left)
        cv2.imwrite(str(root / "right" / f"r{k:02d}.png"), right)
    blank = np.full((H, W), 100, np.uint8)
    cv2.imwrite(str(root / "left" / "l90.png"), blank)
    cv2.imwrite(str(root / "right" / "r90.png"), blank)
    return root


def calibrate_args(board_images: Path, out: Path) -> list[str]:
    """``rigsync calibrate`` on the rendered board pairs, writing ``out``."""
    return [
        "calibrate",
        "--left",
        str(board_images / "left" / "*.png"),
        "--right",
        str(board_images / "right" / "*.png"),
        "--board",
        "9x6",
        "--square",
        "0.06",
        "-o",
        str(out),
    ]


def test_calibrate_from_files_json(board_images: Path, tmp_path: Path) -> None:
    out = tmp_path / "calib.yaml"
    preview = tmp_path / "preview.png"
    exact = tmp_path / "exact.yaml"
    save_as(truth(), exact, "opencv")
    result = runner.invoke(
        app,
        [
            *calibrate_args(board_images, out),
            "--preview",
            str(preview),
            "--compare",
            str(exact),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)  # exactly one JSON object on stdout
    assert doc["pairs_found"] == 16 and doc["pairs_used"] >= 15
    blank = str(board_images / "left" / "l90.png")
    assert {"file": blank, "reason": "not found"} in doc["rejected"]
    assert doc["rms"] < 0.3
    assert doc["rectified_row_err_px"]["median"] < 0.1
    assert set(doc["coverage"]) == {"left", "right"}
    assert doc["image_size"] == [W, H]
    assert len(doc["per_view"]) == doc["pairs_used"]
    selection = doc["model_selection"]  # --model auto is the default
    assert doc["model"] == selection["chosen"]
    assert {c["model"] for c in selection["candidates"]} >= {"constrained", "plumb_bob"}
    assert selection["chosen"] in selection["why"]
    for key, diff in doc["compare"].items():
        assert abs(diff) < 0.5, key
    calib = load_calibration(out)
    assert calib.baseline_m == pytest.approx(0.2155, rel=0.005)
    img = cv2.imread(str(preview))
    assert img.shape == (H, 2 * W, 3)


def long_folder(tmp_path: Path) -> Path:
    """A folder whose path is over 150 characters, [bold] in it as rich markup would read it."""
    folder = tmp_path / ("[bold]deep-" * 8) / ("x" * 60)
    folder.mkdir(parents=True)
    assert len(str(folder)) > 150
    return folder


NARROW = {"COLUMNS": "40"}


def test_calibrate_table(board_images: Path, tmp_path: Path) -> None:
    # the table's sections, from half the pairs (the JSON test checks the figures)
    args = calibrate_args(board_images, tmp_path / "c.yaml")
    args[2], args[4] = (
        str(board_images / side / f"{side[0]}0[0-7].png") for side in ("left", "right")
    )
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "rectified row error" in result.stdout and "pairs found / used" in result.stdout
    assert "model selection" in result.stdout and "chosen " in result.stdout
    # progress, on stderr (no terminal here: plain lines): the views found, the fits
    err = result.stderr.splitlines()
    assert "detecting board: 8 of 8 pairs" in err
    assert "board found in both views of 8 of 8 pairs" in err
    fits = [line for line in err if line.startswith("fitting lens models: ")]
    # 5 models on all 8 views, then 5 x 8 held-out fits: the last line says all 45
    assert fits[-1].startswith("fitting lens models: 45 of 45 fits (")
    for model in ("constrained_same_focal", "sample_rational", "plumb_bob", "rational"):
        assert any(f"({model}, all 8 views)" in line for line in fits)


def test_the_calibrate_table_keeps_its_columns_when_piped(
    board_images: Path, tmp_path: Path
) -> None:
    """Piped (as here: stdout is no terminal), rich assumed 80 columns and cut
    the model selection's seven columns with an ellipsis; every header is whole,
    on one line."""
    args = calibrate_args(board_images, tmp_path / "c.yaml")
    args[2], args[4] = (
        str(board_images / side / f"{side[0]}0[0-7].png") for side in ("left", "right")
    )
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    headers = ("model", "free", "RMS", "held-out row rms", "median", "p95", "reproj")
    assert any(all(h in line for h in headers) for line in result.stdout.splitlines())
    assert "…" not in result.stdout


@pytest.mark.integration
def test_guided_calibration_says_what_it_sees_and_how_the_sim_shows_a_board(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The built-in sim rig shows no board: guided capture says so while it
    looks (every STATUS_S, here shortened), with the line that makes it show one,
    instead of nothing until its timeout."""
    from rigsync.cli import calibrate as calibrate_cli

    from tests.serving import serve

    assert calibrate_cli.STATUS_S < 5  # "within 5 s" of starting, at the real pace
    monkeypatch.setattr(calibrate_cli, "STATUS_S", 0.2)
    out = tmp_path / "guided.yaml"
    with serve(rate_hz=5.0, small=True) as service:
        args = ["calibrate", "--rig", "sim", "--url", service.url, "--board", "9x6"]
        args += ["--square", "0.06", "--views", "5", "--timeout", "3", "-o", str(out)]
        result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    status = [line for line in result.stderr.splitlines() if line.startswith("looking: ")]
    assert any("a 9x6 board in both views of 0, 0/5 views kept" in s for s in status), status
    assert any(s.endswith("sim: {board: {hold_s: 1.0}}") for s in status), status
    assert not out.exists()


def test_calibrate_errors_are_one_line_whatever_the_width(tmp_path: Path) -> None:
    folder = long_folder(tmp_path)
    args = ["--board", "9x6", "--square", "0.06", "-o", str(folder / "c.yaml")]
    pattern = str(folder / "*.nothing")
    none = runner.invoke(app, ["calibrate", "--left", pattern, "--right", "x", *args], env=NARROW)
    assert none.exit_code == 2
    assert none.stderr.splitlines() == [f"error: --left {pattern!r} matches no files"]
    bad = runner.invoke(
        app,
        ["calibrate", "--left", pattern, "--right", "x", "--board", "9by6", *args[2:]],
        env=NARROW,
    )
    assert bad.exit_code == 2
    assert bad.stderr.splitlines() == [
        "error: --board: board must be COLSxROWS inner corners like 9x6, got '9by6'"
    ]
    assert list(folder.iterdir()) == []


def test_an_unreadable_image_is_rejected_with_the_reason(
    board_images: Path, tmp_path: Path
) -> None:
    folder = long_folder(tmp_path)
    for side in ("left", "right"):
        (folder / side).mkdir()
        for src in sorted((board_images / side).glob("*.png"))[:6]:
            (folder / side / src.name).write_bytes(src.read_bytes())
    broken = folder / "left" / "l00.png"
    broken.write_bytes(b"not a png")
    args = calibrate_args(folder, folder / "c.yaml")
    result = runner.invoke(app, [*args, "--model", "constrained", "--json"], env=NARROW)
    assert result.exit_code == 0, result.output
    assert "findDecoder" not in result.output and "WARN" not in result.output
    doc = json.loads(result.stdout)
    assert {"file": str(broken), "reason": "not an image OpenCV can decode (9 bytes)"} in doc[
        "rejected"
    ]
    assert doc["model"] == "constrained" and doc["model_selection"] is None


def test_convert_calib_round_trip(tmp_path: Path) -> None:
    src = tmp_path / "calib.yaml"
    save_as(truth(), src, "rigsync")
    for fmt, dest in (("opencv", tmp_path / "stereo.yml"), ("ros", tmp_path / "ros")):
        result = runner.invoke(app, ["convert-calib", str(src), str(dest), "--to", fmt])
        assert result.exit_code == 0, result.output
        back = load_any(dest, image_size=(W, H))
        np.testing.assert_allclose(back.K1, truth().K1, rtol=1e-9)
        np.testing.assert_allclose(back.T, truth().T, rtol=1e-9, atol=1e-12)
    missing = runner.invoke(app, ["convert-calib", str(tmp_path / "nope.yaml"), "x", "--to", "ros"])
    assert missing.exit_code == 2


def test_a_calibration_that_cannot_be_written_is_one_line(tmp_path: Path) -> None:
    """Under a file: each writing command names its option, the path and why."""
    src = tmp_path / "calib.yaml"
    save_as(truth(), src, "rigsync")
    (tmp_path / "afile").write_text("")
    dest = tmp_path / "afile" / "out.yaml"
    for args, option in (
        (["convert-calib", str(src), str(dest), "--to", "rigsync"], "DEST"),
        (["calibration", "export", "--rig", "sim", "-o", str(dest)], "--output"),
    ):
        result = runner.invoke(app, args)
        assert result.exit_code == 2
        (err,) = result.stderr.splitlines()
        assert err.startswith(f"error: {option} {dest}: cannot write: ")
        assert not dest.parent.is_dir()


def test_fit_range(tmp_path: Path) -> None:
    points = tmp_path / "points.csv"
    points.write_text(
        "disparity,range_m\n135,5.39\n153,4.05\n184,2.87\n171,3.28\n197,2.75\n216,2.06\n"
    )
    out = tmp_path / "curve.yaml"
    result = runner.invoke(
        app, ["fit-range", "--points", str(points), "--model", "inverse", "-o", str(out), "--json"]
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["model"] == "inverse" and set(doc["params"]) == {"a", "d0"}
    assert doc["rms_m"] < 0.15 and out.exists()


def test_guided_calibration_from_a_running_sim_rig(tmp_path: Path) -> None:
    """The sim rig holds a board up in ever new poses; calibrate --rig collects
    distinct views over HTTP and calibrates from them."""
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(
        "rigs:\n  - name: cal\n    kind: sim\n"
        # 5 Hz: frames enough for every pose (2.5 each), and a quarter of 20 Hz's matching
        '    trigger: {port: "sim://", rate_hz: 5.0}\n'
        "    sim: {box: null, board: {hold_s: 0.5, poses: 20}}\n"
    )
    port = free_port()
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rigsync.cli.main",
            "serve",
            "--config",
            str(cfg),
            "--port",
            str(port),
            "--log-level",
            "warning",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        env={**os.environ},
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{url}/rigs/cal/images/pair/latest").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            time.sleep(0.3)
        out = tmp_path / "guided.yaml"
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "rigsync.cli.main",
                "calibrate",
                "--rig",
                "cal",
                "--url",
                url,
                "--board",
                "9x6",
                "--square",
                "0.06",
                "--views",
                "10",
                "--timeout",
                "120",
                "-o",
                str(out),
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=180,
            check=False,
        )
        assert proc.returncode == 0, proc.stderr
        doc = json.loads(proc.stdout)
        assert doc["pairs_used"] >= 9 and doc["rms"] < 0.5
        calib = load_calibration(out)
        t = truth()
        assert calib.K1[0, 0] == pytest.approx(t.K1[0, 0], rel=0.01)
        assert calib.baseline_m == pytest.approx(0.2155, rel=0.01)
    finally:
        server.terminate()
        server.wait(timeout=10)


def turned_pair(extra_deg: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The sim scene after the right camera turned by ``extra_deg`` (x, y, z)."""
    from rigsync.drivers.sim import Scene, SceneView

    base = SimConfig(ground=True)
    rot = tuple(a + b for a, b in zip(base.right_rotation_deg, extra_deg, strict=True))
    cfg = base.model_copy(update={"right_rotation_deg": rot})
    g = stereo_geometry(cfg, W, H)
    rng = np.random.default_rng(1)
    out = []
    for cam in (g.left, g.right):
        radiance, _ = SceneView(Scene(cfg), cam, 2).render(0.0)
        noisy = radiance * 200 + rng.normal(0, 1.5, radiance.shape)
        out.append(np.clip(noisy, 0, 255).astype(np.uint8))
    return out[0], out[1]


def true_rows(calib: StereoCalibration, extra_deg: tuple[float, float, float]) -> float:
    """Median |dy| under ``calib``'s rectification of true matches of the turned rig:
    points 2..12 m away anywhere in the left image, projected through both cameras."""
    from rigsync.calibration.rectify import row_diffs
    from rigsync.drivers.sim.scene import undistort_points

    base = SimConfig()
    rot = tuple(a + b for a, b in zip(base.right_rotation_deg, extra_deg, strict=True))
    g = stereo_geometry(base.model_copy(update={"right_rotation_deg": rot}), W, H)
    rng = np.random.default_rng(2)
    uv = np.column_stack([rng.uniform(0, W, 3000), rng.uniform(0, H, 3000)])
    z = rng.uniform(2.0, 12.0, 3000)
    rays = undistort_points(uv.reshape(-1, 1, 2), g.left.K, g.left.D).reshape(-1, 2)
    points = np.column_stack([rays * z[:, None], z])
    dy = row_diffs(calib, calib.rectify(0.0), g.left.project(points), g.right.project(points))
    return float(np.median(np.abs(dy)))


def test_autorect_restores_the_rows_of_a_turned_camera(tmp_path: Path) -> None:
    """The right camera turned by 0.3 degrees after calibration: the file's rows
    disagree by pixels; the corrected file brings them under 0.1 px."""
    left, right = turned_pair((0.3, 0.0, 0.0))
    cv2.imwrite(str(tmp_path / "l.png"), left)
    cv2.imwrite(str(tmp_path / "r.png"), right)
    calib = tmp_path / "calib.yaml"
    save_as(truth(), calib, "rigsync")
    out = tmp_path / "fixed.yaml"
    args = ["autorect", "--calib", str(calib), "--left", str(tmp_path / "l.png")]
    args += ["--right", str(tmp_path / "r.png"), "-o", str(out)]
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["before"]["error_px"] > 1.0
    assert doc["after"]["error_px"] < 0.1
    assert doc["rotation_deg"][0] == pytest.approx(0.3, abs=0.03)
    # judged again by the turned rig's true geometry, not by the fit's own matches
    fixed = load_calibration(out)
    assert true_rows(fixed, (0.3, 0.0, 0.0)) < 0.1
    assert true_rows(truth(), (0.3, 0.0, 0.0)) > 1.0
    table = runner.invoke(app, [*args[:-1], str(tmp_path / "fixed2.yaml")])
    assert table.exit_code == 0 and "row error median" in table.stdout
    missing = runner.invoke(app, [*args[:3], "--left", str(tmp_path / "no.png"), *args[5:]])
    assert missing.exit_code == 2
    assert missing.stderr.splitlines() == [f"error: --left {tmp_path / 'no.png'}: no such file"]


def test_calibration_export_feeds_rigsync_depth(tmp_path: Path) -> None:
    """`calibration export --rig sim` writes the built-in sim rig's exact calibration,
    and `rigsync depth` with it measures the sim box at its true 4.0 m."""
    from rigsync.drivers.sim import Scene, SceneView

    out = tmp_path / "sim.yaml"
    result = runner.invoke(app, ["calibration", "export", "--rig", "sim", "-o", str(out)])
    assert result.exit_code == 0, result.output
    exported = load_any(out)
    np.testing.assert_allclose(exported.K1, truth().K1, rtol=1e-12)
    np.testing.assert_allclose(exported.T, truth().T, rtol=1e-12)
    g = stereo_geometry(SimConfig(), W, H)
    for name, cam in (("l.png", g.left), ("r.png", g.right)):
        image = (SceneView(Scene(SimConfig()), cam, 2).render(0.0)[0] * 200).astype(np.uint8)
        cv2.imwrite(str(tmp_path / name), image)
    depth = runner.invoke(
        app,
        [
            *("depth", "--calib", str(out), "--left", str(tmp_path / "l.png")),
            *("--right", str(tmp_path / "r.png"), "--out", str(tmp_path / "depth"), "--json"),
        ],
    )
    assert depth.exit_code == 0, depth.output
    summary = json.loads(depth.stdout)
    assert summary["nearest_obstacle"]["range_m"] == pytest.approx(4.0, rel=0.03)
    # other formats, and a rig of a config file with its own sim optics
    cfg = tmp_path / "rigs.yaml"
    cfg.write_text("rigs:\n  - name: wide\n    kind: sim\n    sim: {baseline_m: 0.3}\n")
    ros = runner.invoke(
        app,
        [
            *("calibration", "export", "--config", str(cfg), "--rig", "wide"),
            *("--to", "ros", "-o", str(tmp_path / "ros")),
        ],
    )
    assert ros.exit_code == 0, ros.output
    assert load_any(tmp_path / "ros", image_size=(W, H)).baseline_m == pytest.approx(0.3)
    nope = runner.invoke(
        app, ["calibration", "export", "--rig", "nope", "-o", str(tmp_path / "x.yaml")]
    )
    assert nope.exit_code == 2 and nope.stderr.startswith("error: --rig 'nope': no such rig")
    assert not (tmp_path / "x.yaml").exists()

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
from rigsync.drivers.sim import SimConfig, stereo_geometry
from rigsync.drivers.sim.board import Board, BoardRenderer, board_poses, render_pair
from rigsync.server.cli import app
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
    for key, diff in doc["compare"].items():
        assert abs(diff) < 0.5, key
    calib = load_calibration(out)
    assert calib.baseline_m == pytest.approx(0.2155, rel=0.005)
    img = cv2.imread(str(preview))
    assert img.shape == (H, 2 * W, 3)


def test_calibrate_table_and_errors(board_images: Path, tmp_path: Path) -> None:
    args = calibrate_args(board_images, tmp_path / "c.yaml")
    result = runner.invoke(app, args)
    assert result.exit_code == 0
    assert "rectified row error" in result.stdout and "pairs found / used" in result.stdout
    bad = runner.invoke(app, [*args[:-4], "--board", "9by6", "--square", "0.06", "-o", "x.yaml"])
    assert bad.exit_code == 2 and "--board" in bad.output
    none = runner.invoke(
        app,
        [
            "calibrate",
            "--left",
            str(tmp_path / "*.nothing"),
            "--right",
            "x",
            "--board",
            "9x6",
            "--square",
            "0.06",
            "-o",
            "x.yaml",
        ],
    )
    assert none.exit_code == 2 and "matches no files" in none.output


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
        "    sim: {box: null, board: {hold_s: 0.5, poses: 20}}\n"
    )
    port = free_port()
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rigsync.server.cli",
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
                "rigsync.server.cli",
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

"""The rigsync command: help, version, config errors refused before serving."""

from __future__ import annotations

from pathlib import Path

import pytest
from rigsync.server.app import version
from rigsync.server.cli import app
from typer.testing import CliRunner

runner = CliRunner()


def test_version() -> None:
    result = runner.invoke(app, ["version"])
    assert result.exit_code == 0
    assert result.output.strip() == f"rigsync {version()}"


def test_help_of_each_command_stands_alone() -> None:
    for cmd, words in (
        ("serve", ["--config", "--host", "--port", "simulated rig"]),
        ("check-config", ["FILE", "LINE"]),
        ("version", ["version"]),
    ):
        result = runner.invoke(app, [cmd, "--help"])
        assert result.exit_code == 0
        for w in words:
            assert w in result.output, (cmd, w)


def test_serve_refuses_a_bad_config(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("rigs:\n  - name: a\n    kind: sim\n    matcher: {num_disparities: 20}\n")
    result = runner.invoke(app, ["serve", "--config", str(bad)])
    assert result.exit_code == 2
    assert "rigs[0].matcher.num_disparities: must be divisible by 16, got 20" in result.output


def test_depth_command_writes_every_output(tmp_path: Path) -> None:
    import json

    import cv2
    import numpy as np
    from rigsync.calibration.io import save_as
    from rigsync.calibration.model import StereoCalibration
    from rigsync.drivers.sim import Scene, SceneView, SimConfig, stereo_geometry

    cfg = SimConfig()
    g = stereo_geometry(cfg, 752, 480)
    scene = Scene(cfg)
    for name, cam in (("l.png", g.left), ("r.png", g.right)):
        cv2.imwrite(
            str(tmp_path / name), (SceneView(scene, cam, 2).render(0.0)[0] * 200).astype(np.uint8)
        )
    calib = StereoCalibration.of_geometry(g)
    save_as(calib, tmp_path / "calib.yml", "opencv")
    out = tmp_path / "out"
    result = runner.invoke(
        app,
        [
            "depth",
            "--calib",
            str(tmp_path / "calib.yml"),
            "--left",
            str(tmp_path / "l.png"),
            "--right",
            str(tmp_path / "r.png"),
            "--out",
            str(out),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["nearest_obstacle"]["range_m"] == pytest.approx(4.0, rel=0.03)
    assert summary["nearest_obstacle"]["bearing_deg"] > 0  # the box reaches further left
    assert set(summary["timings_ms"]) >= {"rectify", "match", "depth", "scans", "total"}
    depth = cv2.imread(str(out / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and np.median(depth[230:250, 360:390]) == pytest.approx(
        4000, rel=0.02
    )
    assert np.load(out / "depth.npy").dtype == np.float32
    assert cv2.imread(str(out / "disparity.png")).shape == (480, 752, 3)
    assert np.load(out / "disparity.npy").shape == (480, 752)
    assert set(json.loads((out / "scans.json").read_text())) == {"horizontal", "vertical"}
    obstacles = json.loads((out / "obstacles.json").read_text())
    assert obstacles["obstacles"] and "action" in obstacles["avoidance"]

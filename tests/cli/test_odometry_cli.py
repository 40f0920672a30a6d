"""``rigsync odometry`` on a recorded sim sequence: the trajectory contract,
both frames, the plot, and errors that name the flag."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import typer
from rigsync.calibration.io import save_calibration
from rigsync.calibration.model import StereoCalibration
from rigsync.cli import odometry as odometry_cli
from rigsync.drivers.sim import SimConfig, stereo_geometry
from rigsync.drivers.sim.motion import (
    Arc,
    ScriptedPath,
    Straight,
    render_sequence,
    room_around,
)
from typer.testing import CliRunner

pytestmark = pytest.mark.slow  # runs a rig or a whole pipeline: not in make test-fast

W, H = 480, 320
PAIRS = 24


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    app = typer.Typer()
    odometry_cli.register(app)

    @app.command("noop")
    def noop() -> None:  # a second command, so typer keeps "odometry" as a subcommand
        pass

    return app


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A short recording: raw pairs written as the rig's recorder names them,
    the exact calibration beside them, and the true poses."""
    root = tmp_path_factory.mktemp("recording")
    path = ScriptedPath((Straight(0.4), Arc(2.0, 20.0)), roll_deg=1.0)
    geometry = stereo_geometry(SimConfig(), W, H)
    save_calibration(root / "calib.yaml", StereoCalibration.of_geometry(geometry))
    frames = list(render_sequence(room_around(path), geometry, path.poses(PAIRS)))
    # written last to first, so the folder's own order is not name order (the contract)
    for f in reversed(frames):
        cv2.imwrite(str(root / f"left_{f.seq:04d}.png"), f.left)
        cv2.imwrite(str(root / f"right_{f.seq:04d}.png"), f.right)
    truth = [f.pose for f in frames]
    origin = truth[0]
    return {"root": root, "truth": [p.relative_to(origin) for p in truth]}


def invoke(app: typer.Typer, *args: str) -> tuple[int, str, str]:
    res = CliRunner().invoke(app, ["odometry", *args])
    return res.exit_code, res.stdout, res.stderr


def base_args(rec: dict) -> list[str]:
    root = rec["root"]
    return [
        "--calib",
        str(root / "calib.yaml"),
        "--left",
        str(root / "left_*.png"),
        "--right",
        str(root / "right_*.png"),
    ]


@pytest.fixture(scope="module")
def optical(app: typer.Typer, recording: dict) -> dict:
    code, out, err = invoke(app, *base_args(recording), "--json")
    assert code == 0, err
    return json.loads(out)


def test_json_trajectory_follows_the_true_path(optical: dict, recording: dict) -> None:
    traj = optical["trajectory"]
    assert len(traj) == PAIRS and optical["pairs"] == PAIRS and optical["resets"] == 0
    assert optical["estimator"] == "pnp" and optical["frame"] == "optical"
    for i, entry in enumerate(traj):
        assert set(entry) == {"seq", "position", "quaternion", "features", "reprojection_px", "ok"}
        assert entry["seq"] == i and entry["ok"] is True
        assert np.linalg.norm(entry["quaternion"]) == pytest.approx(1.0)
    np.testing.assert_allclose(traj[0]["position"], [0.0, 0.0, 0.0], atol=1e-12)
    truth = recording["truth"]
    travelled = sum(np.linalg.norm(b.C - a.C) for a, b in itertools.pairwise(truth))
    for entry, pose in zip(traj, truth, strict=True):
        assert np.linalg.norm(np.array(entry["position"]) - pose.C) < 0.03 * travelled
    # forward along +z and turning right (+x), metres
    assert traj[-1]["position"][2] > 0.8 and traj[-1]["position"][0] > 0.05


def test_body_frame_is_rep103(app: typer.Typer, recording: dict, optical: dict) -> None:
    code, out, err = invoke(app, *base_args(recording), "--json", "--frame", "body")
    assert code == 0, err
    body = json.loads(out)
    assert body["frame"] == "body"
    for o, b in zip(optical["trajectory"], body["trajectory"], strict=True):
        x, y, z = o["position"]
        np.testing.assert_allclose(b["position"], [z, -x, -y], atol=1e-9)  # forward, left, up


def test_plot_is_written(app: typer.Typer, recording: dict, tmp_path: Path) -> None:
    plot = tmp_path / "trajectory.png"
    code, out, err = invoke(app, *base_args(recording), "--plot", str(plot))
    assert code == 0, err
    assert f"{PAIRS} pairs" in out and "final position" in out
    image = cv2.imread(str(plot))
    assert image is not None and image.shape[0] > 200 and image.shape[1] > 200
    assert image.std() > 5  # not a blank canvas


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"--estimator": "lm"}, "--estimator 'lm': expected one of ome6, ome3, pnp"),
        ({"--estimator": "ome3"}, "--estimator 'ome3': needs the rotation"),
        ({"--features": "surf"}, "--features 'surf': expected one of orb, sift"),
        ({"--frame": "map"}, "--frame 'map': expected one of optical, body"),
        ({"--left": "nothing_*.png"}, "--left 'nothing_*.png' matches no files"),
        ({"--right": "right_000*.png"}, "matches 24 files but --right"),
        ({"--calib": "missing.yaml"}, "--calib missing.yaml"),
    ],
)
def test_errors_name_the_flag_and_value(
    app: typer.Typer, recording: dict, change: dict, expected: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(recording["root"])
    args = {"--calib": "calib.yaml", "--left": "left_*.png", "--right": "right_*.png"} | change
    code, out, err = invoke(app, *[s for kv in args.items() for s in kv], "--json")
    assert code == 2
    assert out == ""
    assert expected in err


def test_plot_into_a_missing_folder_is_refused(
    app: typer.Typer, recording: dict, tmp_path: Path
) -> None:
    plot = tmp_path / "no" / "t.png"
    code, _, err = invoke(app, *base_args(recording), "--plot", str(plot))
    assert code == 2 and f"--plot {plot}" in err and "does not exist" in err
    assert not plot.exists()

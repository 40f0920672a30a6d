"""``rigsync calibrate`` on image files named the ways real stereo sets name
them: a shot one camera missed, numbers with and without padding, two sizes."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import cv2
import pytest
from rigsync.cli.main import app
from rigsync.drivers.board import Board
from rigsync.drivers.sim import SimConfig, stereo_geometry
from rigsync.drivers.sim.board import BoardRenderer, board_poses, render_pair
from typer.testing import CliRunner

pytestmark = pytest.mark.slow  # runs a rig or a whole pipeline: not in make test-fast

W, H = 752, 480
BOARD = Board(9, 6, 0.06)
runner = CliRunner()


@functools.cache
def pairs(count: int = 7) -> tuple:
    g = stereo_geometry(SimConfig(), W, H)
    renderers = (BoardRenderer(g.left), BoardRenderer(g.right))
    poses = board_poses(BOARD, [g.left, g.right], count, seed=5, distance_m=(0.6, 1.3))
    return tuple(render_pair(BOARD, pose, renderers, seed=k) for k, pose in enumerate(poses))


def args(folder: Path, out: Path) -> list[str]:
    return [
        "calibrate", "--left", str(folder / "left*"), "--right", str(folder / "right*"),
        "--board", "9x6", "--square", "0.06", "--model", "plumb_bob", "-o", str(out), "--json",
    ]  # fmt: skip


def test_a_shot_the_right_camera_missed_pairs_every_other_shot_with_its_own(
    tmp_path: Path,
) -> None:
    """left1..left7 (unpadded) against right01..right07 without right04: by
    position, left5 would meet right06 and every later pair would be wrong."""
    folder = tmp_path / "my set"
    folder.mkdir()
    for k, (left, right) in enumerate(pairs(), start=1):
        cv2.imwrite(str(folder / f"left{k}.png"), left)
        if k != 4:
            cv2.imwrite(str(folder / f"right{k:02d}.PNG"), right)
    result = runner.invoke(app, args(folder, tmp_path / "c.yaml"))
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["pairs_found"] == 6 and doc["pairs_used"] == 6
    assert doc["rejected"] == [
        {
            "file": str(folder / "left4.png"),
            "reason": "no right file of the same name (files are paired by name)",
        }
    ]
    assert [v["file"] for v in doc["per_view"]] == [f"left{k}.png" for k in (1, 2, 3, 5, 6, 7)]
    # a wrong partner shows as a view many pixels off; every pair fits
    assert max(max(v["left_px"], v["right_px"]) for v in doc["per_view"]) < 0.3


def test_cameras_of_two_sizes_are_refused_naming_both(tmp_path: Path) -> None:
    for k, (left, right) in enumerate(pairs()[:3]):
        cv2.imwrite(str(tmp_path / f"left{k}.png"), left)
        cv2.imwrite(str(tmp_path / f"right{k}.png"), cv2.resize(right, (2 * W, 2 * H)))
    result = runner.invoke(app, args(tmp_path, tmp_path / "c.yaml"), env={"COLUMNS": "40"})
    assert result.exit_code == 2
    assert result.stderr.splitlines() == [
        f"error: --right {tmp_path / 'right0.png'} is {2 * W}x{2 * H} but --left "
        f"{tmp_path / 'left0.png'} is {W}x{H}: both cameras' images must have one size"
    ]

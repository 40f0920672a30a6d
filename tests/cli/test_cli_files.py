"""Every command's file arguments refused before any work, in one line that names
the option, the path and what was expected: folders, FIFOs and devices given as
files, outputs where nothing can be written, calibrations that describe no
camera, and numbers a file cannot hold."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from rigsync.cli.main import app
from typer.testing import CliRunner

runner = CliRunner()
LINUX = pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc and /dev")
WAIT_S = 60.0  # the most a subprocess is given; a command that read a FIFO would never end


def one_error(result: Any) -> str:
    assert result.exit_code == 2, result.output
    (line,) = result.stderr.splitlines()
    assert line.startswith("error: "), line
    return line


@pytest.fixture
def points(tmp_path: Path) -> Path:
    csv = tmp_path / "points.csv"
    csv.write_text("disparity,range_m\n10,4.0\n20,2.0\n40,1.0\n80,0.5\n")
    return csv


def test_fit_range_refuses_a_folder_as_its_points(tmp_path: Path) -> None:
    out = tmp_path / "curve.yaml"
    args = ["fit-range", "--points", str(tmp_path), "--model", "inverse", "-o", str(out)]
    line = one_error(runner.invoke(app, args))
    assert line == f"error: --points {tmp_path}: is a folder, expected a file"
    assert not out.exists()


@LINUX
def test_fit_range_refuses_an_output_it_cannot_write_before_fitting(points: Path) -> None:
    out = Path("/proc/rigsync-curve.yaml")
    args = ["fit-range", "--points", str(points), "--model", "inverse", "-o", str(out)]
    line = one_error(runner.invoke(app, args))
    assert line.startswith(f"error: --output {out}: cannot write: /proc: "), line


def test_fit_range_refuses_an_output_that_is_a_folder(points: Path, tmp_path: Path) -> None:
    args = ["fit-range", "--points", str(points), "--model", "inverse", "-o", str(tmp_path)]
    line = one_error(runner.invoke(app, args))
    assert line == f"error: --output {tmp_path}: is a folder, expected a file name"


def test_fit_range_refuses_an_output_in_a_missing_folder(points: Path, tmp_path: Path) -> None:
    out = tmp_path / "no" / "curve.yaml"
    args = ["fit-range", "--points", str(points), "--model", "inverse", "-o", str(out)]
    line = one_error(runner.invoke(app, args))
    assert line == f"error: --output {out}: cannot write: folder {out.parent} does not exist"


def test_fit_range_writes_where_it_can_and_leaves_no_probe(points: Path, tmp_path: Path) -> None:
    """The writability probe is removed: the folder holds the points and the curve."""
    out = tmp_path / "curve.yaml"
    args = ["fit-range", "--points", str(points), "--model", "inverse", "-o", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["curve.yaml", "points.csv"]


@LINUX
def test_sweep_refuses_an_out_folder_it_cannot_make(tmp_path: Path) -> None:
    out = Path("/proc/rigsync-sweep")
    line = one_error(runner.invoke(app, ["sweep", "--rig", "sim", "--out", str(out)]))
    assert line.startswith(f"error: --out {out}: cannot write: /proc: "), line


@LINUX
@pytest.mark.parametrize(
    ("path", "kind"), [("/dev/zero", "a character device"), ("/dev/null", "a character device")]
)
def test_check_config_refuses_a_device(path: str, kind: str) -> None:
    line = one_error(runner.invoke(app, ["check-config", path]))
    assert line == f"error: FILE {path}: is {kind}, expected a file"


@pytest.mark.integration
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_check_config_refuses_a_fifo_without_reading_it(tmp_path: Path) -> None:
    """Nobody writes into the FIFO: a command that opened it would wait forever
    (and be killed at WAIT_S), so it runs as its own process."""
    fifo = tmp_path / "rigs.yaml"
    os.mkfifo(fifo)
    proc = subprocess.run(
        [sys.executable, "-m", "rigsync.cli.main", "check-config", str(fifo)],
        capture_output=True,
        text=True,
        timeout=WAIT_S,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == [f"error: FILE {fifo}: is a FIFO, expected a file"]


def grey(folder: Path) -> None:
    """A plain 752x480 pair: the command reads it before the calibration."""
    for name in ("l.png", "r.png"):
        cv2.imwrite(str(folder / name), np.full((480, 752), 128, np.uint8))


@pytest.fixture
def sim_calibration(tmp_path: Path) -> dict[str, Any]:
    from rigsync.calibration.io import save_calibration
    from rigsync.calibration.model import StereoCalibration
    from rigsync.drivers.sim import SimConfig, stereo_geometry

    path = tmp_path / "sim.yaml"
    save_calibration(path, StereoCalibration.of_geometry(stereo_geometry(SimConfig(), 752, 480)))
    return yaml.safe_load(path.read_text())


def test_check_config_names_the_line_of_a_calibration_of_another_size(
    tmp_path: Path, sim_calibration: dict[str, Any]
) -> None:
    calib = tmp_path / "calib.yaml"
    calib.write_text(yaml.safe_dump(sim_calibration))  # 752x480
    config = tmp_path / "rigs.yaml"
    config.write_text(
        "rigs:\n"
        "  - name: front\n"
        "    kind: uvc_pair\n"
        "    cameras:\n"
        "      left: {device: /dev/video0}\n"
        "      right: {device: /dev/video1}\n"
        "      width: 640\n"
        "      height: 480\n"
        f"    calibration: {calib}\n"
    )
    result = runner.invoke(app, ["check-config", str(config)])
    assert result.exit_code == 2, result.output
    (line,) = result.stderr.splitlines()
    assert line.startswith(f"{config}:9: rigs[0].calibration: "), line
    assert "640x480" in line and "752x480" in line, line


@pytest.mark.parametrize(
    ("key", "value", "words"),
    [
        ("K1", [[0.0, 0, 376], [0, 0.0, 240], [0, 0, 1]], "focal"),
        ("T", [0.0, 0.0, 0.0], "baseline"),
        ("R", [[1.0, 0, 0], [0, 1, 0], [0, 0, -1]], "rotation"),
    ],
)
def test_depth_refuses_an_impossible_calibration_in_one_line(
    tmp_path: Path, sim_calibration: dict[str, Any], key: str, value: Any, words: str
) -> None:
    bad = {**sim_calibration, key: value}
    for derived in ("E", "F", "R1", "R2", "P1", "P2", "Q"):
        bad.pop(derived, None)
    calib = tmp_path / "bad.yaml"
    calib.write_text(yaml.safe_dump(bad))
    grey(tmp_path)
    args = ["depth", "--calib", str(calib), "--left", str(tmp_path / "l.png")]
    args += ["--right", str(tmp_path / "r.png"), "--out", str(tmp_path / "out")]
    line = one_error(runner.invoke(app, args))
    assert f"{calib}: {key}: " in line and words in line, line
    assert "Traceback" not in line


@LINUX
def test_depth_refuses_a_device_as_its_calibration(tmp_path: Path) -> None:
    grey(tmp_path)
    args = ["depth", "--calib", "/dev/null", "--left", str(tmp_path / "l.png")]
    args += ["--right", str(tmp_path / "r.png")]
    line = one_error(runner.invoke(app, [*args, "--out", str(tmp_path / "out")]))
    assert "/dev/null" in line and "not a regular file" in line, line


def test_depth_rig_without_config_is_refused(tmp_path: Path) -> None:
    args = ["depth", "--calib", "c.yaml", "--left", "l.png", "--right", "r.png"]
    line = one_error(runner.invoke(app, [*args, "--out", str(tmp_path / "o"), "--rig", "front"]))
    assert line == "error: --rig front: names a rig of --config, and no --config was given"


def test_convert_calib_refuses_a_negative_width(
    tmp_path: Path, sim_calibration: dict[str, Any]
) -> None:
    source = tmp_path / "in.yaml"
    source.write_text(yaml.safe_dump(sim_calibration))
    dest = tmp_path / "out.yaml"
    args = ["convert-calib", str(source), str(dest), "--to", "ros", "--width", "-5"]
    line = one_error(runner.invoke(app, args))
    assert line == "error: --width -5: expected a whole number of pixels, at least 1"
    assert not dest.exists()


def test_a_yaml_1_2_exponent_is_a_number_in_a_rig_config(tmp_path: Path) -> None:
    """``2e-1`` is a float in YAML 1.2 (and to every other YAML reader); PyYAML's
    1.1 resolver made it the string "2e-1", and the config was refused."""
    config = tmp_path / "rigs.yaml"
    config.write_text(
        "rigs:\n  - name: sim\n    kind: sim\n    scan: {range_min: 2e-1, range_max: 1.5e1}\n"
    )
    result = runner.invoke(app, ["check-config", str(config)])
    assert result.exit_code == 0, result.output
    from rigsync.rig.config import load_config

    rig = load_config(config).rigs[0]
    assert (rig.scan.range_min, rig.scan.range_max) == (0.2, 15.0)

"""A depth pipeline from a calibration file and one rig of a rig config, read
by the service's own loader (what ``rigsync depth --config`` runs)."""

from __future__ import annotations

import numpy as np
import pytest
from rigsync.depth.obstacles import ObstacleParams
from rigsync.drivers.sim import SimConfig
from rigsync.rig.pipelines import pipeline_from_files

from tests.depth.test_pipeline import sim_pair

pytestmark = pytest.mark.slow  # runs a rig or a whole pipeline: not in make test-fast


def test_from_files_takes_a_rigs_parameters(tmp_path) -> None:
    from rigsync.calibration.io import save_calibration

    (left, right), calib = sim_pair(SimConfig())
    save_calibration(tmp_path / "calib.yaml", calib)
    cfg = tmp_path / "rigs.yaml"
    cfg.write_text(
        "rigs:\n  - {name: a, kind: sim}\n  - name: b\n    kind: sim\n"
        "    matcher: {num_disparities: 32, min_disparity: 16}\n"
        "    roi: [0, 200, 752, 80]\n    scan: {reducer: min}\n"
    )
    pipe = pipeline_from_files(tmp_path / "calib.yaml", cfg, "b")
    assert pipe.matcher_params.block_size == 5  # completed from the kind's defaults
    assert (pipe.matcher_params.num_disparities, pipe.roi, pipe.scan.reducer) == (
        32,
        (0, 200, 752, 80),
        "min",
    )
    res = pipe.process(left, right)
    assert np.isnan(res.depth[:200]).all()
    with pytest.raises(ValueError, match="several rigs"):
        pipeline_from_files(tmp_path / "calib.yaml", cfg)
    with pytest.raises(ValueError, match="no rig named 'c'"):
        pipeline_from_files(tmp_path / "calib.yaml", cfg, "c")
    cfg.write_text("rigs:\n  - name: a\n    kind: sim\n    matcher: {block_size: 4}\n")
    with pytest.raises(ValueError, match=r"rigs\[0\]\.matcher\.block_size: must be odd, got 4$"):
        pipeline_from_files(tmp_path / "calib.yaml", cfg)
    cfg.write_text("rigs:\n  - {name: a, kind: stereo}\n")
    with pytest.raises(ValueError, match=r"rigs\[0\]\.kind: must be one of .*sim.*, got 'stereo'"):
        pipeline_from_files(tmp_path / "calib.yaml", cfg)
    # numbers must be numbers, and finite, as in the rig config
    cfg.write_text("rigs:\n  - name: a\n    kind: sim\n    matcher: {num_disparities: '64'}\n")
    with pytest.raises(ValueError, match=r"rigs\[0\]\.matcher\.num_disparities: "):
        pipeline_from_files(tmp_path / "calib.yaml", cfg)
    cfg.write_text("rigs:\n  - name: a\n    kind: sim\n    scan: {range_max: .inf}\n")
    with pytest.raises(ValueError, match=r"rigs\[0\]\.scan\.range_max: must be a finite number"):
        pipeline_from_files(tmp_path / "calib.yaml", cfg)


def test_from_files_finds_obstacles_as_the_rig_config_says(tmp_path) -> None:
    from rigsync.calibration.io import save_calibration

    _, calib = sim_pair(SimConfig())
    save_calibration(tmp_path / "calib.yaml", calib)
    cfg = tmp_path / "rigs.yaml"
    cfg.write_text(
        "rigs:\n  - name: finds\n    kind: sim\n"
        "    obstacles: {enabled: true, udp: '127.0.0.1:9', min_points: 50}\n"
        "  - {name: skips, kind: sim, obstacles: {min_points: 70}}\n"
    )
    calib_path = tmp_path / "calib.yaml"

    def found(rig: str, **kw: object) -> int | None:
        p = pipeline_from_files(calib_path, cfg, rig, **kw).obstacle_params
        return None if p is None else p.min_points

    assert (found("finds"), found("finds", obstacles=False)) == (50, None)
    assert (found("skips"), found("skips", obstacles=True)) == (None, 70)
    assert pipeline_from_files(calib_path).obstacle_params is None
    assert pipeline_from_files(calib_path, obstacles=True).obstacle_params == ObstacleParams()
    cfg.write_text("rigs:\n  - {name: a, kind: sim, obstacles: {min_points: 0}}\n")
    expected = r"rigs\[0\]\.obstacles\.min_points: must be greater than or equal to 1, got 0$"
    with pytest.raises(ValueError, match=expected):
        pipeline_from_files(calib_path, cfg)

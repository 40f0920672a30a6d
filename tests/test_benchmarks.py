"""The benchmark scripts run and print the JSON their readers expect (their
timings are measured by running them, not here)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(script: str, *args: str) -> dict:
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
        cwd=ROOT,
    )
    return json.loads(out.stdout)


def test_pipeline_benchmark_reports_every_variant_and_the_rig_run() -> None:
    report = run(
        "pipeline.py", "--quick", "--iterations", "2", "--rig-seconds", "1", "--rig-modes", "2x1"
    )
    (uav,) = report["configs"]
    assert uav["bare_opencv_ms"] > 0
    for variant in ("default", "left_edge_none", "one_strip"):
        entry = uav[f"pipeline_{variant}"]
        assert entry["ratio_to_bare"] > 0
        assert set(entry["stages_ms"]) == {"rectify", "match", "depth", "scans", "total"}
    assert uav["pipeline_one_strip"]["strips"] == 1
    (rig,) = report["rig"]
    assert (rig["workers"], rig["strips"]) == (2, 1)
    assert rig["processed_per_s"] > 0 and rig["pipeline_drops"] >= 0


def test_calibration_benchmark_compares_with_opencv_and_the_truth() -> None:
    report = run("stereo_calibration.py", "--views", "8")
    assert report["pairs_detected"] == 8
    assert report["rigsync"]["rms"] < 0.2
    assert abs(report["rigsync"]["vs_truth"]["baseline_pct"]) < 0.5
    assert report["opencv_stereo_calib_sample"]["views_used"] > 0
    assert report["ratio_rms"] > 0

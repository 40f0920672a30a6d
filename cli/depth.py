"""``rigsync depth``: the depth pipeline on one pair of image files."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Any

import cv2
import numpy as np
import typer
from rigsync.calibration.formats import atomic_write_bytes, atomic_write_text
from rigsync.depth.depth import disparity_colour, to_millimetres
from rigsync.depth.obstacles import hint_for
from rigsync.depth.params import MatcherParams
from rigsync.depth.pipeline import Pipeline, nearest
from rigsync.rig.config import ConfigError, _RigBase, given_matcher_keys, load_config
from rigsync.rig.pipelines import pipeline_for

from .console import fail, fail_lines, line, print_json
from .files import pair_or_fail


def _png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise fail(f"cannot encode {path}")
    atomic_write_bytes(path, buf.tobytes())


def _npy(path: Path, array: np.ndarray) -> None:
    import io

    buf = io.BytesIO()
    np.save(buf, array)
    atomic_write_bytes(path, buf.getvalue())


def single_pair(params: MatcherParams, given: set[str]) -> MatcherParams:
    """The matcher for one pair on its own, unless the config's ``matcher:``
    block (whose keys are ``given``) says otherwise (docs/tuning.md): with the
    left-right check, which a running rig leaves off for its rate (it costs a
    second match), and SGBM in its ``3way`` mode, which the check and the gate
    leave denser and closer to the truth (Middlebury teddy 87.5 % -> 88.4 %
    density, bad 2.0 5.5 % -> 4.9 %; the sim's RMSE 0.76 -> 0.70 px)."""
    update: dict[str, Any] = {}
    if "lr_check" not in given:
        update["lr_check"] = True
    if params.algorithm == "sgbm" and "mode" not in given:
        update["mode"] = "3way"
    return params.model_copy(update=update) if update else params


def check_out_folder(out: Path) -> None:
    """Refuse an ``--out`` that cannot become a folder of outputs, before any
    work and without creating anything: a file, a path under a file, a folder
    that cannot be written."""
    if out.exists() and not out.is_dir():
        raise fail(f"--out {out}: is a file, expected a folder (created if missing)")
    parent = out
    while not parent.exists():  # the nearest folder that exists must take the new ones
        if parent.parent == parent:
            break
        parent = parent.parent
    if parent != out and not parent.is_dir():
        raise fail(f"--out {out}: {parent} is a file, expected a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise fail(f"--out {out}: {parent} is not writable, expected a folder it can write to")


def _rig_of(path: Path, rig: str | None) -> _RigBase:
    """The rig of ``--config`` the pair is processed as: the file is held to the
    rules ``rigsync check-config`` and ``serve`` apply, and ``--rig`` must name
    one of its rigs (or be left out when it has one)."""
    try:
        rigs = load_config(path).rigs
    except ConfigError as exc:
        raise fail_lines([issue.format(exc.filename) for issue in exc.issues]) from None
    names = [r.name for r in rigs]
    if rig is None and len(names) > 1:
        raise fail(f"--config {path} has rigs {', '.join(names)}: name one with --rig")
    if rig is not None and rig not in names:
        raise fail(f"--rig {rig!r}: not in --config {path}, expected one of {', '.join(names)}")
    return rigs[names.index(rig) if rig is not None else 0]


def _make_out_folder(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise fail(f"--out {out}: is a file, expected a folder (created if missing)") from None
    except OSError as exc:
        raise fail(f"--out {out}: cannot create the folder: {exc.strerror or exc}") from None


def _write_outputs(out: Path, pipe: Pipeline, res: Any) -> tuple[dict[str, Any], list[Any]]:
    """Every output file; returns the avoidance hint and the obstacles found."""
    m = pipe.matcher_params
    _png(
        out / "disparity.png",
        disparity_colour(res.disparity, m.min_disparity, m.min_disparity + res.num_disparities),
    )
    _npy(out / "disparity.npy", res.disparity)
    _png(out / "depth.png", to_millimetres(res.depth))
    _npy(out / "depth.npy", res.depth)
    scans = {"horizontal": res.horizontal.to_dict(), "vertical": res.vertical.to_dict()}
    atomic_write_text(out / "scans.json", json.dumps(scans))
    params = pipe.obstacle_params
    assert params is not None and res.obstacles is not None
    found = res.obstacles
    hint = hint_for(res.horizontal, params, blind=res.blind)
    atomic_write_text(
        out / "obstacles.json",
        json.dumps(
            {"obstacles": [o.to_dict() for o in found], "avoidance": hint},
            allow_nan=False,
            default=str,
        ),
    )
    return hint, found


def depth(
    calib: Annotated[Path, typer.Option(help="Calibration file (rigsync, OpenCV, ROS, ZED).")],
    left: Annotated[Path, typer.Option(help="Left (raw) image.")],
    right: Annotated[Path, typer.Option(help="Right (raw) image.")],
    out: Annotated[Path, typer.Option(help="Folder for the outputs.")],
    config: Annotated[
        Path | None, typer.Option(help="Rig config for matcher, roi, scan and obstacles.")
    ] = None,
    rig: Annotated[str | None, typer.Option(help="Rig of --config, if it has several.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
) -> None:
    """Disparity, depth, laser scans and obstacles of one stereo pair; writes
    disparity.png (JET) and .npy, depth.png (16-bit mm) and .npy (float32 m),
    scans.json and obstacles.json into --out."""
    check_out_folder(out)
    if rig is not None and config is None:
        raise fail(f"--rig {rig}: names a rig of --config, and no --config was given")
    chosen = _rig_of(config, rig) if config is not None else None
    images = pair_or_fail(left, right)
    try:
        if chosen is not None:
            assert config is not None
            given = given_matcher_keys(config, chosen.name)
            offline = chosen.model_copy(update={"matcher": single_pair(chosen.matcher, given)})
            pipe = pipeline_for(calib, offline, obstacles=True)
        else:
            pipe = Pipeline.from_files(calib, single_pair(MatcherParams(), set()), obstacles=True)
        res = pipe.process(*images)
    except ValueError as exc:
        raise fail(str(exc)) from None
    _make_out_folder(out)
    try:
        hint, found = _write_outputs(out, pipe, res)
    except OSError as exc:
        where = exc.filename or out
        raise fail(f"--out {out}: cannot write {where}: {exc.strerror or exc}") from None
    near = nearest(res.horizontal)
    summary = {
        "timings_ms": res.timings_ms,
        "valid_fraction": res.valid_fraction,
        "blind": res.blind,
        "contrast": list(res.contrast) if res.contrast is not None else None,
        "nearest_obstacle": found[0].to_dict() if found else None,
        "nearest_scan_return": ({"range_m": near[0], "bearing_deg": near[1]} if near else None),
        "avoidance": hint,
        "out": str(out),
    }
    if as_json:
        print_json(summary)
    else:
        t = res.timings_ms
        line(
            f"{out}: valid {res.valid_fraction:.0%} of pixels, "
            f"{t['total']:.1f} ms (match {t['match']:.1f} ms), {len(found)} obstacles"
        )
        if res.blind is not None:
            line(f"{out}: blind pair: {res.blind}")
        if near:
            line(f"nearest scan return {near[0]:.2f} m at {near[1]:+.1f} deg")


def register(app: typer.Typer) -> None:
    app.command("depth")(depth)

"""``rigsync odometry``: visual odometry of a recorded stereo sequence.

For a recorded dive or flight: the raw left and right images (matched by name
order, as a recording writes them) and the rig's calibration give the left
camera's path relative to where it started, the same estimate a running rig
serves live. ``--json`` is for scripts (one object on stdout); ``--plot``
draws the path seen from above.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rigsync.calibration.io import atomic_write_bytes
from rigsync.calibration.rectify import Rectifier
from rigsync.depth.odometry import (
    ESTIMATORS,
    FEATURES,
    FRAMES,
    OdometryResult,
    StereoOdometry,
)

from .console import fail, line, print_json
from .files import ImageReadError, calibration_or_fail, expand_glob, pair_or_fail, read_image
from .paths import output_file

err = Console(stderr=True)  # the progress bar only: never user text

TRAJECTORY_KEYS = ("seq", "position", "quaternion", "features", "reprojection_px", "ok")


def _choice(option: str, value: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise fail(f"{option} {value!r}: expected one of {', '.join(choices)}")
    return value


def _check_plot(plot: Path) -> None:
    """Refuse a --plot that cannot be written, before any work."""
    if plot.is_dir():
        raise fail(f"--plot {plot}: is a folder, expected a .png file to write")
    if not plot.parent.is_dir():
        raise fail(f"--plot {plot}: folder {plot.parent} does not exist")
    if plot.suffix.lower() != ".png":
        raise fail(f"--plot {plot}: expected a .png file name")


def plot_trajectory(path: Path, entries: list[dict[str, Any]], frame: str) -> None:
    """A top view of the path (metres), written atomically as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    pos = [e["position"] for e in entries]
    ok = [e["ok"] for e in entries]
    if frame == "body":  # x forward, y left: forward up the page, left to the left
        xs, ys = [-p[1] for p in pos], [p[0] for p in pos]
        xlabel, ylabel = "right, -y (m)", "forward, x (m)"
    else:  # x right, z forward
        xs, ys = [p[0] for p in pos], [p[2] for p in pos]
        xlabel, ylabel = "right, x (m)", "forward, z (m)"
    fig = Figure(figsize=(6, 6), dpi=100)
    ax = fig.add_subplot()
    ax.plot(xs, ys, "-", color="tab:blue", label="left camera")
    lost = [(x, y) for x, y, good in zip(xs, ys, ok, strict=True) if not good]
    if lost:
        ax.plot(*zip(*lost, strict=True), "x", color="tab:red", label="tracking lost")
    ax.plot(xs[:1], ys[:1], "o", color="tab:green", label="start")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(f"trajectory, top view ({frame} frame)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())


def odometry(
    calib: Annotated[Path, typer.Option(help="Calibration file (rigsync, OpenCV, ROS, ZED).")],
    left: Annotated[str, typer.Option(help="Glob of the left (raw) images, taken in name order.")],
    right: Annotated[str, typer.Option(help="Glob of the right (raw) images, in name order.")],
    estimator: Annotated[
        str,
        typer.Option(help="Motion estimator: pnp (PnP RANSAC + refinement) or ome6 (Nelder-Mead)."),
    ] = "pnp",
    features: Annotated[str, typer.Option(help="Feature detector: orb or sift.")] = "orb",
    frame: Annotated[
        str,
        typer.Option(
            help="Pose frame: optical (x right, y down, z forward) or body (REP 103: x "
            "forward, y left, z up), both of the first left camera."
        ),
    ] = "optical",
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    plot: Annotated[
        Path | None,
        typer.Option(help="Write a top-view trajectory plot (PNG) here.", callback=output_file),
    ] = None,
) -> None:
    """The left camera's path through a recorded stereo sequence, relative to its
    first pose."""
    _choice("--estimator", estimator, ESTIMATORS)
    _choice("--features", features, FEATURES)
    _choice("--frame", frame, FRAMES)
    if estimator == "ome3":
        raise fail(
            "--estimator 'ome3': needs the rotation of every pair (an IMU), which image "
            "files do not give; expected ome6 or pnp"
        )
    if plot is not None:
        _check_plot(plot)
    lefts, rights = expand_glob(left, "--left"), expand_glob(right, "--right")
    if len(lefts) != len(rights):
        raise fail(
            f"--left {left!r} matches {len(lefts)} files but --right {right!r} matches "
            f"{len(rights)}: expected one right image per left image"
        )
    results = _run(calib, lefts, rights, estimator, features)
    entries = [_entry(r.to_json(frame)) for r in results]  # type: ignore[arg-type]
    if plot is not None:
        try:
            plot_trajectory(plot, entries, frame)
        except OSError as exc:
            raise fail(f"--plot {plot}: cannot write: {exc.strerror or exc}") from None
    last = results[-1]
    resets = last.resets
    if as_json:
        print_json(
            {
                "estimator": estimator,
                "features": features,
                "frame": frame,
                "pairs": len(results),
                "resets": resets,
                "trajectory": entries,
            }
        )
        return
    x, y, z = entries[-1]["position"]
    tracked = sum(r.ok for r in results)
    line(
        f"{len(results)} pairs, {tracked} tracked, {resets} resets; final position "
        f"({x:+.3f}, {y:+.3f}, {z:+.3f}) m in the first {frame} frame"
    )
    if plot is not None:
        line(f"trajectory plot: {plot}")


def _entry(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: doc[k] for k in TRAJECTORY_KEYS}


def _run(
    calib_path: Path, lefts: list[str], rights: list[str], estimator: str, features: str
) -> list[OdometryResult]:
    try:
        first = read_image(lefts[0])
    except ImageReadError as exc:
        raise fail(f"--left {exc}") from None
    size = (first.shape[1], first.shape[0])
    calibration = calibration_or_fail(calib_path, size)
    if calibration.image_size != size:
        w, h = calibration.image_size
        raise fail(
            f"--left {lefts[0]}: image is {size[0]}x{size[1]}, expected {w}x{h} "
            f"as --calib {calib_path} was made for"
        )
    rectifier = Rectifier(calibration)
    odo = StereoOdometry(rectifier.rectification, estimator=estimator, features=features)  # type: ignore[arg-type]
    results = []
    columns = (TextColumn("odometry"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=err, transient=True) as progress:
        task = progress.add_task("odometry", total=len(lefts))
        for seq, (lp, rp) in enumerate(zip(lefts, rights, strict=True)):
            left_raw, right_raw = pair_or_fail(lp, rp)
            if left_raw.shape[:2] != first.shape[:2]:
                h, w = left_raw.shape[:2]
                raise fail(
                    f"--left {lp}: image is {w}x{h}, expected {size[0]}x{size[1]} "
                    "as the first left image"
                )
            lrect, rrect = rectifier.rectify(left_raw, right_raw)
            results.append(odo.update(lrect, rrect, float(seq)))
            progress.advance(task)
    return results


def register(app: typer.Typer) -> None:
    app.command("odometry")(odometry)

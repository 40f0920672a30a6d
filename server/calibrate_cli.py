"""``rigsync calibrate``, ``convert-calib`` and ``fit-range``: calibration from the
command line, from image files or from a running rig."""

from __future__ import annotations

import glob
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import cv2
import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from rigsync.calibration.board import BoardSpec, Detection, detect
from rigsync.calibration.io import atomic_write_bytes, load_any, save_as, save_calibration
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.range_curve import fit_range_curve, read_points_csv, save_range_curve
from rigsync.calibration.rectify import Rectifier
from rigsync.calibration.stereo import CalibrationReport, ViewPair
from rigsync.calibration.stereo import calibrate as run_calibration

from .console import fail, line, warn

err = Console(stderr=True)  # progress bars only: never user text


class DistortionModel(StrEnum):
    plumb_bob = "plumb_bob"
    rational = "rational"


class CurveModel(StrEnum):
    inverse = "inverse"
    double_exp = "double_exp"


class CalibFormat(StrEnum):
    rigsync = "rigsync"
    opencv = "opencv"
    ros = "ros"


# -- views from files ------------------------------------------------------------------------


def _detect_pairs(
    lefts: list[str], rights: list[str], board: BoardSpec, quiet: bool
) -> tuple[list[ViewPair], list[dict[str, str]], tuple[int, int], list[tuple]]:
    """Detect the board in every pair (in parallel: OpenCV releases the GIL)."""
    size: tuple[int, int] | None = None

    def one(i: int) -> tuple[int, np.ndarray | None, np.ndarray | None, Detection, Detection]:
        left = cv2.imread(lefts[i], cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(rights[i], cv2.IMREAD_GRAYSCALE)
        missing = Detection(False, None, "cannot read image")
        return (
            i,
            left,
            right,
            detect(left, board) if left is not None else missing,
            detect(right, board) if right is not None else missing,
        )

    results = []
    columns = (
        TextColumn("detecting board"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=err, transient=True, disable=quiet) as progress:
        task = progress.add_task("detect", total=len(lefts))
        with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
            for res in pool.map(one, range(len(lefts))):
                results.append(res)
                progress.advance(task)
    views: list[ViewPair] = []
    rejected: list[dict[str, str]] = []
    images = []
    for i, left, right, dl, dr in sorted(results, key=lambda r: r[0]):
        for path, img in ((lefts[i], left), (rights[i], right)):
            if img is None:
                continue
            img_size = (img.shape[1], img.shape[0])
            if size is None:
                size = img_size
            elif img_size != size:
                raise fail(
                    f"{path} is {img_size[0]}x{img_size[1]}, the first image was "
                    f"{size[0]}x{size[1]}"
                )
        if dl.found and dr.found:
            views.append(ViewPair(Path(lefts[i]).name, dl.corners, dr.corners))
            images.append((left, right))
            continue
        for path, d in ((lefts[i], dl), (rights[i], dr)):
            if not d.found:
                rejected.append({"file": path, "reason": d.reason or "not found"})
        if dl.found != dr.found:
            seen = rights[i] if dr.found else lefts[i]
            rejected.append({"file": seen, "reason": "board not seen by the other camera"})
    if size is None:
        raise fail("no readable images")
    return views, rejected, size, images


def _expand(pattern: str, option: str) -> list[str]:
    files = sorted(glob.glob(os.path.expanduser(pattern)))
    if not files:
        raise fail(f"{option} {pattern!r} matches no files")
    return files


# -- guided capture from a running rig ---------------------------------------------------------

GRID = 3
CELL_NAMES = [
    [f"{v}-{h}" for h in ("left", "centre", "right")] for v in ("top", "middle", "bottom")
]


def _signature(corners: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Where the board is, how big and how tilted: what makes views different."""
    w, h = size
    hull = cv2.convexHull(corners.astype(np.float32))
    area = cv2.contourArea(hull) / (w * h)
    x0, y0 = corners.min(axis=0)
    x1, y1 = corners.max(axis=0)
    aspect = (x1 - x0) / max(y1 - y0, 1.0)
    c = corners.mean(axis=0)
    return np.array([c[0] / w, c[1] / h, 2.0 * np.sqrt(area), 0.25 * np.log(aspect)])


def _cell(sig: np.ndarray) -> tuple[int, int]:
    return min(int(sig[1] * GRID), GRID - 1), min(int(sig[0] * GRID), GRID - 1)


def guided_capture(
    url: str, rig: str, board: BoardSpec, wanted: int, timeout_s: float, quiet: bool
) -> tuple[list[ViewPair], list[tuple], tuple[int, int], int]:
    """Collect ``wanted`` distinct board views from a running rig, telling the
    person where the board has not been yet."""
    import httpx

    views: list[ViewPair] = []
    images: list[tuple] = []
    sigs: list[np.ndarray] = []
    seen_cells: set[tuple[int, int]] = set()
    size: tuple[int, int] | None = None
    last_seq = None
    deadline = time.monotonic() + timeout_s
    endpoint = f"{url.rstrip('/')}/rigs/{rig}/images/pair/latest"
    with httpx.Client(timeout=5.0) as client:
        while len(views) < wanted and time.monotonic() < deadline:
            try:
                resp = client.get(endpoint)
            except httpx.TransportError as exc:
                raise fail(f"cannot reach {url}: {exc}") from None
            if resp.status_code == 404:
                raise fail(resp.json().get("detail", f"no rig {rig!r} at {url}"))
            if resp.status_code != 200:
                time.sleep(0.2)
                continue
            seq = resp.headers.get("X-Rigsync-Seq")
            if seq == last_seq:
                time.sleep(0.05)
                continue
            last_seq = seq
            pair = cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_GRAYSCALE)
            half = pair.shape[1] // 2
            left, right = pair[:, :half], pair[:, half:]
            size = (half, pair.shape[0])
            dl = detect(left, board)
            if not dl.found:
                continue
            dr = detect(right, board)
            if not dr.found:
                continue
            sig = _signature(dl.corners, size)
            if sigs and min(float(np.linalg.norm(sig - s)) for s in sigs) < 0.12:
                continue  # too like a view we have
            sigs.append(sig)
            seen_cells.add(_cell(sig))
            views.append(ViewPair(f"{rig}-seq{seq}", dl.corners, dr.corners))
            images.append((left, right))
            if not quiet:
                missing = [
                    CELL_NAMES[r][c]
                    for r in range(GRID)
                    for c in range(GRID)
                    if (r, c) not in seen_cells
                ]
                sizes = [s[2] for s in sigs]
                hint = "" if max(sizes) - min(sizes) > 0.25 else "; vary the distance too"
                where = f"not yet: {', '.join(missing)}" if missing else "every region seen"
                line(f"view {len(views)}/{wanted} (seq {seq}): {where}{hint}", err=True)
    if size is None:
        raise fail(f"no images from rig {rig!r} at {url} within {timeout_s:g} s")
    return views, images, size


# -- output ------------------------------------------------------------------------------------


def _preview(path: Path, calib: StereoCalibration, alpha: float, images: list[tuple]) -> None:
    """The rectified pair side by side with horizontal lines: rows that line up
    show at a glance."""
    left, right = images[len(images) // 2]
    lr, rr = Rectifier(calib, alpha).rectify(left, right)
    canvas = cv2.cvtColor(np.hstack([lr, rr]), cv2.COLOR_GRAY2BGR)
    for k, y in enumerate(range(12, canvas.shape[0], 24)):
        colour = (0, 200, 0) if k % 2 else (0, 140, 255)
        cv2.line(canvas, (0, y), (canvas.shape[1] - 1, y), colour, 1, cv2.LINE_AA)
    ok, buf = cv2.imencode(path.suffix or ".png", canvas)
    if not ok:
        raise fail(f"cannot encode preview as {path.suffix!r}")
    atomic_write_bytes(path, buf.tobytes())


def compare(calib: StereoCalibration, other: StereoCalibration) -> dict[str, float]:
    """Percent difference of each intrinsic and of the baseline: (ours - other) / other."""
    out: dict[str, float] = {}
    for cam, K, K_o in (("left", calib.K1, other.K1), ("right", calib.K2, other.K2)):
        for name, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
            out[f"{cam}.{name}"] = 100.0 * (K[i, j] - K_o[i, j]) / K_o[i, j]
    out["baseline"] = 100.0 * (calib.baseline_m - other.baseline_m) / other.baseline_m
    return out


def _table(report: CalibrationReport, output: Path, diff: dict[str, float] | None) -> None:
    out = Console()
    t = Table(title=escape(f"stereo calibration -> {output}"), show_header=False)
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("image size", f"{report.image_size[0]}x{report.image_size[1]}")
    t.add_row("pairs found / used", f"{report.pairs_found} / {report.pairs_used}")
    t.add_row("RMS reprojection error", f"{report.rms:.3f} px")
    t.add_row("epipolar error", f"{report.epipolar_err_px:.3f} px")
    rows = report.rectified_row_err_px
    t.add_row("rectified row error", f"median {rows['median']:.3f} px, p95 {rows['p95']:.3f} px")
    t.add_row(
        "coverage", f"left {report.coverage['left']:.0%}, right {report.coverage['right']:.0%}"
    )
    out.print(t)
    for w in report.warnings:
        warn(w)
    for r in report.rejected:
        line(f"rejected {r['file']}: {r['reason']}")
    if diff:
        d = Table(title="difference against the other calibration", show_header=True)
        d.add_column("value")
        d.add_column("difference", justify="right")
        for k, v in diff.items():
            d.add_row(k, f"{v:+.2f} %")
        out.print(d)


# -- commands ----------------------------------------------------------------------------------


def calibrate(
    output: Annotated[Path, typer.Option("--output", "-o", help="Calibration file to write.")],
    board: Annotated[str, typer.Option(help="Inner corners COLSxROWS, e.g. 9x6.")],
    square: Annotated[float, typer.Option(help="Square size in metres.", min=1e-4)],
    left: Annotated[str | None, typer.Option(help="Glob of left images.")] = None,
    right: Annotated[str | None, typer.Option(help="Glob of right images (same order).")] = None,
    rig: Annotated[
        str | None, typer.Option(help="Capture from this rig of a running service.")
    ] = None,
    url: Annotated[str, typer.Option(help="The service, with --rig.")] = "http://127.0.0.1:8000",
    views: Annotated[int, typer.Option(help="Views to collect with --rig.", min=3)] = 18,
    timeout: Annotated[float, typer.Option(help="Seconds to collect views with --rig.")] = 300.0,
    model: Annotated[
        DistortionModel, typer.Option(help="Distortion model.")
    ] = DistortionModel.plumb_bob,
    alpha: Annotated[
        float,
        typer.Option(
            help="stereoRectify alpha: 0 crops to valid pixels, 1 keeps all.", min=0.0, max=1.0
        ),
    ] = 0.0,
    preview: Annotated[
        Path | None, typer.Option(help="Write the rectified pair with row lines.")
    ] = None,
    compare_with: Annotated[
        Path | None,
        typer.Option("--compare", help="Another calibration to compare against (any format)."),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object instead of tables.")
    ] = False,
) -> None:
    """Stereo calibration from board images (--left/--right) or from a running
    rig (--rig, guided: it says where the board has not been yet)."""
    try:
        spec = BoardSpec.parse(board, square)
    except ValueError as exc:
        raise fail(f"--board: {exc}") from None
    if rig is not None:
        if left or right:
            raise fail("give either --left/--right or --rig, not both")
        found, images, size = guided_capture(url, rig, spec, views, timeout, as_json)
        rejected: list[dict[str, str]] = []
        pairs_found = len(found)
    else:
        if not left or not right:
            raise fail("give --left and --right globs, or --rig")
        lefts, rights = _expand(left, "--left"), _expand(right, "--right")
        if len(lefts) != len(rights):
            raise fail(f"--left matches {len(lefts)} files but --right {len(rights)}")
        found, rejected, size, images = _detect_pairs(lefts, rights, spec, as_json)
        pairs_found = len(found)
    try:
        calib, report = run_calibration(
            found,
            spec,
            size,
            model=model.value,
            alpha=alpha,
            pairs_found=pairs_found,
            rejected=rejected,
        )
    except ValueError as exc:
        raise fail(str(exc)) from None
    save_calibration(output, calib)
    diff = None
    if compare_with is not None:
        try:
            diff = compare(calib, load_any(compare_with, image_size=size))
        except ValueError as exc:
            raise fail(f"--compare: {exc}") from None
    if preview is not None:
        _preview(preview, calib, alpha, images)
    if as_json:
        doc: dict[str, Any] = {**report.as_dict(), "output": str(output)}
        if diff is not None:
            doc["compare"] = diff
        typer.echo(json.dumps(doc))
    else:
        _table(report, output, diff)


def convert_calib(
    source: Annotated[Path, typer.Argument(help="Calibration in any format rigsync reads.")],
    dest: Annotated[Path, typer.Argument(help="Where to write it.")],
    to: Annotated[CalibFormat, typer.Option(help="Format to write.")],
    width: Annotated[
        int | None, typer.Option(help="Image width, for files without a size.")
    ] = None,
    height: Annotated[
        int | None, typer.Option(help="Image height, for files without a size.")
    ] = None,
) -> None:
    """Convert a calibration between rigsync, OpenCV (stereo_calib) and ROS camera_info."""
    size = (width, height) if width and height else None
    try:
        calib = load_any(source, image_size=size)
        save_as(calib, dest, to.value)
    except ValueError as exc:
        raise fail(str(exc)) from None
    typer.echo(f"{source} -> {dest} ({to.value})")


def fit_range(
    points: Annotated[Path, typer.Option(help="CSV with columns disparity, range_m.")],
    model: Annotated[
        CurveModel, typer.Option(help="inverse: z = a/(d - d0); double_exp: a·e^(b·d) + c·e^(d·d).")
    ],
    output: Annotated[Path, typer.Option("--output", "-o", help="Curve file to write.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Fit a disparity -> range curve to reference points, for rigs without metric calibration."""
    try:
        d, z = read_points_csv(points)
        curve = fit_range_curve(d, z, model.value)
    except ValueError as exc:
        raise fail(str(exc)) from None
    save_range_curve(output, curve)
    if as_json:
        typer.echo(
            json.dumps(
                {
                    "model": curve.model,
                    "params": curve.params_by_name(),
                    "rms_m": curve.rms_m,
                    "residuals_m": list(curve.residuals_m),
                    "output": str(output),
                }
            )
        )
        return
    t = Table(title=escape(f"{curve.model} fit -> {output}"))
    for col in ("disparity px", "range m", "fitted m", "residual m"):
        t.add_column(col, justify="right")
    for di, zi, ri in zip(d, z, curve.residuals_m, strict=True):
        t.add_row(f"{di:g}", f"{zi:.3f}", f"{zi - ri:.3f}", f"{ri:+.3f}")
    Console().print(t)
    typer.echo(
        ", ".join(f"{k} = {v:.6g}" for k, v in curve.params_by_name().items())
        + f"; rms {curve.rms_m:.3f} m"
    )


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate)
    app.command("convert-calib")(convert_calib)
    app.command("fit-range")(fit_range)

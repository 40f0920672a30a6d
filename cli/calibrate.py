"""``rigsync calibrate``, ``autorect``, ``convert-calib``, ``fit-range`` and
``calibration export``: calibration from the command line, from image files or
from a running rig. Options are parsed and results printed here; the work is
in ``rigsync.calibration``."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator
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
from rigsync.calibration.autorect import correct_rotation
from rigsync.calibration.board import BoardSpec, Detection, detect
from rigsync.calibration.guide import Coverage
from rigsync.calibration.io import atomic_write_bytes, load_any, save_as
from rigsync.calibration.model import StereoCalibration
from rigsync.calibration.pairing import pair_files
from rigsync.calibration.range_curve import fit_range_curve, read_points_csv, save_range_curve
from rigsync.calibration.review import compare, preview_image
from rigsync.calibration.stereo import CalibrationReport, ViewPair
from rigsync.calibration.stereo import calibrate as run_calibration

from .console import fail, line, print_json, table_console, warn
from .files import ImageReadError, calibration_or_fail, expand_glob, pair_or_fail, read_image
from .paths import input_file, output_file

err = Console(stderr=True)  # progress bars only: never user text


class DistortionModel(StrEnum):
    """``auto`` chooses by leave-one-view-out error; the others force a model,
    from the most constrained to the rational one."""

    auto = "auto"
    constrained_same_focal = "constrained_same_focal"
    sample_rational = "sample_rational"
    constrained = "constrained"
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
    first = ""  # the option and file that set ``size``

    def read(path: str) -> tuple[np.ndarray | None, Detection | None]:
        try:
            return read_image(path), None
        except ImageReadError as exc:
            return None, Detection(False, None, str(exc).removeprefix(f"{path}: "))

    def one(i: int) -> tuple[int, np.ndarray | None, np.ndarray | None, Detection, Detection]:
        left, left_err = read(lefts[i])
        right, right_err = read(rights[i])
        return (
            i,
            left,
            right,
            left_err or detect(left, board),  # type: ignore[arg-type]
            right_err or detect(right, board),  # type: ignore[arg-type]
        )

    results = []
    columns = (
        TextColumn("detecting board"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    log = _LogLines(quiet)
    with Progress(*columns, console=err, transient=True, disable=quiet or log.on) as progress:
        task = progress.add_task("detect", total=len(lefts))
        with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
            for res in pool.map(one, range(len(lefts))):
                results.append(res)
                progress.advance(task)
                done = len(results)
                log(done, len(lefts), f"detecting board: {done} of {len(lefts)} pairs")
    views: list[ViewPair] = []
    rejected: list[dict[str, str]] = []
    images = []
    for i, left, right, dl, dr in sorted(results, key=lambda r: r[0]):
        for option, path, img in (("--left", lefts[i], left), ("--right", rights[i], right)):
            if img is None:
                continue
            img_size = (img.shape[1], img.shape[0])
            if size is None:
                size, first = img_size, f"{option} {path}"
            elif img_size != size:
                raise fail(
                    f"{option} {path} is {img_size[0]}x{img_size[1]} but {first} is "
                    f"{size[0]}x{size[1]}: both cameras' images must have one size"
                )
        if dl.found and dr.found and dl.corners is not None and dr.corners is not None:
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


class _LogLines:
    """Progress as plain stderr lines where stderr is no terminal (a log, a
    pipe), in place of a bar: a line at each new quarter of the work, or
    whenever ``always``."""

    def __init__(self, quiet: bool) -> None:
        self.on = not quiet and not err.is_terminal
        self._quarters: set[int] = set()

    def __call__(self, done: int, total: int, text: str, always: bool = False) -> None:
        quarter = 4 * done // total
        if self.on and (always or quarter not in self._quarters):
            self._quarters.add(quarter)
            line(text, err=True)


@contextlib.contextmanager
def _fit_progress(quiet: bool) -> Iterator[Callable[[str, int, int], None]]:
    """A progress callback for the model selection's fits: a bar naming the
    fit under way on a terminal, else a plain line per lens model fitted to
    every view and at each quarter of the held-out fits (a log shows them)."""
    columns = (
        TextColumn("fitting lens models: {task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    log = _LogLines(quiet)
    with Progress(*columns, console=err, transient=True, disable=quiet or log.on) as progress:
        task = progress.add_task("", total=None)

        def tell(what: str, done: int, total: int) -> None:
            progress.update(task, description=what, completed=done, total=total)
            text = f"fitting lens models: {done} of {total} fits ({what})"
            log(done, total, text, always="held out" not in what)

        yield tell


# -- guided capture from a running rig ---------------------------------------------------------


def guided_capture(
    url: str, rig: str, board: BoardSpec, wanted: int, timeout_s: float, quiet: bool
) -> tuple[list[ViewPair], list[tuple], tuple[int, int]]:
    """Collect ``wanted`` distinct board views from a running rig, telling the
    person where the board has not been yet, and every :data:`STATUS_S` what
    the rig shows (pairs looked at, boards found, views kept), so a board that
    is not in view is known in seconds, not at the timeout."""
    import httpx

    views: list[ViewPair] = []
    images: list[tuple] = []
    cover: Coverage | None = None
    size: tuple[int, int] | None = None
    last_seq = None
    deadline = time.monotonic() + timeout_s
    endpoint = f"{url.rstrip('/')}/rigs/{rig}/images/pair/latest"
    seen = boards = 0
    next_status = time.monotonic() + STATUS_S
    with httpx.Client(timeout=5.0) as client:
        kind = _rig_kind(client, url, rig)
        while len(views) < wanted and time.monotonic() < deadline:
            if not quiet and time.monotonic() >= next_status:
                next_status = time.monotonic() + STATUS_S
                line(_status(rig, kind, board, seen, boards, len(views), wanted, cover), err=True)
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
            if pair is None:  # not an image: the next answer may be
                continue
            seen += 1
            half = pair.shape[1] // 2
            left, right = pair[:, :half], pair[:, half:]
            size = (half, pair.shape[0])
            dl = detect(left, board)
            if not dl.found or dl.corners is None:  # a found board has its corners
                continue
            dr = detect(right, board)
            if not dr.found or dr.corners is None:
                continue
            boards += 1
            cover = cover or Coverage(size)
            if not cover.add(dl.corners):
                continue  # too like a view we have
            views.append(ViewPair(f"{rig}-seq{seq}", dl.corners, dr.corners))
            images.append((left, right))
            if not quiet:
                line(f"view {len(views)}/{wanted} (seq {seq}): {cover.hint()}", err=True)
        if not quiet and len(views) < wanted:  # what it saw when the time ran out
            line(_status(rig, kind, board, seen, boards, len(views), wanted, cover), err=True)
    if size is None:
        raise fail(f"no images from rig {rig!r} at {url} within {timeout_s:g} s")
    return views, images, size


STATUS_S = 3.0  # how often guided capture says what it sees


def _rig_kind(client: Any, url: str, rig: str) -> str | None:
    """The rig's kind (``sim``...), for the hint on how to show it a board."""
    try:
        resp = client.get(f"{url.rstrip('/')}/rigs/{rig}")
    except Exception:  # the capture loop reports an unreachable service
        return None
    return resp.json().get("kind") if resp.status_code == 200 else None


def _status(
    rig: str,
    kind: str | None,
    board: BoardSpec,
    seen: int,
    boards: int,
    views: int,
    wanted: int,
    cover: Coverage | None,
) -> str:
    """One line: what the capture has seen so far, and what to do about it."""
    text = (
        f"looking: {seen} pairs from rig {rig!r}, a {board.cols}x{board.rows} board in "
        f"both views of {boards}, {views}/{wanted} views kept"
    )
    if cover is not None and cover.signatures:
        return f"{text}; {cover.hint()}"
    if seen == 0:
        return f"{text}; no pair yet (is the rig running?)"
    if kind == "sim":
        return (
            f"{text}; the sim rig shows a board only when its config asks for one: "
            "sim: {board: {hold_s: 1.0}}"
        )
    return f"{text}; hold the board where both cameras see all of it"


# -- output ------------------------------------------------------------------------------------


def _preview(path: Path, calib: StereoCalibration, alpha: float, images: list[tuple]) -> None:
    canvas = preview_image(calib, alpha, *images[len(images) // 2])
    ok, buf = cv2.imencode(path.suffix or ".png", canvas)
    if not ok:
        raise fail(f"--preview {path}: cannot encode an image as {path.suffix!r}")
    atomic_write_bytes(path, buf.tobytes())


def _table(report: CalibrationReport, output: Path, diff: dict[str, float] | None) -> None:
    out = table_console()
    t = Table(title=escape(f"stereo calibration -> {output}"), show_header=False)
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("image size", f"{report.image_size[0]}x{report.image_size[1]}")
    t.add_row("pairs found / used", f"{report.pairs_found} / {report.pairs_used}")
    t.add_row("RMS reprojection error", f"{report.rms:.3f} px")
    if report.pairs_used < report.pairs_found:
        t.add_row("RMS over all views found", f"{report.rms_all_views:.3f} px")
    t.add_row("epipolar error", f"{report.epipolar_err_px:.3f} px")
    rows = report.rectified_row_err_px
    t.add_row("rectified row error", f"median {rows['median']:.3f} px, p95 {rows['p95']:.3f} px")
    t.add_row(
        "coverage", f"left {report.coverage['left']:.0%}, right {report.coverage['right']:.0%}"
    )
    t.add_row("lens model", report.model)
    out.print(t)
    sel = report.model_selection
    if sel is not None:
        m = Table(
            title=f"model selection: leave-one-view-out, {sel.folds} folds, {sel.seconds:.1f} s"
        )
        for col in ("model", "free", "RMS", "held-out row rms", "median", "p95", "reproj"):
            m.add_column(col, justify="left" if col == "model" else "right", no_wrap=True)
        for c in sel.candidates:
            r = c.heldout_row_err_px
            mark = " *" if c.name == sel.chosen else ""
            if c.error:
                m.add_row(c.name + mark, str(c.params), "-", escape(c.error), "", "", "")
                continue
            m.add_row(
                c.name + mark,
                str(c.params),
                f"{c.rms:.3f}",
                f"{r['rms']:.3f}",
                f"{r['median']:.3f}",
                f"{r['p95']:.3f}",
                f"{c.heldout_reproj_px:.3f}",
            )
        out.print(m)
        line(f"chosen {sel.why}")
    for w in report.warnings:
        warn(w)
    for bad in report.rejected:
        line(f"rejected {bad['file']}: {bad['reason']}")
    if diff:
        d = Table(title="difference against the other calibration", show_header=True)
        d.add_column("value")
        d.add_column("difference", justify="right")
        for k, v in diff.items():
            d.add_row(escape(k), f"{v:+.2f} %")
        out.print(d)


# -- commands ----------------------------------------------------------------------------------


def write(calib: StereoCalibration, path: Path, fmt: str, option: str) -> list[Path]:
    """Write ``calib`` as ``fmt`` (atomically); an error names the option and the path."""
    try:
        return save_as(calib, path, fmt)  # type: ignore[arg-type]
    except OSError as exc:
        where = f" ({exc.filename})" if exc.filename else ""
        raise fail(f"{option} {path}: cannot write: {exc.strerror or exc}{where}") from None
    except ValueError as exc:
        raise fail(f"{option} {path}: {exc}") from None


def calibrate(
    output: Annotated[
        Path,
        typer.Option("--output", "-o", help="Calibration file to write.", callback=output_file),
    ],
    board: Annotated[str, typer.Option(help="Inner corners COLSxROWS, e.g. 9x6.")],
    square: Annotated[float, typer.Option(help="Square size in metres.", min=1e-4)],
    left: Annotated[str | None, typer.Option(help="Glob of left images.")] = None,
    right: Annotated[
        str | None, typer.Option(help="Glob of right images, paired with the left ones by name.")
    ] = None,
    rig: Annotated[
        str | None, typer.Option(help="Capture from this rig of a running service.")
    ] = None,
    url: Annotated[str, typer.Option(help="The service, with --rig.")] = "http://127.0.0.1:8000",
    views: Annotated[int, typer.Option(help="Views to collect with --rig.", min=3)] = 18,
    timeout: Annotated[float, typer.Option(help="Seconds to collect views with --rig.")] = 300.0,
    model: Annotated[
        DistortionModel,
        typer.Option(
            help="Lens model: auto chooses by leave-one-view-out error; any other forces it."
        ),
    ] = DistortionModel.auto,
    alpha: Annotated[
        float,
        typer.Option(
            help="stereoRectify alpha: 0 crops to valid pixels, 1 keeps all.", min=0.0, max=1.0
        ),
    ] = 0.0,
    preview: Annotated[
        Path | None,
        typer.Option(help="Write the rectified pair with row lines.", callback=output_file),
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
        try:
            pairs, unpaired = pair_files(expand_glob(left, "--left"), expand_glob(right, "--right"))
        except ValueError as exc:
            raise fail(f"--left {left!r} and --right {right!r}: {exc}") from None
        lefts, rights = [p[0] for p in pairs], [p[1] for p in pairs]
        found, rejected, size, images = _detect_pairs(lefts, rights, spec, as_json)
        rejected = unpaired + rejected
        pairs_found = len(found)
        if not as_json:
            line(f"board found in both views of {len(found)} of {len(pairs)} pairs", err=True)
    try:
        with _fit_progress(as_json) as tell:
            calib, report = run_calibration(
                found,
                spec,
                size,
                model=model.value,
                alpha=alpha,
                pairs_found=pairs_found,
                rejected=rejected,
                progress=tell,
            )
    except ValueError as exc:
        raise fail(str(exc)) from None
    write(calib, output, "rigsync", "--output")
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
        print_json(doc)
    else:
        _table(report, output, diff)


def _pixels(param: typer.CallbackParam, value: int | None) -> int | None:
    """typer callback: an image side, refused in the commands' own words (click's
    range check names neither the value nor the unit)."""
    if value is not None and value < 1:
        raise fail(f"--{param.name} {value}: expected a whole number of pixels, at least 1")
    return value


def convert_calib(
    source: Annotated[Path, typer.Argument(help="Calibration in any format rigsync reads.")],
    dest: Annotated[Path, typer.Argument(help="Where to write it.", callback=output_file)],
    to: Annotated[CalibFormat, typer.Option(help="Format to write.")],
    width: Annotated[
        int | None,
        typer.Option(help="Image width, for files without a size.", callback=_pixels),
    ] = None,
    height: Annotated[
        int | None,
        typer.Option(help="Image height, for files without a size.", callback=_pixels),
    ] = None,
) -> None:
    """Convert a calibration between rigsync, OpenCV (stereo_calib) and ROS camera_info."""
    size = (width, height) if width and height else None
    try:
        calib = load_any(source, image_size=size)
    except ValueError as exc:
        raise fail(str(exc)) from None
    write(calib, dest, to.value, "DEST")
    line(f"{source} -> {dest} ({to.value})")


def fit_range(
    points: Annotated[
        Path, typer.Option(help="CSV with columns disparity, range_m.", callback=input_file)
    ],
    model: Annotated[
        CurveModel, typer.Option(help="inverse: z = a/(d - d0); double_exp: a·e^(b·d) + c·e^(d·d).")
    ],
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Curve file to write.", callback=output_file)
    ],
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
        print_json(
            {
                "model": curve.model,
                "params": curve.params_by_name(),
                "rms_m": curve.rms_m,
                "residuals_m": list(curve.residuals_m),
                "output": str(output),
            }
        )
        return
    t = Table(title=escape(f"{curve.model} fit -> {output}"))
    for col in ("disparity px", "range m", "fitted m", "residual m"):
        t.add_column(col, justify="right")
    for di, zi, ri in zip(d, z, curve.residuals_m, strict=True):
        t.add_row(f"{di:g}", f"{zi:.3f}", f"{zi - ri:.3f}", f"{ri:+.3f}")
    table_console().print(t)
    line(
        ", ".join(f"{k} = {v:.6g}" for k, v in curve.params_by_name().items())
        + f"; rms {curve.rms_m:.3f} m"
    )


def autorect(
    calib: Annotated[Path, typer.Option(help="Calibration to correct (any format).")],
    left: Annotated[
        Path, typer.Option(help="Left raw image of the rig as it is now.", callback=input_file)
    ],
    right: Annotated[
        Path, typer.Option(help="Right raw image, taken with the left one.", callback=input_file)
    ],
    output: Annotated[
        Path,
        typer.Option(
            "--output", "-o", help="Corrected calibration to write.", callback=output_file
        ),
    ],
    to: Annotated[CalibFormat, typer.Option(help="Format to write.")] = CalibFormat.rigsync,
    alpha: Annotated[
        float, typer.Option(help="stereoRectify alpha of the rig.", min=0.0, max=1.0)
    ] = 0.0,
    max_angle: Annotated[
        float, typer.Option("--max-angle", help="Largest correction in degrees.", min=0.01)
    ] = 3.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Re-rectify a calibration from one pair of the scene: the right camera's
    rotation is refitted so feature matches fall on the same rows again."""
    images = pair_or_fail(left, right)
    size = (images[0].shape[1], images[0].shape[0])
    original = calibration_or_fail(calib, size)
    try:
        corrected, before, after = correct_rotation(
            original, images[0], images[1], alpha=alpha, max_angle_deg=max_angle
        )
    except ValueError as exc:
        raise fail(str(exc)) from None
    written = write(corrected, output, to.value, "--output")
    angles = corrected.meta.get("autorect_deg")
    if as_json:
        print_json(
            {
                "before": before.as_dict(),
                "after": after.as_dict(),
                "rotation_deg": angles,
                "output": [str(p) for p in written],
            }
        )
        return
    line(
        f"row error median {before.error_px:.3f} px -> {after.error_px:.3f} px "
        f"(p95 {before.p95_px:.3f} -> {after.p95_px:.3f}, {after.inliers} matches); "
        f"right camera turned by {angles} deg"
    )
    line(f"wrote {', '.join(str(p) for p in written)}")


calibration_app = typer.Typer(
    help="Calibrations a rig uses.", no_args_is_help=True, add_completion=False
)


@calibration_app.command("export")
def export(
    rig: Annotated[str, typer.Option(help="Rig name: 'sim' is the built-in sim rig.")],
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Where to write it.", callback=output_file)
    ],
    config: Annotated[
        Path | None,
        typer.Option(
            help="Rig config holding --rig (default: the built-in one).", callback=input_file
        ),
    ] = None,
    to: Annotated[CalibFormat, typer.Option(help="Format to write.")] = CalibFormat.rigsync,
) -> None:
    """Write the calibration a rig uses: its calibration file, or for a sim rig
    without one the exact geometry of its simulated cameras."""
    from rigsync.drivers.sim import stereo_geometry
    from rigsync.rig.config import ConfigError, default_config, load_config

    try:
        cfg = load_config(config) if config is not None else default_config()
    except ConfigError as exc:
        for issue in exc.issues:
            line(issue.format(exc.filename), err=True)
        raise typer.Exit(2) from None
    rigs = {r.name: r for r in cfg.rigs}
    if rig not in rigs:
        where = f"in {config}" if config is not None else "built in (use --config)"
        raise fail(f"--rig {rig!r}: no such rig {where}; rigs: {', '.join(rigs)}")
    chosen = rigs[rig]
    try:
        if chosen.calibration is not None:
            calib = load_any(chosen.calibration, image_size=chosen.image_size)
        elif chosen.kind == "sim":
            geometry = stereo_geometry(chosen.sim, *chosen.image_size)  # type: ignore[attr-defined]
            calib = StereoCalibration.of_geometry(geometry, source="exact (simulated rig)")
        else:
            raise fail(f"--rig {rig!r}: a {chosen.kind} rig without a calibration file")
    except ValueError as exc:
        raise fail(str(exc)) from None
    written = write(calib, output, to.value, "--output")
    line(f"rig {rig} -> {', '.join(str(p) for p in written)} ({to.value})")


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate)
    app.command("autorect")(autorect)
    app.command("convert-calib")(convert_calib)
    app.command("fit-range")(fit_range)
    app.add_typer(calibration_app, name="calibration")

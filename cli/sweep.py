"""``rigsync sweep`` and ``rigsync evaluate-cloud``: the source studies as commands.

``sweep`` times every combination of matcher parameters per stage and scores
it against a truth (:mod:`rigsync.depth.evaluate`), writing ``sweep.json``,
``sweep.csv`` and PNG plots; ``evaluate-cloud`` scores the point-cloud
filters on the sim scene with injected false matches
(:mod:`rigsync.depth.cloud_eval`). Both run offline: ``--rig sim`` renders
the built-in sim scene with its exact depth, no server needed.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import cv2
import httpx
import numpy as np
import typer
import yaml
from pydantic import ValidationError
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from rigsync.calibration.formats import atomic_write_bytes, atomic_write_text
from rigsync.depth.cloud_eval import (
    case_summary,
    evaluate_filters,
    evaluate_grid,
    sim_cloud_case,
    sim_grid_case,
)
from rigsync.depth.evaluate import (
    Reference,
    Run,
    SweepSource,
    combinations,
    csv_columns,
    flat_row,
    load_mask,
    load_truth,
    matcher_for,
    parse_param,
    read_references,
    render_sim,
    sweep,
)
from rigsync.depth.params import error_message, matcher_preset, uav_roi
from rigsync.drivers import yaml12
from rigsync.drivers.sim import SimConfig
from rigsync.rig.config import kind_matcher_defaults

from .console import fail, line, print_json, table_console
from .depth import check_out_folder
from .files import calibration_or_fail, pair_or_fail, read_pair
from .paths import input_file, output_folder

#: the service's longest ``?wait=true`` (routes.deps.WAIT_MAX_S, kept out of the CLI's imports)
LIVE_WAIT_MAX_S = 30.0

# units of the matcher keys a plot's axis can show; others are counts or categories
_UNITS = {
    "block_size": "px",
    "num_disparities": "px",
    "min_disparity": "px",
    "disp12_max_diff": "px",
    "speckle_window_size": "px",
    "speckle_range": "px",
    "pre_filter_size": "px",
    "strip_overlap": "rows",
    "uniqueness_ratio": "%",
    "p1": "cost",
    "p2": "cost",
    "pre_filter_cap": "grey levels",
    "min_contrast": "grey levels",
    "texture_threshold": "grey levels",
}
_STAGE_NAMES = ("load", "rectify", "match", "depth", "scans", "total")
# (metric, axis label, scale): quality plotted against each parameter
_QUALITY = (
    ("rmse_px", "disparity RMSE (px)", 1.0),
    ("within_3px", "within 3 px (% of evaluated)", 100.0),
    ("noise", "noise: > 3 px off (% of matched)", 100.0),
    ("density", "density (% of evaluated)", 100.0),
)


def _finite(value: Any) -> Any:
    """JSON has no NaN or inf: they are written as null (as everywhere in rigsync)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _sim_config(path: Path | None) -> SimConfig:
    if path is None:
        return SimConfig()
    try:
        doc = yaml12.safe_load(path.read_text(encoding="utf-8")) or {}
        return SimConfig.model_validate(doc)
    except OSError as exc:
        raise fail(f"--sim-config {path}: cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise fail(f"--sim-config {path}: not YAML: {exc}") from None
    except ValidationError as exc:
        reasons = "; ".join(
            f"{'.'.join(map(str, e['loc']))}: {error_message(e)}" for e in exc.errors()
        )
        raise fail(f"--sim-config {path}: {reasons}") from None


def _roi(text: str | None, default: str | None) -> tuple[int, int, int, int] | str | None:
    value = text if text is not None else default
    if value in (None, "full"):
        return None
    if value == "uav":
        return "uav"
    try:
        parts = tuple(int(v) for v in str(value).split(","))
    except ValueError:
        parts = ()
    if len(parts) != 4 or parts[2] <= 0 or parts[3] <= 0:
        raise fail(f"--roi {value!r}: expected uav, full or x,y,w,h with w, h > 0")
    return parts


def _file_source(
    calib: Path,
    left: Path,
    right: Path,
    truth: Path | None,
    truth_kind: str,
    truth_scale: float | None,
    mask: Path | None,
    roi: str | None,
) -> SweepSource:
    region = _roi(roi, "full")
    views = pair_or_fail(left, right)
    size = (views[0].shape[1], views[0].shape[0])
    calibration = calibration_or_fail(calib, size)
    r = calibration.rectify()
    d_truth = z_truth = m = None
    if truth is not None:
        try:
            values = load_truth(truth, truth_kind, truth_scale)  # type: ignore[arg-type]
        except (OSError, ValueError) as exc:
            raise fail(f"--truth {exc}") from None
        if values.shape != (size[1], size[0]):
            raise fail(
                f"--truth {truth}: {values.shape[1]}x{values.shape[0]}, "
                f"expected the images' {size[0]}x{size[1]}"
            )
        from rigsync.depth.depth import disparity_to_depth
        from rigsync.depth.evaluate import disparity_from_depth

        if truth_kind == "depth":
            z_truth, d_truth = values, disparity_from_depth(values, r.fx, r.baseline_m, r.doffs)
        else:
            d_truth, z_truth = values, disparity_to_depth(values, r.fx, r.baseline_m, r.doffs)
    if mask is not None:
        try:
            m = load_mask(mask)
        except ValueError as exc:
            raise fail(f"--mask {exc}") from None
        if m.shape != (size[1], size[0]):
            raise fail(f"--mask {mask}: {m.shape[1]}x{m.shape[0]}, expected {size[0]}x{size[1]}")

    def capture() -> tuple[np.ndarray, np.ndarray]:
        return read_pair(left, right)  # loading is the stage a file sweep times

    return SweepSource(
        f"files {left.name} {right.name}",
        calibration,
        capture,
        d_truth,
        z_truth,
        m,
        matcher_preset("uav"),
        region,
    )


def _sim_source(
    config: SimConfig, width: int, height: int, roi: str | None, right_gain: float = 1.0
) -> SweepSource:
    region = _roi(roi, "uav")
    pair = render_sim(width, height, config)
    pair.right_gain = right_gain
    return SweepSource(
        "sim",
        pair.calibration,
        pair.capture,
        pair.truth_disparity,
        pair.truth_depth,
        pair.nonoccluded,  # as Middlebury's nonocc: no true match exists elsewhere
        matcher_preset("uav"),
        region,
    )


def fetch_pairs(
    client: httpx.Client, rig: str, count: int, timeout_s: float
) -> list[tuple[int, bytes]]:
    """``count`` distinct pairs of a live rig as (trigger sequence, PNG of both
    raw views side by side), each the next new one (``?wait=true&after=``)."""
    pairs: list[tuple[int, bytes]] = []
    after = -1
    path = f"/rigs/{rig}/images/pair/latest"
    for _ in range(count):
        params: dict[str, Any] = {"wait": "true", "timeout_s": timeout_s}
        if after >= 0:
            params["after"] = after
        try:
            resp = client.get(path, params=params, timeout=timeout_s + 10.0)
        except httpx.HTTPError as exc:
            raise fail(f"--url {client.base_url}: GET {path}: {exc}") from None
        if resp.status_code != 200:
            try:
                detail = resp.json().get("detail", resp.text)
            except ValueError:
                detail = resp.text
            raise fail(f"--url {client.base_url}: GET {path}: {resp.status_code} {detail}")
        after = int(resp.headers.get("X-Rigsync-Seq", after + 1))
        pairs.append((after, resp.content))
    return pairs


def _decode_pair(png: bytes) -> tuple[np.ndarray, np.ndarray]:
    both = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    if both is None or both.shape[1] % 2:
        raise ValueError("the rig's pair image is not two views side by side")
    half = both.shape[1] // 2
    return both[:, :half], both[:, half:]


def _live_source(
    url: str,
    rig: str,
    calib: Path,
    token: str | None,
    count: int,
    timeout_s: float,
    roi: str | None,
) -> SweepSource:
    region = _roi(roi, "full")
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    with make_client(url, headers) as client:
        pairs = fetch_pairs(client, rig, count, timeout_s)
    try:
        left, _ = _decode_pair(pairs[0][1])
    except ValueError as exc:
        raise fail(f"--url {url} --rig {rig}: {exc}") from None
    calibration = calibration_or_fail(calib, (left.shape[1], left.shape[0]))
    cycle = itertools.cycle(png for _, png in pairs)

    def capture() -> tuple[np.ndarray, np.ndarray]:
        return _decode_pair(next(cycle))  # decoding a fetched pair is the load stage

    seqs = ", ".join(str(seq) for seq, _ in pairs)
    return SweepSource(f"rig {rig} at {url} (pairs {seqs})", calibration, capture, roi=region)


def _recording_source(
    path: Path, calib: Path | None, count: int, roi: str | None
) -> tuple[SweepSource, dict[str, Any] | None]:
    """``count`` pairs of a recording, spread over it, and the matcher it was
    recorded with (None where it kept no settings)."""
    from rigsync.drivers.replay import expand, inspect, recorded, side_by_side

    try:
        found = inspect(expand(str(path)))
        stamps = [item[1] for item in recorded(found) if not isinstance(item, dict)]
    except ValueError as exc:
        raise fail(f"--recording {exc}") from None
    picked = {stamps[round(i)] for i in np.linspace(0, len(stamps) - 1, min(count, len(stamps)))}
    views: list[tuple[int, np.ndarray]] = []
    for item in recorded(found):
        if not isinstance(item, dict) and item[1] in picked:
            views.append((item[0], side_by_side(item[2], item[3])))
    size = found.image_size
    if calib is not None:
        calibration = calibration_or_fail(calib, size)
    elif found.calibration_yaml is not None:
        with tempfile.TemporaryDirectory() as folder:
            attached = Path(folder) / "calibration.yaml"
            attached.write_bytes(found.calibration_yaml)
            calibration = calibration_or_fail(attached, size, "--recording's calibration:")
    else:
        raise fail(f"--recording {path}: no calibration attached; give --calib")
    settings = found.settings or {}
    recorded_roi = settings.get("roi")
    region = _roi(roi, "full") if roi is not None or recorded_roi is None else tuple(recorded_roi)
    cycle = itertools.cycle(image for _, image in views)
    half = size[0]

    def capture() -> tuple[np.ndarray, np.ndarray]:
        both = next(cycle)
        return both[:, :half], both[:, half:]

    seqs = ", ".join(str(seq) for seq, _ in views)
    name = f"recording {path.name} of rig {found.rig} (pairs {seqs})"
    matcher = settings.get("matcher")
    return SweepSource(name, calibration, capture, roi=region), (
        dict(matcher) if isinstance(matcher, dict) else None
    )


def make_client(url: str, headers: dict[str, str]) -> httpx.Client:
    """The HTTP client of a live sweep (a function, so a caller can point it elsewhere)."""
    return httpx.Client(base_url=url, headers=headers)


# -- outputs -------------------------------------------------------------------------------


def _write_csv(path: Path, runs: Sequence[Run]) -> None:
    cols = csv_columns(runs)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    writer.writeheader()
    for run in runs:
        writer.writerow(
            {
                k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v)
                for k, v in flat_row(run).items()
            }
        )
    atomic_write_text(path, buf.getvalue())


def _axis(name: str) -> str:
    unit = _UNITS.get(name)
    return f"{name} ({unit})" if unit else f"{name} (setting)"


def _positions(values: list[Any]) -> tuple[list[float], list[str] | None]:
    """x positions of a parameter's values: the numbers themselves, or 0, 1, ...
    with tick labels for words."""
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values], None
    return [float(i) for i in range(len(values))], [str(v) for v in values]


def _groups(runs: Sequence[Run], param: str) -> dict[str, list[Run]]:
    """The runs by the values of every other swept parameter (one line each)."""
    out: dict[str, list[Run]] = {}
    for run in runs:
        key = ", ".join(f"{k}={v}" for k, v in run.params.items() if k != param) or "all"
        out.setdefault(key, []).append(run)
    return out


def _save(fig: Any, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    atomic_write_bytes(path, buf.getvalue())


def _plot_against(
    runs: Sequence[Run], grid: dict[str, list[Any]], param: str, series: Sequence[tuple], path: Path
) -> None:
    """One panel per (value getter, y label) in ``series``, ``param`` on x, a line
    per combination of the other parameters."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    xs, ticks = _positions(grid[param])
    where = {str(v): x for v, x in zip(grid[param], xs, strict=True)}
    ncols = 2 if len(series) == 4 else min(3, len(series))
    nrows = math.ceil(len(series) / ncols)
    fig, grid_axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.6 * nrows), squeeze=False)
    axes = grid_axes.ravel()
    for ax in axes[len(series) :]:
        ax.set_visible(False)
    groups = _groups(runs, param)
    for ax, (get, ylabel) in zip(axes, series, strict=False):
        for label, members in groups.items():
            pts = sorted((where[str(r.params[param])], get(r)) for r in members)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=label)
        ax.set_xlabel(_axis(param))
        ax.set_ylabel(ylabel)
        if ticks is not None:
            ax.set_xticks(xs, ticks)
        ax.grid(True, alpha=0.3)
    if len(groups) > 1:
        axes[0].legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _plot_references(runs: Sequence[Run], fb: float, doffs: float, path: Path) -> None:
    """Measured disparity and depth against the reference distances (ZED figures
    17 and 21), with the calibration's expected ``d = f·B / Z - doffs``."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, (ax_d, ax_z) = plt.subplots(1, 2, figsize=(9.5, 4.0))
    dist = sorted({m["distance_m"] for r in runs for m in r.references})
    zz = np.linspace(min(dist), max(dist), 100)
    ax_d.plot(zz, fb / zz - doffs, color="black", lw=1, label="expected f·B/Z")
    ax_z.plot(zz, zz, color="black", lw=1, label="measured = reference")
    for run in runs:
        label = ", ".join(f"{k}={v}" for k, v in run.params.items())
        pts = sorted(
            (m["distance_m"], m["disparity_px"], m["depth_m"])
            for m in run.references
            if m["disparity_px"] is not None
        )
        ax_d.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", ls="", label=label)
        ax_z.plot([p[0] for p in pts], [p[2] for p in pts], marker="o", ls="", label=label)
    ax_d.set_xlabel("reference distance (m)")
    ax_d.set_ylabel("measured disparity (px)")
    ax_z.set_xlabel("reference distance (m)")
    ax_z.set_ylabel("measured depth (m)")
    for ax in (ax_d, ax_z):
        ax.grid(True, alpha=0.3)
    ax_d.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def write_plots(
    out: Path,
    runs: Sequence[Run],
    grid: dict[str, list[Any]],
    *,
    truth: bool,
    fb: float,
    doffs: float,
) -> list[str]:
    """The PNGs of a sweep; returns their file names."""
    names = []
    stages = [s for s in _STAGE_NAMES if s in runs[0].timings_ms]
    for param in grid:
        name = f"time_vs_{param}.png"
        series = [((lambda r, s=s: r.timings_ms[s]), f"{s} time (ms)") for s in stages]
        _plot_against(runs, grid, param, series, out / name)
        names.append(name)
        if truth:
            name = f"quality_vs_{param}.png"
            qseries = [
                ((lambda r, k=k, f=f: r.metrics.get(k, math.nan) * f), label)
                for k, label, f in _QUALITY
            ]
            _plot_against(runs, grid, param, qseries, out / name)
            names.append(name)
    if any(r.references for r in runs):
        _plot_references(runs, fb, doffs, out / "disparity_vs_distance.png")
        names.append("disparity_vs_distance.png")
    return names


def _pct(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{100 * v:.1f}"


def _num(v: float | None, fmt: str = ".2f") -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, fmt)


def _table(runs: Sequence[Run], grid: dict[str, list[Any]], title: str) -> None:
    t = Table(title=escape(title))
    for p in grid:
        t.add_column(p, no_wrap=True)
    for col in ("match ms", "total ms", "RMSE px", "≤1px %", "≤3px %", "noise %", "density %"):
        t.add_column(col, justify="right", no_wrap=True)
    for run in runs:
        m, tm = run.metrics, run.timings_ms
        t.add_row(
            *(escape(str(run.params[p])) for p in grid),
            _num(tm["match"], ".1f"),
            _num(tm["total"], ".1f"),
            _num(m.get("rmse_px")),
            _pct(m.get("within_1px")),
            _pct(m.get("within_3px")),
            _pct(m.get("noise")),
            _pct(m.get("density", m.get("valid_fraction"))),
        )
    table_console().print(t)


def _middlebury_table(runs: Sequence[Run], grid: dict[str, list[Any]], title: str) -> None:
    """Density and bad 2.0 as Middlebury's tables give them, per run."""
    t = Table(title=escape(f"{title}: Middlebury-style"))
    for p in grid:
        t.add_column(p, no_wrap=True)
    for col in ("density %", "bad 2.0 % (matched)", "bad 2.0 % (all)", "avg err px"):
        t.add_column(col, justify="right", no_wrap=True)
    for run in runs:
        m = run.metrics
        t.add_row(
            *(escape(str(run.params[p])) for p in grid),
            _pct(m.get("density")),
            _pct(m.get("bad_2px")),
            _pct(m.get("bad_2px_all")),
            _num(m.get("avg_err_px")),
        )
    table_console().print(t)


# -- the commands --------------------------------------------------------------------------


def sweep_command(
    param: Annotated[
        list[str],
        typer.Option(help="name=v1,v2,... of a matcher key; repeat for more keys (all combined)."),
    ],
    out: Annotated[
        Path,
        typer.Option(
            help="Folder for sweep.json, sweep.csv and the plots.", callback=output_folder
        ),
    ],
    rig: Annotated[
        str | None,
        typer.Option(
            help="'sim': the built-in sim scene with its exact depth; with --url, a live rig."
        ),
    ] = None,
    url: Annotated[
        str | None, typer.Option(help="A running service: sweep over --rig's live pairs.")
    ] = None,
    token: Annotated[
        str | None,
        typer.Option(
            envvar="RIGSYNC_TOKEN", help="Bearer token of --url, where reading is closed."
        ),
    ] = None,
    recording: Annotated[
        Path | None,
        typer.Option(
            help="An MCAP recording (rigsync record): sweep over its pairs, with its "
            "calibration (unless --calib), matcher (unless --defaults) and ROI (unless --roi)."
        ),
    ] = None,
    pairs: Annotated[
        int,
        typer.Option(
            help="With --url: live pairs fetched, then cycled through; with --recording: "
            "pairs taken, spread over the whole recording.",
            min=1,
        ),
    ] = 5,
    wait_s: Annotated[
        float,
        typer.Option(
            help="With --url: seconds to wait for each new pair.", min=0.1, max=LIVE_WAIT_MAX_S
        ),
    ] = 10.0,
    calib: Annotated[Path | None, typer.Option(help="Calibration file of --left/--right.")] = None,
    left: Annotated[
        Path | None, typer.Option(help="Left (raw) image.", callback=input_file)
    ] = None,
    right: Annotated[
        Path | None, typer.Option(help="Right (raw) image.", callback=input_file)
    ] = None,
    truth: Annotated[
        Path | None,
        typer.Option(
            help="Truth in the rectified left frame: .pfm, .npy or 16-bit .png.",
            callback=input_file,
        ),
    ] = None,
    truth_kind: Annotated[
        str, typer.Option(help="What --truth holds: disparity (px) or depth (m).")
    ] = "disparity",
    truth_scale: Annotated[
        float | None,
        typer.Option(help="Value of one count of a 16-bit PNG truth (default 1/256 px, 0.001 m)."),
    ] = None,
    mask: Annotated[
        Path | None,
        typer.Option(help="Evaluate only where this image is > 0.", callback=input_file),
    ] = None,
    reference: Annotated[
        Path | None,
        typer.Option(
            help="CSV u,v,distance_m[,w,h][,label]: measured distances of regions.",
            callback=input_file,
        ),
    ] = None,
    repeat: Annotated[int, typer.Option(help="Timed passes per combination (median).", min=1)] = 10,
    roi: Annotated[
        str | None,
        typer.Option(help="uav, full or x,y,w,h (default: uav for the sim, full for files)."),
    ] = None,
    sim_config: Annotated[
        Path | None,
        typer.Option(
            help="YAML of the sim: block for --rig sim (scene, noise).", callback=input_file
        ),
    ] = None,
    right_gain: Annotated[
        float,
        typer.Option(help="--rig sim: the right camera's gain against the left's.", min=0.05),
    ] = 1.0,
    width: Annotated[int, typer.Option(help="--rig sim: image width.", min=64)] = 752,
    height: Annotated[int, typer.Option(help="--rig sim: image height.", min=48)] = 480,
    defaults: Annotated[
        str | None,
        typer.Option(
            help="Rig kind whose matcher defaults the --param values override "
            "(default: sim for --rig sim, ueye_pair for files)."
        ),
    ] = None,
    quiet: Annotated[bool, typer.Option(help="No progress bar and no table.")] = False,
) -> None:
    """Time and score every combination of --param values: sweep.json, sweep.csv,
    a table, and plots of time per stage, quality and disparity against distance."""
    files = (calib, left, right)
    if recording is not None:
        if url is not None or rig is not None:
            raise fail("--recording: the pairs come from the recording, not from --url/--rig")
        if left is not None or right is not None or truth is not None or mask is not None:
            raise fail("--recording: the pairs come from the recording, not --left/--right/--truth")
    elif url is not None:
        if rig is None or calib is None:
            raise fail("--url: give the live rig's --rig and its --calib")
        if left is not None or right is not None or truth is not None:
            raise fail("--url: the pairs come from the rig, not --left/--right/--truth")
    else:
        if rig is not None and any(f is not None for f in files):
            raise fail("--rig sim and --calib/--left/--right: give one source, not both")
        if rig is None and not all(f is not None for f in files):
            raise fail(
                "give --rig sim, --recording, or all of --calib, --left and --right "
                "(or --url and --rig)"
            )
        if rig is not None and rig != "sim":
            raise fail(f"--rig {rig!r}: expected 'sim' (the built-in scene), or --url of a service")
    if truth_kind not in ("disparity", "depth"):
        raise fail(f"--truth-kind {truth_kind!r}: expected disparity or depth")
    check_out_folder(out)
    grid: dict[str, list[Any]] = {}
    for text in param:
        try:
            name, values = parse_param(text)
        except ValueError as exc:
            raise fail(str(exc)) from None
        if name in grid:
            raise fail(f"--param {name}: given twice, expected each key once")
        grid[name] = values
    kind = defaults or ("sim" if rig == "sim" and url is None else "ueye_pair")
    try:
        base = kind_matcher_defaults(kind)
    except ValueError as exc:
        raise fail(f"--defaults {exc}") from None
    try:  # every combination checked before anything is rendered or read
        for combo in combinations(grid):
            matcher_for(base, combo)
    except ValueError as exc:
        raise fail(str(exc)) from None
    refs: list[Reference] = []
    if reference is not None:
        try:
            refs = read_references(reference)
        except ValueError as exc:
            raise fail(f"--reference {exc}") from None
    if right_gain != 1.0 and (url is not None or rig != "sim"):
        raise fail("--right-gain: only for --rig sim (the built-in scene)")
    if recording is not None:
        source, recorded_matcher = _recording_source(recording, calib, pairs, roi)
        if defaults is None and recorded_matcher is not None:
            base = recorded_matcher
            try:
                for combo in combinations(grid):
                    matcher_for(base, combo)
            except ValueError as exc:
                raise fail(str(exc)) from None
    elif url is not None:
        assert rig is not None and calib is not None
        source = _live_source(url, rig, calib, token, pairs, wait_s, roi)
    elif rig == "sim":
        if truth is not None or mask is not None:
            raise fail("--truth/--mask: --rig sim has its own exact truth")
        source = _sim_source(_sim_config(sim_config), width, height, roi, right_gain)
    else:
        assert calib is not None and left is not None and right is not None
        source = _file_source(calib, left, right, truth, truth_kind, truth_scale, mask, roi)
    source.base_matcher = base
    total = 1
    for values in grid.values():
        total *= len(values)
    err = Console(stderr=True)
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=err, transient=True, disable=quiet) as progress:
        task = progress.add_task("sweep", total=total)

        def step(done: int, _total: int, combo: dict[str, Any]) -> None:
            progress.update(
                task,
                completed=done,
                description=escape(", ".join(f"{k}={v}" for k, v in combo.items())),
            )

        try:
            runs = sweep(source, grid, repeat=repeat, references=refs, progress=step)
        except ValueError as exc:
            raise fail(str(exc)) from None
    out.mkdir(parents=True, exist_ok=True)
    r = source.calibration.rectify()
    plots = write_plots(
        out,
        runs,
        grid,
        truth=source.truth_disparity is not None,
        fb=r.fx * r.baseline_m,
        doffs=r.doffs,
    )
    doc = {
        "source": source.name,
        "image_size": list(source.calibration.image_size),
        "roi": list(uav_roi(*source.calibration.image_size)) if source.roi == "uav" else source.roi,
        "repeat": repeat,
        "base_matcher": source.base_matcher,
        "grid": grid,
        "runs": [run.to_dict() for run in runs],
        "plots": plots,
    }
    atomic_write_text(out / "sweep.json", json.dumps(_finite(doc), allow_nan=False, default=str))
    _write_csv(out / "sweep.csv", runs)
    if not quiet:
        _table(runs, grid, f"sweep of {source.name}, median of {repeat} -> {out}")
        if any("bad_2px" in run.metrics for run in runs):
            _middlebury_table(runs, grid, f"sweep of {source.name}")
    line(f"{out}: {len(runs)} runs, sweep.json, sweep.csv, {len(plots)} plots")


def evaluate_cloud(
    outliers: Annotated[
        float, typer.Option(help="False matches injected, as a share of the cloud's points.")
    ] = 0.05,
    fraction: Annotated[float, typer.Option(help="Share of the ROI's points in the cloud.")] = 0.1,
    source: Annotated[
        str, typer.Option(help="truth: the exact depth; matched: the pipeline's depth.")
    ] = "truth",
    seed: Annotated[int, typer.Option(help="Seed of the sampling and the injection.")] = 0,
    sim_config: Annotated[
        Path | None,
        typer.Option(help="YAML of the sim: block (scene, noise).", callback=input_file),
    ] = None,
    width: Annotated[int, typer.Option(help="Image width.", min=64)] = 752,
    height: Annotated[int, typer.Option(help="Image height.", min=48)] = 480,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """Object preservation and noise removal of the cloud filters (statistical,
    DBSCAN, depth-adaptive DBSCAN, OPTICS) on the sim scene with injected false
    matches, as the underwater study's table VII; then the image-grid DBSCAN
    that obstacles use, on the ROI's block centres with the same share of
    them replaced by false matches."""
    if not 0.0 <= outliers < 1.0:
        raise fail(f"--outliers {outliers:g}: expected a share in [0, 1)")
    if not 0.0 < fraction <= 1.0:
        raise fail(f"--fraction {fraction:g}: expected a share in (0, 1]")
    if source not in ("truth", "matched"):
        raise fail(f"--source {source!r}: expected truth or matched")
    pair = render_sim(width, height, _sim_config(sim_config), seed=seed)
    given: dict[str, Any] = {
        "outlier_share": outliers,
        "fraction": fraction,
        "seed": seed,
        "source": source,
    }
    case = sim_cloud_case(pair, **given)
    rows = evaluate_filters(case)
    summary = case_summary(case)
    grid = evaluate_grid(sim_grid_case(pair, **given))
    if as_json:
        print_json(_finite({"cloud": summary, "source": source, "filters": rows, "grid": grid}))
        return
    t = Table(
        title=escape(
            f"cloud filters: {summary['points']} points ({source}), "
            f"{summary['off_surface']} > {summary['surface_m']:g} m off the surface"
        )
    )
    for col in ("filter", "object preservation %", "noise removal %", "kept", "time ms", "params"):
        t.add_column(col, justify="left" if col in ("filter", "params") else "right")
    own = grid["cloud"]
    for row in [*rows, grid]:
        params = ", ".join(f"{k}={v}" for k, v in row["params"].items())
        if row is grid:
            params += f"; its own cloud: {own['points']} samples, {own['injected']} replaced"
        t.add_row(
            escape(row["filter"]),
            _pct(row["object_preservation"]),
            _pct(row["noise_removal"]),
            str(row["kept"]),
            _num(row["time_ms"], ".0f"),
            escape(params),
        )
    table_console().print(t)


def register(app: typer.Typer) -> None:
    app.command("sweep")(sweep_command)
    app.command("evaluate-cloud")(evaluate_cloud)

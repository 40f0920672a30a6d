"""``rigsync record``: run one rig in this process, with no service, and
record it to MCAP (ROS 2 messages, see :mod:`rigsync.rig.recording`)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rigsync.rig.config import ConfigError, _RigBase, default_config, load_config
from rigsync.rig.recording import COMPRESSIONS, McapSink, RecordingError
from rigsync.rig.ros2 import DEFAULT_TOPICS, RESULT_TOPICS

from .console import fail, fail_lines, line, print_json
from .paths import output_file

#: how long a rig may go without a new pair before the recording gives up
NO_PAIR_S = 60.0
#: how long the recorder may take to write what is queued once the rig stops
DRAIN_S = 300.0


def _rig(config: Path | None, name: str | None) -> _RigBase:
    if config is None:
        rigs = default_config().rigs
    else:
        try:
            rigs = load_config(config).rigs
        except ConfigError as exc:
            raise fail_lines([issue.format(exc.filename) for issue in exc.issues]) from None
    names = [r.name for r in rigs]
    where = f"--config {config}" if config is not None else "the built-in config"
    if name is None:
        if len(names) > 1:
            raise fail(f"{where} has rigs {', '.join(names)}: name one with --rig")
        return rigs[0]
    if name not in names:
        raise fail(f"--rig {name!r}: not in {where}, expected one of {', '.join(names)}")
    return rigs[names.index(name)]


def _topics(values: list[str] | None) -> list[str]:
    if not values:
        return sorted(DEFAULT_TOPICS)
    topics = [t.strip() for v in values for t in v.split(",") if t.strip()]
    unknown = [t for t in topics if t not in RESULT_TOPICS]
    if unknown:
        raise fail(
            f"--topics {','.join(unknown)}: unknown, expected some of {', '.join(RESULT_TOPICS)}"
        )
    return topics


def record(
    out: Annotated[
        Path, typer.Option("-o", "--out", help="The MCAP file to write.", callback=output_file)
    ],
    config: Annotated[
        Path | None, typer.Option(help="Rig config file (default: the built-in sim rig).")
    ] = None,
    rig: Annotated[str | None, typer.Option(help="The rig to record (of --config).")] = None,
    seconds: Annotated[
        float | None, typer.Option(help="Record this many seconds of the rig's pairs.", min=0.001)
    ] = None,
    pairs: Annotated[int | None, typer.Option(help="Record this many pairs.", min=1)] = None,
    topics: Annotated[
        list[str] | None,
        typer.Option(
            help="Derived topics to record, comma-separated or repeated: "
            + ", ".join(RESULT_TOPICS)
            + " (default: all but points2; raw images and camera infos always)."
        ),
    ] = None,
    compression: Annotated[
        str, typer.Option(help="Chunk compression: " + ", ".join(COMPRESSIONS) + ".")
    ] = "zstd",
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --out file.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Record a rig to an MCAP file that ros2 bag, Foxglove and rosbags read."""
    if (seconds is None) == (pairs is None):
        raise fail("give one of --seconds S or --pairs N")
    if compression not in COMPRESSIONS:
        raise fail(f"--compression {compression!r}: expected one of {', '.join(COMPRESSIONS)}")
    if out.exists() and not overwrite:
        raise fail(f"--out {out}: exists; give --overwrite to replace it")
    if out.suffix != ".mcap":
        raise fail(f"--out {out}: expected a file name ending in .mcap")
    cfg = _rig(config, rig)
    chosen = _topics(topics)

    from rigsync.drivers.version import version
    from rigsync.rig.managed import ManagedRig

    sink = McapSink(
        cfg.name,
        out,
        topics=chosen,
        compression=compression,
        overwrite=overwrite,
        max_pairs=pairs,
        max_seconds=seconds,
        metadata={
            "config": {"rig": cfg.model_dump_json(), "file": str(config or "")},
            "recorded_by": {"command": "rigsync record", "version": version()},
        },
    )
    try:
        sink.open(time.time_ns())  # the file is made (or refused) before the rig starts
    except RecordingError as exc:
        raise fail(str(exc)) from None
    managed = ManagedRig(cfg, time.time_ns() - time.monotonic_ns())
    runner = managed.attach("record", sink, inline=False)
    started = time.monotonic()
    managed.start()
    problem = None
    try:
        _wait(sink, managed, seconds, pairs, started, as_json)
    except KeyboardInterrupt:
        line("interrupted: the file keeps what was recorded", err=True)
    except RecordingError as exc:
        problem = str(exc)
    finally:
        managed.stop()
        if not runner.close(DRAIN_S):  # what is queued written, the file closed whole
            problem = problem or f"the recorder did not finish writing within {DRAIN_S:.0f} s"
    books = {**sink.books(), "rig": cfg.name, "path": str(out), "topics": chosen}
    if as_json:
        print_json(books)
    else:
        line(
            f"recorded {books['pairs']} pairs ({books['seconds']:.1f} s of the rig) of {cfg.name} "
            f"to {out}: {books['bytes'] / 1e6:.1f} MB, {books['dropped']} dropped"
        )
    if problem is not None or sink.state == "failed" or books["pairs"] == 0:
        raise fail(problem or sink.error or f"rig {cfg.name}: no pair recorded")


def _wait(
    sink: McapSink,
    rig: object,
    seconds: float | None,
    pairs: int | None,
    started: float,
    quiet: bool,
) -> None:
    """Until the sink has recorded the length asked for (or failed), with a
    progress bar on stderr; a rig that gives no pair at all fails."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    total = float(pairs if pairs is not None else seconds or 0.0)
    unit = "pairs" if pairs is not None else "s"
    with Progress(
        TextColumn("recording"),
        BarColumn(),
        TextColumn("{task.completed:.1f}/{task.total:g} " + unit),
        TextColumn("{task.fields[mb]:.1f} MB, {task.fields[dropped]} dropped"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        disable=quiet,
        transient=False,
    ) as progress:
        task = progress.add_task("record", total=total, mb=0.0, dropped=0)
        last_pairs, last_change = 0, started
        while not sink.done.wait(0.25):
            books = sink.books()
            done = books["pairs"] if pairs is not None else books["seconds"]
            progress.update(task, completed=done, mb=books["bytes"] / 1e6, dropped=books["dropped"])
            now = time.monotonic()
            if books["pairs"] != last_pairs:
                last_pairs, last_change = books["pairs"], now
            elif now - last_change > NO_PAIR_S:  # a rig that failed, a replay that ended
                state = getattr(rig, "state", "?")
                reason = getattr(rig, "reason", None)
                raise RecordingError(
                    f"no new pair for {NO_PAIR_S:.0f} s after {last_pairs} "
                    f"(the rig is {state}: {reason})"
                )
        progress.update(task, completed=total)


def register(app: typer.Typer) -> None:
    app.command("record")(record)

"""Recording a rig to MCAP: ROS 2 messages (profile ``ros2``, ``ros2msg``
schemas, ``cdr`` encoding) that ``ros2 bag``, Foxglove and rosbags read.

:class:`McapFile` writes one file: chunked (each chunk is complete on disk
once written, so a recorder killed mid-run leaves a file readable up to its
last chunk), compressed with zstd or lz4, with the calibration in force as
an attachment and the rig's settings and rigsync's version as metadata.
:class:`McapSink` is the rig sink (kind ``mcap``) that maps each result to
its messages (:mod:`rigsync.rig.ros2`) and writes them, opening a new file
when one passes ``split_mb``. Behind its :class:`~rigsync.rig.sinks.SinkRunner`
it never holds the rig up: a recorder that falls behind loses the oldest
results, counted as drops in its status and in ``/diagnostics``.

A write that fails (a full disk, a path that went away) ends the recording
with the error: the rig runs on, the file keeps what was written.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import string
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import IO, Any

from rigsync.drivers.version import version

from .ros2 import DEFAULT_TOPICS, RESULT_TOPICS, Message, Ros2Mapping, schema_text, serialize

log = logging.getLogger(__name__)

COMPRESSIONS = ("zstd", "lz4", "none")
#: bytes a chunk holds before it is compressed and written: about one pair of
#: 752x480 images with their depth and disparity, so a killed recorder loses
#: at most the pair or two in its open chunk
CHUNK_BYTES = 4 * 1024 * 1024


class RecordingError(RuntimeError):
    """A recording could not go on (the path, the disk); says which file."""


class McapFile:
    """One MCAP file of ROS 2 messages. Schemas and channels are registered
    on first use; ``write`` is not thread-safe (one sink thread writes)."""

    def __init__(
        self,
        path: Path | str,
        *,
        compression: str = "zstd",
        chunk_bytes: int = CHUNK_BYTES,
        overwrite: bool = False,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        if compression not in COMPRESSIONS:
            raise ValueError(
                f"compression: expected one of {', '.join(COMPRESSIONS)}, got {compression!r}"
            )
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # a file where a folder should be, a read-only disk
            raise RecordingError(
                f"{self.path}: cannot write: {self.path.parent} is not a folder it can make "
                f"({exc.strerror or exc})"
            ) from None
        try:
            self._file: IO[bytes] = open(self.path, "wb" if overwrite else "xb")  # noqa: SIM115
        except FileExistsError:
            raise RecordingError(
                f"{self.path}: exists; a recording never overwrites a file unless asked"
            ) from None
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot write: {exc.strerror or exc}") from None
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}
        self._writer = Writer(
            self._file,
            chunk_size=chunk_bytes,
            compression=kinds.get(compression, CompressionType.NONE),
        )
        self._writer.start(profile="ros2", library=f"rigsync {version()}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self.messages = 0
        self.closed = False

    @property
    def size(self) -> int:
        """Bytes on disk so far (the open chunk is not yet among them)."""
        try:
            return int(self._file.tell())
        except (OSError, ValueError):
            return 0

    def _channel(self, topic: str, msgtype: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(msgtype)
            if sid is None:
                sid = self._writer.register_schema(
                    name=msgtype, encoding="ros2msg", data=schema_text(msgtype).encode()
                )
                self._schemas[msgtype] = sid
            cid = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=sid, metadata={}
            )
            self._channels[topic] = cid
            self._sequence[topic] = 0
        return cid

    def write(self, message: Message, sequence: int | None = None) -> None:
        """``sequence``: the MCAP message's sequence number; a pair's messages
        carry the pair's trigger number (ROS 2 headers have none), so a
        recording keeps it and gaps show the pairs not recorded. Other topics
        count their own messages."""
        cid = self._channel(message.topic, message.msgtype)
        seq = self._sequence[message.topic] if sequence is None else int(sequence)
        self._sequence[message.topic] = seq + 1
        self._writer.add_message(
            channel_id=cid,
            log_time=int(message.stamp_ns),
            publish_time=int(message.stamp_ns),
            data=serialize(message.msg, message.msgtype),
            sequence=seq,
        )
        self.messages += 1

    def attach(self, name: str, media_type: str, data: bytes, stamp_ns: int) -> None:
        self._writer.add_attachment(
            create_time=stamp_ns, log_time=stamp_ns, name=name, media_type=media_type, data=data
        )

    def metadata(self, name: str, values: Mapping[str, Any]) -> None:
        self._writer.add_metadata(name=name, data={k: _text(v) for k, v in values.items()})

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        """Write the summary and index (a reader seeks with them) and close."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()


def _text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value, default=str, sort_keys=True)


PLACEHOLDERS = ("rig", "start", "index")


def _checked_template(path: str) -> str:
    """A file name with at most the bare placeholders ``{rig}``, ``{start}``
    and ``{index}``: no format spec or attribute, so what fills them (a rig
    name, a time, a number) can never make ``..`` of a checked path."""
    try:
        fields = list(string.Formatter().parse(path))
    except ValueError as exc:
        raise ValueError(f"path: {exc} in {path!r} (use {{{{ and }}}} for braces)") from None
    for _text, field, spec, conversion in fields:
        if field is None:
            continue
        if field not in PLACEHOLDERS or spec or conversion:
            raise ValueError(
                f"path: placeholder {{{field}{'!' + conversion if conversion else ''}"
                f"{':' + spec if spec else ''}}} in {path!r}; expected only "
                + ", ".join(f"{{{p}}}" for p in PLACEHOLDERS)
            )
    return path


def _stamp(ns: int) -> str:
    """A file name's time: UTC, to the second, no separators a shell minds."""
    return dt.datetime.fromtimestamp(ns / 1e9, dt.UTC).strftime("%Y%m%dT%H%M%SZ")


_UNWRITTEN = object()  # no calibration (nor frames) written to the open file yet


class McapSink:
    """The ``mcap`` sink: every result of rig ``rig`` into ``path``, a file
    name that may hold ``{rig}``, ``{start}`` (the file's first stamp, UTC)
    and ``{index}`` (0, 1, ... as files split). With ``split_mb`` a new file
    starts once one holds that many MB; without ``{index}`` in the name,
    ``-000``, ``-001``, ... go before its suffix so no file is reused.

    ``max_pairs`` / ``max_seconds``: the recording stops (state ``stopped``)
    after that many pairs, or once a pair's stamp is that many seconds past
    the first one's (``rigsync record``'s ``--pairs`` and ``--seconds``), so
    its length is the rig's time, not the recorder's.

    An existing file is never overwritten unless ``overwrite``: it is an
    error (:class:`RecordingError`), or with ``next_free`` (the config's
    always-on sink, which a rig restart must not stop) the name gets ``.1``,
    ``.2``, ... before its suffix."""

    def __init__(
        self,
        rig: str,
        path: str | Path,
        *,
        topics: Iterable[str] = DEFAULT_TOPICS,
        compression: str = "zstd",
        split_mb: float | None = None,
        overwrite: bool = False,
        next_free: bool = False,
        chunk_bytes: int = CHUNK_BYTES,
        metadata: Mapping[str, Mapping[str, Any]] | None = None,
        max_pairs: int | None = None,
        max_seconds: float | None = None,
        clock: Callable[[], int] = time.time_ns,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(
                f"compression: expected one of {', '.join(COMPRESSIONS)}, got {compression!r}"
            )
        if split_mb is not None and not split_mb > 0:
            raise ValueError(f"split_mb: expected a size in MB above 0, got {split_mb!r}")
        self.rig = rig
        self.template = _checked_template(str(path))
        self.mapping = Ros2Mapping(rig, topics)
        self.compression = compression
        self.split_bytes = int(split_mb * 1024 * 1024) if split_mb else None
        self.overwrite = overwrite
        self.next_free = next_free
        self.chunk_bytes = chunk_bytes
        self.extra_metadata = {k: dict(v) for k, v in (metadata or {}).items()}
        self.clock = clock
        self.max_pairs = max_pairs
        self.max_ns = int(max_seconds * 1e9) if max_seconds is not None else None
        self.first_stamp_ns: int | None = None
        self.last_stamp_ns: int | None = None
        self.done = threading.Event()  # set when the recording stopped or failed
        self.files: list[Path] = []
        self.pairs = 0
        self.bytes_done = 0  # of the files already closed
        self.error: str | None = None
        self.state = "waiting"  # waiting (no pair yet), recording, stopped, failed
        self._file: McapFile | None = None
        self._settings: dict[str, Any] | None = None
        self._calibration: Any = _UNWRITTEN
        self._books: Callable[[], Mapping[str, Any]] | None = None
        self._lock = threading.RLock()  # books() is read under it, also from write_health
        self._index = 0

    # -- the sink contract -------------------------------------------------------------
    def attach_books(self, books: Callable[[], Mapping[str, Any]]) -> None:
        """The runner's counters (offered, written, dropped), read for the
        status and ``/diagnostics``."""
        self._books = books

    def write(self, result: Any) -> None:
        if self.state in ("stopped", "failed"):
            return
        stamp = int(result.stamp_ns)
        if self.first_stamp_ns is None:
            self.first_stamp_ns = stamp
        if self.max_ns is not None and stamp - self.first_stamp_ns >= self.max_ns:
            self._stop()
            return
        with self._guard():
            f = self._open(stamp)
            if self._calibration is _UNWRITTEN or result.calibration is not self._calibration:
                self._calibration = result.calibration
                self._write_calibration(f, result)
            for message in self.mapping.result_messages(result):
                f.write(message, sequence=result.seq)
            self.pairs += 1
            self.last_stamp_ns = stamp
            f.flush()
            if self.split_bytes is not None and f.size >= self.split_bytes:
                self._close_file()
        if self.max_pairs is not None and self.pairs >= self.max_pairs:
            self._stop()

    def _stop(self) -> None:
        """The asked-for length is recorded: close the file, write no more."""
        self._end(only_if_running=True)

    def write_settings(self, settings: dict[str, Any]) -> None:
        self._settings = dict(settings)
        if self._file is None or self.state != "recording":
            return
        with self._guard():
            # logged at the time they came in force (a matcher change: just before the
            # first pair matched with it), so that a replay applies them from that pair on
            at = settings.get("at_ns")
            stamp = at if isinstance(at, int) and not isinstance(at, bool) else self.clock()
            self._file.write(self.mapping.settings_message(settings, stamp))

    def write_odometry(self, pose: Any) -> None:
        if self._file is None or self.state != "recording":
            return
        with self._guard():
            self._file.write(self.mapping.odometry(pose), sequence=pose.seq)
            self._file.write(self.mapping.odometry_tf(pose), sequence=pose.seq)

    def write_health(self, health: dict[str, Any]) -> None:
        if self._file is None or self.state != "recording":
            return
        with self._guard():
            msg = self.mapping.diagnostics(health, self.clock(), self.books())
            self._file.write(msg)

    def close(self) -> None:
        self._end(only_if_running=False)

    def _end(self, *, only_if_running: bool) -> None:
        with self._lock:
            if self.state in ("stopped", "failed") and only_if_running:
                return
            if self.state in ("recording", "waiting"):
                self.state = "stopped"
            try:
                self._close_file()
            except OSError as exc:
                self._fail(exc)
        self.done.set()

    # -- books -------------------------------------------------------------------------
    def books(self) -> dict[str, Any]:
        """What the recording has done: pairs, bytes, files, drops."""
        runner = dict(self._books()) if self._books is not None else {}
        with self._lock:  # not between a file's closing and its size being counted
            return self._books_locked(runner)

    def _books_locked(self, runner: Mapping[str, Any]) -> dict[str, Any]:
        open_bytes = self._file.size if self._file is not None else 0
        return {
            "state": self.state,
            "pairs": self.pairs,
            "bytes": self.bytes_done + open_bytes,
            "files": [str(p) for p in self.files],
            "seconds": (
                (self.last_stamp_ns - self.first_stamp_ns) / 1e9
                if self.last_stamp_ns is not None and self.first_stamp_ns is not None
                else 0.0
            ),
            "dropped": int(runner.get("dropped", 0)),
            "error": self.error,
        }

    # -- files -------------------------------------------------------------------------
    def _path(self, stamp_ns: int) -> Path:
        fields = {"rig": self.rig, "start": _stamp(stamp_ns), "index": self._index}
        name = self.template.format(**fields)
        splits = self.split_bytes is not None or self._index > 0
        if splits and "{index}" not in self.template:  # two splits may share a second
            p = Path(name)
            name = str(p.with_name(f"{p.stem}-{self._index:03d}{p.suffix}"))
        return Path(name)

    def open(self, stamp_ns: int) -> McapFile:
        """The current file, made now if there is none (the first pair makes it
        otherwise): a caller that wants the file refused before the rig runs
        calls this; :class:`RecordingError` says why it cannot be written."""
        return self._open(stamp_ns)

    def _open(self, stamp_ns: int) -> McapFile:
        if self._file is not None:
            return self._file
        path = self._path(stamp_ns)
        if self.next_free and not self.overwrite:
            taken, n = path, 0
            while path.exists():  # an earlier run's: kept, the next name used
                n += 1
                path = taken.with_name(f"{taken.stem}.{n}{taken.suffix}")
        f = McapFile(
            path,
            compression=self.compression,
            chunk_bytes=self.chunk_bytes,
            overwrite=self.overwrite,
        )
        self._file = f
        self.files.append(path)
        self._index += 1
        self.state = "recording"
        f.metadata(
            "rigsync", {"version": version(), "rig": self.rig, "file_index": self._index - 1}
        )
        for name, values in self.extra_metadata.items():
            f.metadata(name, values)
        if self._settings is not None:
            f.metadata("settings", self._settings)
            f.write(self.mapping.settings_message(self._settings, stamp_ns))
        self._calibration = _UNWRITTEN  # each file carries the calibration and frames
        return f

    def _write_calibration(self, f: McapFile, result: Any) -> None:
        calib = result.calibration
        baseline = None
        rect = getattr(result.result, "_rectifier", None)
        if rect is not None:
            baseline = float(rect.rectification.baseline_m)
        f.write(self.mapping.tf_static(baseline, int(result.stamp_ns)))
        if calib is not None:
            from rigsync.calibration.io import calibration_text

            f.attach(
                "calibration.yaml",
                "application/yaml",
                calibration_text(calib).encode(),
                int(result.stamp_ns),
            )

    def _close_file(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            self._write_devices(f)
            f.close()
            self.bytes_done += f.path.stat().st_size if f.path.exists() else 0

    def _write_devices(self, f: McapFile) -> None:
        """Which devices made the file (driver, model, serial), one metadata
        record each, as the rig last reported them: at the end of the file,
        since cameras say who they are only once they are open."""
        devices = (self._settings or {}).get("devices") or {}
        for device, identity in devices.items():
            f.metadata(f"device.{device}", {k: "" if v is None else v for k, v in identity.items()})

    def _fail(self, exc: BaseException) -> None:
        where = self._file.path if self._file is not None else self.template
        self.error = f"{where}: {exc}"
        self.state = "failed"
        log.error("rig %s: recording stopped: %s", self.rig, self.error)
        self.done.set()
        f, self._file = self._file, None
        if f is not None:
            try:
                f.close()
            except Exception:  # the disk that failed the write may fail the summary too
                log.debug("rig %s: %s not closed cleanly", self.rig, f.path, exc_info=True)

    def _guard(self) -> _Guard:
        return _Guard(self)


class _Guard:
    """Holds the sink's lock; an OSError (the disk, the path) fails the
    recording and raises a :class:`RecordingError` naming the file, once."""

    def __init__(self, sink: McapSink) -> None:
        self.sink = sink

    def __enter__(self) -> None:
        self.sink._lock.acquire()

    def __exit__(self, kind: Any, exc: BaseException | None, tb: Any) -> None:
        try:
            if isinstance(exc, RecordingError):
                self.sink.error = str(exc)
                self.sink.state = "failed"
                self.sink.done.set()
            elif isinstance(exc, OSError):
                self.sink._fail(exc)
                raise RecordingError(f"recording stopped: {self.sink.error}") from exc
        finally:
            self.sink._lock.release()


def mcap_sink(rig: str, options: dict[str, Any]) -> McapSink:
    """The factory of ``sinks: [{kind: mcap, path: ..., split_mb: ..., topics:
    [...], compression: zstd|lz4|none}]``."""
    known = {"path", "split_mb", "topics", "compression", "overwrite"}
    unknown = set(options) - known
    if unknown or "path" not in options:
        raise ValueError(
            "an mcap sink takes path (and split_mb, topics, compression, overwrite), got "
            + (", ".join(sorted(options)) or "nothing")
        )
    if not isinstance(options["path"], str):
        raise ValueError(f"path: expected a file name, got {options['path']!r}")
    topics = options.get("topics", sorted(DEFAULT_TOPICS))
    if isinstance(topics, str) or not all(isinstance(t, str) for t in topics):
        raise ValueError(f"topics: expected a list of {', '.join(RESULT_TOPICS)}, got {topics!r}")
    return McapSink(
        rig,
        options["path"],
        topics=topics,
        compression=str(options.get("compression", "zstd")),
        split_mb=options.get("split_mb"),
        overwrite=bool(options.get("overwrite", False)),
        next_free=True,  # always on: a restart must not stop on the last run's file
    )

"""The host side of the rigsync trigger board (firmware/arduino_trigger/PROTOCOL.md).

Two layers, as pyserial-based drivers such as python-can's slcan do it:

* :class:`TriggerController` is the protocol: it opens the port (a path, a
  pyserial URL, or ``auto``: found by USB id), waits for the board, sends one
  command at a time with a checksum and a timeout, and runs a reader thread
  that verifies every device line's checksum (a corrupted line is counted and
  never acted on), hands replies to the waiting command and queues ``P``
  stamps with their host arrival time. When the port disappears (USB unplugged,
  the board reset by a brown-out) it reconnects with exponential backoff and
  puts back rate, width, polarity, stamps and the running state; a command
  asked for during the outage fails at once with :class:`DeviceDisconnected`
  rather than hanging.
* :class:`ArduinoTrigger` is the rig's :class:`~.base.Trigger` over it. The host
  time of each pulse is the board's own microsecond stamp mapped through a
  :class:`~.trigger_clock.ClockModel`, not the line's arrival: USB delays each
  line by 0.1 to several ms, and the model takes that out. The line's own time
  on the wire is known and is taken off first: at 115200 baud a ``P`` line of
  14 to 30 bytes takes 1.2 to 2.6 ms to send, and grows a byte each time a
  number gains a digit, which the model would otherwise see as latency.

Why wait for ``READY`` instead of sleeping: opening the port pulls DTR, which
resets an Uno; its bootloader listens for a second and would take our bytes
as its own commands. A board with auto-reset disabled, and the simulation,
send no banner: then, after ``ready_timeout`` (or at once, when a valid device
line shows the sketch is already running), ``ID?`` asks.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from .base import (
    CounterGroup,
    DeviceConfigError,
    DeviceDisconnected,
    DeviceError,
    DeviceNotFound,
    DeviceTimeout,
    TriggerBase,
    TriggerPulse,
    put_dropping_oldest,
)
from .trigger_clock import ClockModel

log = logging.getLogger(__name__)

#: USB (vendor, product) ids of boards that carry the trigger firmware
USB_IDS: dict[tuple[int, int], str] = {
    (0x2341, 0x0043): "Arduino Uno",
    (0x2341, 0x0001): "Arduino Uno (old)",
    (0x2A03, 0x0043): "Arduino Uno (arduino.org)",
    (0x1A86, 0x7523): "CH340 (Nano clones)",
    (0x0403, 0x6001): "FTDI FT232 (Nano, Duemilanove)",
}
#: any product of these vendors counts too (Arduino's own boards)
USB_VENDORS = {0x2341: "Arduino", 0x2A03: "Arduino"}
DEVICE_ID = "rigsync-trigger"
PROTO = "1"
ERR_CODES = {
    1: "unknown command",
    2: "line too long",
    3: "malformed argument",
    4: "value out of range",
    5: "not possible in this state",
    6: "bad checksum",
    7: "bad character",
}


def checksum(body: str) -> str:
    """``HH`` of a line: XOR of the body's bytes, two upper-case hex digits (as NMEA)."""
    x = 0
    for b in body.encode("ascii", "replace"):
        x ^= b
    return f"{x:02X}"


def with_checksum(body: str) -> str:
    return f"{body}*{checksum(body)}"


def verify(line: str) -> str | None:
    """The body of a device line whose checksum matches, else None."""
    if len(line) < 3 or line[-3] != "*":
        return None
    body, given = line[:-3], line[-2:]
    return body if checksum(body) == given else None


def ids_looked_for() -> str:
    ids = [f"{v:04x}:{p:04x}" for v, p in USB_IDS] + [f"{v:04x}:*" for v in USB_VENDORS]
    return ", ".join(ids)


class TriggerCommandError(DeviceConfigError):
    """The board refused a command (``ERR <code> <reason>``); nothing changed on it.

    ``code`` is the protocol's error code (1 unknown command .. 7 bad
    character), ``reason`` the board's words, ``command`` what was sent."""

    def __init__(self, device: str, command: str, code: int, reason: str) -> None:
        self.command = command
        self.reason = reason
        meaning = ERR_CODES.get(code, "unknown error")
        super().__init__(device, f"{command!r} refused: {meaning}: {reason}", code=code)


class NotATrigger(DeviceNotFound):
    """Something answers on the port, but not as a rigsync trigger. Its message
    starts with the port (``/dev/ttyUSB0 is not a rigsync trigger: it said ...``)."""

    def __str__(self) -> str:
        return self.message


@dataclass(frozen=True, slots=True)
class PulseStamp:
    """One ``P`` line: the pulse's sequence number, its time on the board's
    clock (us since boot, 64-bit) and when the line reached the host
    (``time.monotonic_ns()``)."""

    seq: int
    device_us: int
    host_ts_ns: int


@dataclass(frozen=True, slots=True)
class TriggerStatus:
    """The reply to ``STATUS?``."""

    running: bool
    rate_hz: float
    width_us: float
    count: int
    uptime_us: int
    polarity: str
    stamps: int
    lost: int


@dataclass
class ControllerStats(CounterGroup):
    """What the controller counted: lines read, lines dropped for a bad checksum
    or no checksum, stamps, stamps missing from the seq order (``stamp_gaps``,
    in stamps), stamps dropped because nobody read them, command timeouts,
    refused commands, reconnects, and device lines that came when no command
    waited (``unexpected``)."""

    lines: int = 0
    bad_lines: int = 0
    stamps: int = 0
    stamp_gaps: int = 0
    stamps_dropped: int = 0
    timeouts: int = 0
    refused: int = 0
    reconnects: int = 0
    unexpected: int = 0


def _port_path(port: str) -> str:
    """``serial:///dev/ttyACM0`` -> ``/dev/ttyACM0``; other URLs pass to pyserial as they are."""
    return port[len("serial://") :] if port.startswith("serial://") else port


def find_ports(comports: Callable[[], Iterable[Any]] | None = None) -> list[str]:
    """Serial ports whose USB id is one a trigger board has (:data:`USB_IDS`)."""
    if comports is None:
        from serial.tools import list_ports

        comports = list_ports.comports
    found = []
    for info in comports():
        vid, pid = getattr(info, "vid", None), getattr(info, "pid", None)
        if vid is None:
            continue
        if (vid, pid) in USB_IDS or vid in USB_VENDORS:
            found.append(info.device)
    return sorted(found)


class TriggerController:
    """The trigger board's protocol over pyserial; see the module docstring.

    ``port`` is a device path, ``serial:///dev/...``, any pyserial URL, or
    None/``"auto"`` to find the board by USB id (several candidates: each is
    asked ``ID?`` and the first rigsync trigger is taken). ``timeout`` bounds
    each command, ``ready_timeout`` the wait for the boot banner.
    ``stamp_queue`` is how many stamps wait for :meth:`read_stamp` (0: none
    are queued, listeners only). ``backoff`` is the first and the longest wait
    between reconnect attempts.
    """

    def __init__(
        self,
        port: str | None = None,
        *,
        baudrate: int = 115200,
        timeout: float = 1.0,
        ready_timeout: float = 2.5,
        reconnect: bool = True,
        backoff: tuple[float, float] = (0.1, 2.0),
        stamp_queue: int = 1024,
        clock: ClockModel | None = None,
        comports: Callable[[], Iterable[Any]] | None = None,
    ) -> None:
        self.requested_port = "auto" if port in (None, "auto") else str(port)
        self.port = self.requested_port  # the path in use, once found
        self.baudrate = baudrate
        self._byte_ns = 10e9 / baudrate  # 8N1: start, eight data and stop bits
        self.timeout = timeout
        self.ready_timeout = ready_timeout
        self.reconnect = reconnect
        self.backoff = backoff
        self.clock = clock if clock is not None else ClockModel()
        self.stats = ControllerStats()
        self.identity: str | None = None
        self._comports = comports
        self._stamps: queue.Queue[PulseStamp] | None = (
            queue.Queue(maxsize=stamp_queue) if stamp_queue > 0 else None
        )
        self._listeners: list[Callable[[PulseStamp], None]] = []
        self._ser: Any = None
        self._connected = False
        self._closing = threading.Event()
        self._reader: threading.Thread | None = None
        self._cmd_lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._replies: queue.Queue[str | None] = queue.Queue()
        self._waiting = False
        self._banner = threading.Event()
        self._alive = threading.Event()  # any valid device line seen
        self._heard: deque[str] = deque(maxlen=4)  # raw lines, for "it said ..."
        self._buf = b""
        self._last_seq: int | None = None
        self._outage_since: float | None = None
        self.attempts = 0
        # what the host asked for, put back after a reconnect
        self._want: dict[str, Any] = {}
        self._want_running = False

    # -- open / close -------------------------------------------------------------
    def open(self) -> TriggerController:
        """Find and open the port, handshake and start the reader thread."""
        if self._reader is not None:
            return self
        self._closing.clear()
        self._connect()
        self._reader = threading.Thread(
            target=self._read_loop, name=f"trigger-reader {self.port}", daemon=True
        )
        self._reader.start()
        try:
            self._handshake()
        except BaseException:
            self.close()
            raise
        self._connected = True
        return self

    def close(self) -> None:
        self._closing.set()
        self._fail_waiting()
        reader, self._reader = self._reader, None
        self._drop_port()
        if reader is not None and reader is not threading.current_thread():
            reader.join(timeout=2.0)

    def __enter__(self) -> TriggerController:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._connected

    def add_stamp_listener(self, callback: Callable[[PulseStamp], None]) -> None:
        """Call ``callback(stamp)`` from the reader thread for every stamp as it
        arrives (after the clock model has it). It must be quick and must not
        send commands (the reader would wait on itself)."""
        self._listeners.append(callback)

    def _resolve(self) -> str:
        if self.requested_port != "auto":
            return _port_path(self.requested_port)
        candidates = find_ports(self._comports)
        if not candidates:
            raise DeviceNotFound(
                "auto", f"no trigger board found: no serial port with USB id {ids_looked_for()}"
            )
        if len(candidates) == 1:
            return candidates[0]
        said = []
        for path in candidates:  # several boards: the one that says it is a rigsync trigger
            probe = TriggerController(
                path, baudrate=self.baudrate, timeout=self.timeout,
                ready_timeout=self.ready_timeout, reconnect=False, stamp_queue=0,
            )  # fmt: skip
            try:
                probe.open()
            except DeviceError as exc:
                said.append(f"{path}: {exc.message}")
                continue
            probe.close()
            return path
        raise NotATrigger(
            "auto", "auto: none of the boards is a rigsync trigger: " + "; ".join(said)
        )

    def _connect(self) -> None:
        """Open the port (no handshake): raises DeviceNotFound when it is not there."""
        import serial

        path = self._resolve()
        if "://" not in path and not os.path.exists(path):
            raise DeviceNotFound(
                self.requested_port, f"no such serial port: nothing at {path} (is it plugged in?)"
            )
        try:
            if "://" in path:
                ser = serial.serial_for_url(path, baudrate=self.baudrate, timeout=0.05)
            else:
                ser = serial.Serial(path, baudrate=self.baudrate, timeout=0.05, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceNotFound(
                self.requested_port, f"cannot open serial port: {_reason(exc)}"
            ) from None
        self.port = path
        self._buf = b""
        self._banner.clear()
        self._alive.clear()
        self._heard.clear()
        self._last_seq = None
        self._ser = ser

    def _drop_port(self) -> None:
        self._connected = False
        ser, self._ser = self._ser, None
        if ser is not None:
            with contextlib.suppress(Exception):
                ser.close()

    def _handshake(self) -> None:
        """Wait for ``READY`` (or any valid line), then ask ``ID?``."""
        deadline = time.monotonic() + self.ready_timeout
        while not self._banner.is_set() and not self._alive.is_set():
            if self._ser is None:
                raise DeviceDisconnected(self.port, "the port went away during the handshake")
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self._alive.wait(min(left, 0.05))
        try:
            reply = self._command("ID?", internal=True)
        except DeviceTimeout:
            said = "; ".join(repr(s) for s in self._heard) or "nothing"
            raise NotATrigger(
                self.port,
                f"{self.port} is not a rigsync trigger: it said {said} "
                f"(no READY within {self.ready_timeout:g} s, no reply to ID?)",
            ) from None
        except TriggerCommandError as exc:
            raise NotATrigger(
                self.port, f"{self.port} is not a rigsync trigger: it said ERR to ID? ({exc})"
            ) from None
        words = reply.split()
        if len(words) < 4 or words[:3] != ["OK", "ID", DEVICE_ID]:
            raise NotATrigger(self.port, f"{self.port} is not a rigsync trigger: it said {reply!r}")
        proto = next((w.split("=", 1)[1] for w in words if w.startswith("proto=")), None)
        if proto != PROTO:
            raise NotATrigger(
                self.port,
                f"{self.port} is not a rigsync trigger of protocol {PROTO}: it said {reply!r}",
            )
        self.identity = " ".join(words[2:])
        log.info("trigger %s: %s", self.port, self.identity)

    # -- the reader thread --------------------------------------------------------
    def _read_loop(self) -> None:
        import serial

        while not self._closing.is_set():
            ser = self._ser
            if ser is None:
                self._reconnect_loop()
                continue
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if self._closing.is_set():
                    return
                self._lost(exc, ser)
                continue
            if not data:
                continue
            arrival = time.monotonic_ns()
            self._buf += data
            while b"\n" in self._buf:
                raw, self._buf = self._buf.split(b"\n", 1)
                # the line, its LF and what came after it in this read all crossed
                # the serial line before `arrival`, a byte every ten bit times: the
                # line began to leave the board at least that long before
                wire_ns = round((len(raw) + 1 + len(self._buf)) * self._byte_ns)
                line = raw.replace(b"\r", b"").decode("ascii", "replace")
                self._on_line(line, arrival, arrival - wire_ns)
            if len(self._buf) > 4096:  # a device that never sends LF
                self._heard.append(self._buf[:80].decode("ascii", "replace"))
                self.stats.add("bad_lines")
                self._buf = b""

    def _on_line(self, line: str, arrival_ns: int, sent_ns: int | None = None) -> None:
        self.stats.add("lines")
        body = verify(line)
        if body is None:
            if line:
                self.stats.add("bad_lines")
                self._heard.append(line[:80])
                log.debug("trigger %s: dropped line %r (checksum)", self.port, line)
            return
        self._alive.set()
        kind = body.split(" ", 1)[0]
        if kind == "P":
            self._on_stamp(body, arrival_ns, arrival_ns if sent_ns is None else sent_ns)
        elif kind == "READY":
            self._heard.append(line[:80])
            if body.split()[1:2] == [DEVICE_ID]:
                self._banner.set()
                self._last_seq = None  # the board rebooted: its counter is back at 0
        elif kind in ("OK", "ERR", "STATUS"):
            if self._waiting:
                self._replies.put(body)
            else:
                self.stats.add("unexpected")
        else:
            self.stats.add("unexpected")

    def _on_stamp(self, body: str, arrival_ns: int, sent_ns: int) -> None:
        parts = body.split()
        try:
            seq, t_us = int(parts[1]), int(parts[2])
        except (IndexError, ValueError):
            self.stats.add("unexpected")
            return
        every = int(self._want.get("stamps", 1) or 1)
        if self._last_seq is not None:
            missing = ((seq - self._last_seq) % 2**32) // every - 1
            if missing > 0:
                self.stats.add("stamp_gaps", missing)
        self._last_seq = seq
        self.stats.add("stamps")
        self.clock.add(t_us, sent_ns)  # the time on the wire is known: no latency to fit
        stamp = PulseStamp(seq, t_us, arrival_ns)
        if self._stamps is not None and put_dropping_oldest(self._stamps, stamp):
            self.stats.add("stamps_dropped")
        for callback in list(self._listeners):
            try:
                callback(stamp)
            except Exception:  # a listener's bug must not stop the reader
                log.exception("trigger %s: stamp listener failed", self.port)

    def _lost(self, exc: BaseException, ser: Any) -> None:
        if ser is not self._ser:  # an old port's failure, after a reconnect
            return
        log.warning("trigger %s: port lost (%s)", self.port, _reason(exc))
        self._outage_since = time.monotonic()
        self._drop_port()
        self._fail_waiting()
        if not self.reconnect:
            self._closing.set()

    def _reconnect_loop(self) -> None:
        """Reopen the port with exponential backoff, then handshake and restore (in
        a helper thread, since replies come through this reader thread)."""
        delay, longest = self.backoff
        while not self._closing.is_set():
            if self._closing.wait(delay):
                return
            self.attempts += 1
            try:
                self._connect()
            except DeviceError as exc:
                log.debug("trigger %s: reconnect attempt %d: %s", self.port, self.attempts, exc)
                delay = min(delay * 2, longest)
                continue
            self.clock.reset()  # the board may have rebooted, or be another board
            threading.Thread(target=self._restore, name="trigger-restore", daemon=True).start()
            return

    def _restore(self) -> None:
        try:
            self._handshake()
            self._apply_wanted()
        except DeviceError as exc:
            log.warning("trigger %s: reconnected but could not restore: %s", self.port, exc)
            self._connected = False
            ser = self._ser
            if ser is not None:  # make the reader see a lost port and try again
                with contextlib.suppress(Exception):
                    ser.close()
            return
        self._connected = True
        self.stats.add("reconnects")
        self._outage_since = None
        log.info("trigger %s: reconnected, state restored", self.port)

    def _apply_wanted(self) -> None:
        want = dict(self._want)
        steps = [k for k in ("rate", "width") if k in want]
        try:
            for k in steps:
                self._send_setting(k, want[k])
        except TriggerCommandError as exc:
            if exc.code != 4:
                raise
            for k in reversed(steps):  # the board's old width did not fit: width first
                self._send_setting(k, want[k])
        for key in ("polarity", "stamps"):
            if key in want:
                self._send_setting(key, want[key])
        if self._want_running:
            self._command("START", internal=True)

    def _send_setting(self, key: str, value: Any) -> str:
        if key == "rate":
            return self._command(f"RATE {_fmt_rate(value)}", internal=True)
        if key == "width":
            return self._command(f"WIDTH {round(value)}", internal=True)
        if key == "polarity":
            return self._command(f"POLARITY {value.upper()}", internal=True)
        return self._command(_stamps_cmd(int(value)), internal=True)

    def _fail_waiting(self) -> None:
        if self._waiting:
            self._replies.put(None)

    # -- commands -------------------------------------------------------------------
    def _command(self, command: str, *, internal: bool = False) -> str:
        """Send one command and return its reply body; ERR raises TriggerCommandError."""
        if self._ser is None or (not internal and not self._connected):
            raise self._outage_error(command)
        word = command.split()[0].upper()
        expect = {"ID?": "OK ID", "STATUS?": "STATUS"}.get(word, f"OK {word}")
        with self._cmd_lock:
            while not self._replies.empty():  # a reply that came after its command timed out
                self._replies.get_nowait()
            self._waiting = True
            try:
                self._write(with_checksum(command) + "\n")
                deadline = time.monotonic() + self.timeout
                while True:
                    left = deadline - time.monotonic()
                    try:
                        reply = self._replies.get(timeout=max(left, 0.0))
                    except queue.Empty:
                        self.stats.add("timeouts")
                        raise DeviceTimeout(
                            self.port, f"no reply to {command!r} within {self.timeout:g} s"
                        ) from None
                    if reply is None:
                        raise self._outage_error(command)
                    if reply.startswith("ERR"):
                        self.stats.add("refused")
                        code, reason = _parse_err(reply)
                        raise TriggerCommandError(self.port, command, code, reason)
                    if reply == expect or reply.startswith(expect + " "):
                        return reply
                    self.stats.add("unexpected")  # a stale reply to another command
            finally:
                self._waiting = False

    def _write(self, text: str) -> None:
        import serial

        ser = self._ser
        if ser is None:
            raise self._outage_error(text.strip())
        try:
            with self._write_lock:
                ser.write(text.encode("ascii"))
        except (serial.SerialException, OSError) as exc:
            self._lost(exc, ser)
            raise self._outage_error(text.strip()) from None

    def _outage_error(self, command: str) -> DeviceDisconnected:
        if self._closing.is_set() and not self.reconnect:
            return DeviceDisconnected(self.port, f"cannot send {command!r}: the port is closed")
        since = self._outage_since
        how = f" {time.monotonic() - since:.1f} s ago" if since is not None else ""
        return DeviceDisconnected(
            self.port,
            f"cannot send {command!r}: the port went away{how}, reconnecting "
            f"(attempt {self.attempts})",
        )

    def identify(self) -> str:
        """``rigsync-trigger <version> proto=1 mcu=... f_cpu=...``."""
        reply = self._command("ID?")
        self.identity = reply.split(" ", 2)[2]
        return self.identity

    def status(self) -> TriggerStatus:
        reply = self._command("STATUS?")
        kv = dict(w.split("=", 1) for w in reply.split()[1:] if "=" in w)
        try:
            return TriggerStatus(
                running=kv["running"] == "1",
                rate_hz=float(kv["rate"]),
                width_us=float(kv["width"]),
                count=int(kv["count"]),
                uptime_us=int(kv["uptime_us"]),
                polarity=kv["polarity"],
                stamps=int(kv["stamps"]),
                lost=int(kv["lost"]),
            )
        except (KeyError, ValueError) as exc:
            raise DeviceError(self.port, f"malformed STATUS reply {reply!r}: {exc}") from None

    def set_rate(self, hz: float) -> float:
        """Set the pulse rate; returns the rate the board's timer makes."""
        reply = self._command(f"RATE {_fmt_rate(hz)}")
        self._want["rate"] = hz
        return float(reply.split()[2])

    def set_width(self, us: float) -> float:
        """Set the pulse width (whole microseconds); returns the width the timer makes."""
        reply = self._command(f"WIDTH {round(us)}")
        self._want["width"] = us
        return float(reply.split()[2])

    def set_polarity(self, polarity: str) -> None:
        if polarity.lower() not in ("high", "low"):
            raise DeviceConfigError(
                self.port, f"polarity must be 'high' or 'low', got {polarity!r}"
            )
        self._command(f"POLARITY {polarity.upper()}")
        self._want["polarity"] = polarity.lower()

    def start(self) -> None:
        self._command("START")
        self._want_running = True

    def stop(self) -> None:
        self._command("STOP")
        self._want_running = False

    def burst(self, n: int) -> None:
        """``n`` pulses at the rate, then stopped (refused while running)."""
        self._command(f"BURST {int(n)}")

    def reset_counter(self) -> None:
        """The pulse counter back to 0: the next pulse has seq 0."""
        self._command("RESET")
        self._last_seq = None

    def set_stamps(self, every: int) -> None:
        """Report every ``every``-th pulse (1: all, 0: none)."""
        self._command(_stamps_cmd(every))
        self._want["stamps"] = every

    def read_stamp(self, timeout: float) -> PulseStamp:
        """The next stamp, or DeviceTimeout after ``timeout`` seconds."""
        if self._stamps is None:
            raise DeviceConfigError(self.port, "stamp_queue is 0: stamps go to listeners only")
        try:
            return self._stamps.get(timeout=timeout)
        except queue.Empty:
            if not self._connected and self._reader is not None:
                raise self._outage_error("(waiting for a stamp)") from None
            raise DeviceTimeout(self.port, f"no stamp within {timeout * 1000:.0f} ms") from None


def _fmt_rate(hz: float) -> str:
    text = f"{float(hz):.6f}".rstrip("0").rstrip(".")
    return text or "0"


def _stamps_cmd(every: int) -> str:
    if every < 0:
        raise ValueError(f"stamps every must be >= 0 (0: off), got {every}")
    return "STAMPS OFF" if every == 0 else "STAMPS ON" if every == 1 else f"STAMPS EVERY {every}"


def _parse_err(reply: str) -> tuple[int, str]:
    parts = reply.split(" ", 2)
    try:
        code = int(parts[1])
    except (IndexError, ValueError):
        return 0, reply
    return code, parts[2] if len(parts) > 2 else ""


def _reason(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


class ArduinoTrigger(TriggerBase):
    """The rig's trigger on a rigsync trigger board (``port:`` a serial path or ``auto``).

    Pulses come from the board's stamps; each :class:`~.base.TriggerPulse`
    carries the board's sequence number, ``device_ts_ns`` = its microsecond
    stamp in ns, and ``host_ts_ns`` = the clock model's estimate of when the
    pulse happened on the host clock (not when its line arrived).
    """

    driver = "arduino"
    MAX_RATE_HZ = 200.0
    MIN_RATE_HZ = 0.5
    QUEUE = 256

    def __init__(
        self,
        port: str = "auto",
        *,
        rate_hz: float = 20.0,
        width_us: float = 500.0,
        polarity: str = "high",
        join_timeout_s: float = 2.0,
        latency_floor_us: float = 0.0,
        **controller: Any,
    ) -> None:
        super().__init__(port, rate_hz=rate_hz, width_us=width_us, join_timeout_s=join_timeout_s)
        if rate_hz < self.MIN_RATE_HZ:
            raise DeviceConfigError(
                port, f"rate_hz must be at least {self.MIN_RATE_HZ:g} for the board, got {rate_hz}"
            )
        self.polarity = polarity
        self._controller_args = controller
        self._ctl: TriggerController | None = None
        self._pulses: queue.Queue[TriggerPulse] = queue.Queue(maxsize=self.QUEUE)
        self._listeners: list[Callable[[TriggerPulse], None]] = []
        self.clock = ClockModel(min_latency_ns=round(latency_floor_us * 1000))
        self.dropped_reports = 0
        self.achieved_rate_hz: float | None = None
        self.achieved_width_us: float | None = None

    @property
    def controller(self) -> TriggerController | None:
        return self._ctl

    @property
    def device_stats(self) -> dict[str, int]:
        """The controller's counters (bad lines, gaps, reconnects, ...)."""
        return self._ctl.stats.as_dict() if self._ctl is not None else {}

    def add_listener(self, callback: Callable[[TriggerPulse], None]) -> None:
        """Call ``callback(pulse)`` from the reader thread for each pulse as it arrives."""
        self._listeners.append(callback)

    def _on_stamp(self, stamp: PulseStamp) -> None:
        pulse = TriggerPulse(
            seq=stamp.seq,
            host_ts_ns=self.clock.to_host_ns(stamp.device_us),
            device_ts_ns=stamp.device_us * 1000,
        )
        if not self._running:
            return
        if put_dropping_oldest(self._pulses, pulse):
            self.dropped_reports += 1
        for callback in list(self._listeners):
            try:
                callback(pulse)
            except Exception:
                log.exception("trigger %s: pulse listener failed", self.name)

    # -- TriggerBase hooks ------------------------------------------------------------
    def _open(self) -> None:
        ctl = TriggerController(self.name, clock=self.clock, stamp_queue=0, **self._controller_args)
        ctl.add_stamp_listener(self._on_stamp)
        ctl.open()
        try:
            ctl.stop()
            self.achieved_rate_hz = ctl.set_rate(self._rate_hz)
            self.achieved_width_us = ctl.set_width(self.width_us)
            ctl.set_polarity(self.polarity)
            ctl.set_stamps(1)
        except BaseException:
            ctl.close()
            raise
        self._ctl = ctl

    def _close(self) -> None:
        ctl, self._ctl = self._ctl, None
        if ctl is not None:
            ctl.close()

    def _start(self) -> None:
        assert self._ctl is not None
        while not self._pulses.empty():
            self._pulses.get_nowait()
        self._running = True  # pulses arriving from now on are queued
        try:
            self._ctl.start()
        except BaseException:
            self._running = False
            raise

    def _stop(self) -> None:
        if self._ctl is not None and self._ctl.connected:
            self._ctl.stop()

    def _read_pulse(self, timeout: float) -> TriggerPulse:
        try:
            return self._pulses.get(timeout=timeout)
        except queue.Empty:
            ctl = self._ctl
            if ctl is not None and not ctl.connected:
                raise DeviceDisconnected(
                    self.name, f"no pulse within {timeout * 1000:.0f} ms: the port went away"
                ) from None
            raise DeviceTimeout(self.name, f"no pulse within {timeout * 1000:.0f} ms") from None

    def _set_rate(self, rate_hz: float) -> None:
        if rate_hz < self.MIN_RATE_HZ:
            raise DeviceConfigError(
                self.name, f"rate_hz must be at least {self.MIN_RATE_HZ:g}, got {rate_hz}"
            )
        assert self._ctl is not None
        self.achieved_rate_hz = self._ctl.set_rate(rate_hz)


def open_arduino_trigger(
    port: str, *, rate_hz: float, width_us: float, **settings: Any
) -> ArduinoTrigger:
    """The trigger factory of ``serial`` ports (a device path, ``serial://PATH``)
    and ``auto`` (found by USB id): the registry's ``open_trigger`` calls it."""
    return ArduinoTrigger(port, rate_hz=rate_hz, width_us=width_us, **settings)

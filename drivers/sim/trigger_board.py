"""A trigger board in Python, on a pseudo-terminal, speaking the firmware's protocol.

The host driver (:mod:`rigsync.drivers.arduino`) must be tested through its real
serial path, with real pyserial, on every machine: also where the AVR toolchain
and simavr are absent. :class:`FakeTriggerBoard` opens a pty and serves it from a
thread exactly as the firmware serves its UART (firmware/arduino_trigger/
PROTOCOL.md): the boot banner, every command and its ``OK``/``ERR`` reply, the
device checksums, and ``P`` stamps at the rate taken from a simulated device
clock whose crystal is off by ``ppm``.

What makes it a useful fake rather than an echo:

* ``banner=True`` behaves like an Uno: opening the port resets the board (DTR),
  so every open reboots it (defaults, counter and clock from zero) and the
  banner follows. ``banner=False`` behaves like the simulation or a board whose
  auto-reset is disabled: nothing on open, the state survives, ask ``ID?``.
* :attr:`port` is a symlink the fake owns; :meth:`disconnect` closes the pty
  (the host's reads and writes fail as on a USB unplug) and :meth:`reconnect`
  serves a fresh one, a rebooted board, at the same path.
* ``corrupt_every=n`` flips a bit in every n-th line the board sends, after its
  checksum was computed, so the host must drop it.
* ``impostor="text"`` makes it some other serial device that answers every line
  with that text and knows nothing of the protocol.
* ``baudrate`` paces what it sends as the board's UART does (8N1: ten bit
  times a byte, one line after another): a line reaches the pty when its LF
  would have left the board, so a ``P`` line comes a few milliseconds after
  its pulse, as on the wire. ``None`` sends at once.

Pure standard library: it is a driver-level fake, like :mod:`.devices`.
"""

from __future__ import annotations

import contextlib
import os
import select
import tempfile
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path

F_CPU = 16_000_000
PRESCALERS = (1, 8, 64, 256, 1024)
VERSION = "1.0.0"
MAX_LINE = 64


def checksum(body: str) -> str:
    """The protocol's ``HH``: XOR of the body's bytes, two upper-case hex digits."""
    x = 0
    for b in body.encode("ascii", "replace"):
        x ^= b
    return f"{x:02X}"


def timer_for_rate(hz: float) -> tuple[int, int]:
    """(prescaler, TOP) of Timer1 for ``hz``: the smallest prescaler whose TOP fits 16 bits."""
    for presc in PRESCALERS:
        top = round(F_CPU / (presc * hz)) - 1
        if top <= 0xFFFF:
            return presc, top
    raise ValueError(f"rate {hz} Hz is below what Timer1 can make")


class _Refused(Exception):
    def __init__(self, code: int, reason: str) -> None:
        self.code, self.reason = code, reason
        super().__init__(f"ERR {code} {reason}")


@dataclass
class _State:
    """What the firmware holds; all of it goes back to the defaults at boot."""

    presc: int = 64
    top: int = 12499
    width_ticks: int = 125
    polarity: str = "HIGH"
    running: bool = False
    count: int = 0
    stamps: int = 1
    lost: int = 0
    burst_left: int = 0  # 0: run until STOP
    next_pulse_dev_us: float = 0.0

    @property
    def rate(self) -> float:
        return F_CPU / (self.presc * (self.top + 1))

    @property
    def period_us(self) -> float:
        return 1e6 / self.rate

    @property
    def width_us(self) -> float:
        return self.width_ticks * self.presc * 1e6 / F_CPU


class FakeTriggerBoard:
    """The trigger board's protocol on a pty; see the module docstring.

    ``uptime_us`` is the device clock at the first boot (to start past 2^32 us
    and exercise the 64-bit stamp); ``ppm`` how fast the device clock runs.
    ``boot_delay_s`` is how long after a reset the banner comes (an Uno's
    bootloader takes about half a second; a short default keeps tests quick).
    """

    def __init__(
        self,
        *,
        banner: bool = True,
        ppm: float = 0.0,
        corrupt_every: int = 0,
        impostor: str | None = None,
        uptime_us: int = 0,
        boot_delay_s: float = 0.02,
        link_dir: str | None = None,
        baudrate: int | None = 115200,
    ) -> None:
        if baudrate is not None and baudrate <= 0:
            raise ValueError(f"baudrate must be positive or None, got {baudrate}")
        self.banner = banner
        self.byte_ns = 0 if baudrate is None else 10 * 1_000_000_000 / baudrate
        self.ppm = ppm
        self.corrupt_every = corrupt_every
        self.impostor = impostor
        self.boot_delay_s = boot_delay_s
        self._dir = tempfile.mkdtemp(prefix="rigsync-trigger-", dir=link_dir)
        self.port = str(Path(self._dir) / "tty")
        self._uptime0_us = uptime_us
        self._lock = threading.RLock()
        self._master: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.lines_sent = 0
        self.lines_received: list[str] = []
        self.boots = 0
        self.host_opens = 0
        self._overlong = False
        self._outbox: deque[tuple[int, bytes]] = deque()  # (when its LF is out, the line)
        self._wire_free_ns = 0  # when the UART has sent what it was given
        self._boot(uptime_us)

    # -- the simulated device clock -----------------------------------------------
    def _boot(self, uptime_us: int = 0) -> None:
        self.state = _State()
        self._boot_ns = time.monotonic_ns()
        self._boot_uptime_us = uptime_us
        self._banner_due: float | None = None
        self.boots += 1

    def device_us(self, host_ns: int | None = None) -> float:
        """The device clock (us since boot) at host time ``host_ns``."""
        host_ns = time.monotonic_ns() if host_ns is None else host_ns
        return self._boot_uptime_us + (host_ns - self._boot_ns) / 1000 * (1 + self.ppm * 1e-6)

    def host_ns_at(self, device_us: float) -> int:
        """The host time at which the device clock reads ``device_us``."""
        return self._boot_ns + round(
            (device_us - self._boot_uptime_us) * 1000 / (1 + self.ppm * 1e-6)
        )

    # -- serving -------------------------------------------------------------------
    def start(self) -> FakeTriggerBoard:
        self._serve_new_pty()
        return self

    def __enter__(self) -> FakeTriggerBoard:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _serve_new_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        slave_name = os.ttyname(slave)
        os.close(slave)  # the host opens it; while nobody has, the master sees POLLHUP
        os.set_blocking(master, False)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.port)
        os.symlink(slave_name, self.port)
        self._master = master
        self._outbox.clear()  # a new pty: what the old one had not sent is gone
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(master, self._stop), name="fake-trigger-board", daemon=True
        )
        self._thread.start()

    def _close_pty(self) -> None:
        thread, self._thread = self._thread, None
        self._stop.set()
        if thread is not None:
            thread.join(timeout=2.0)
        master, self._master = self._master, None
        if master is not None:
            with contextlib.suppress(OSError):
                os.close(master)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.port)

    def disconnect(self) -> None:
        """Unplug: the pty goes away (the host's reads and writes fail) and the path with it."""
        self._close_pty()

    def reconnect(self) -> None:
        """Plug back in: a freshly booted board on a new pty at the same :attr:`port`."""
        self._close_pty()
        with self._lock:
            self._boot(0)
        self._serve_new_pty()

    def stop(self) -> None:
        self._close_pty()
        with contextlib.suppress(OSError):
            os.rmdir(self._dir)

    def _run(self, master: int, stop: threading.Event) -> None:
        poller = select.poll()
        poller.register(master, select.POLLIN)
        host_open = False
        buf = b""
        while not stop.is_set():
            wait_ms = self._next_event_ms() if host_open else 5
            events = poller.poll(max(0, min(wait_ms, 20)))
            hup = any(ev & select.POLLHUP for _, ev in events)
            if hup:
                if host_open:
                    host_open = False
                    buf = b""
                stop.wait(0.002)  # POLLHUP is level-triggered: do not spin
                continue
            if not host_open:
                host_open = True
                self.host_opens += 1
                if self.banner:  # DTR pulled low on open: the Uno resets
                    with self._lock:
                        self._boot(0)
                        self._banner_due = time.monotonic() + self.boot_delay_s
            if any(ev & select.POLLIN for _, ev in events):
                try:
                    data = os.read(master, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:
                    continue  # the host closed between poll and read
                buf = self._take_lines(master, buf + data)
            self._tick(master)
            self._flush(master)

    def _next_event_ms(self) -> int:
        with self._lock:
            s = self.state
            out = self._outbox[0][0] if self._outbox else None
            if self._banner_due is not None:
                return int(max(0.0, self._banner_due - time.monotonic()) * 1000)
            if s.running:
                due = self.host_ns_at(s.next_pulse_dev_us)
                if out is not None:
                    due = min(due, out)
            elif out is not None:
                due = out
            else:
                return 20
        return int(max(0, due - time.monotonic_ns()) / 1e6)

    def _tick(self, master: int) -> None:
        """Send what is due: the banner after a reset, the pulses whose time has come."""
        with self._lock:
            if self._banner_due is not None and time.monotonic() >= self._banner_due:
                self._banner_due = None
                if self.impostor is None:
                    self._send(master, f"READY rigsync-trigger {VERSION}")
                else:
                    self._send_raw(master, self.impostor)
            s = self.state
            now = time.monotonic_ns()
            while s.running and self.host_ns_at(s.next_pulse_dev_us) <= now:
                t_us = int(s.next_pulse_dev_us)
                seq = s.count % 2**32
                if s.stamps and seq % s.stamps == 0:
                    self._send(master, f"P {seq} {t_us}", at_ns=self.host_ns_at(t_us))
                s.count += 1
                s.next_pulse_dev_us += s.period_us
                if s.burst_left:
                    s.burst_left -= 1
                    if s.burst_left == 0:
                        s.running = False

    # -- lines ---------------------------------------------------------------------
    def _send(self, master: int, body: str, at_ns: int | None = None) -> None:
        line = f"{body}*{checksum(body)}"
        self.lines_sent += 1
        if self.corrupt_every and self.lines_sent % self.corrupt_every == 0:
            i = 0  # flip the lowest bit of the first character: still printable, checksum wrong
            line = chr(ord(line[i]) ^ 1) + line[i + 1 :]
        self._send_raw(master, line, at_ns)

    def _send_raw(self, master: int, text: str, at_ns: int | None = None) -> None:
        """Give the UART a line at ``at_ns`` (now if None): it goes out after what the
        UART already has, a byte every ten bit times, and reaches the pty at its LF."""
        data = text.encode("ascii", "replace") + b"\n"
        with self._lock:
            start = max(time.monotonic_ns() if at_ns is None else at_ns, self._wire_free_ns)
            self._wire_free_ns = start + round(len(data) * self.byte_ns)
            self._outbox.append((self._wire_free_ns, data))
        self._flush(master)

    def _flush(self, master: int) -> None:
        """Write to the pty every line whose last byte is out by now."""
        with self._lock:
            now = time.monotonic_ns()
            while self._outbox and self._outbox[0][0] <= now:
                _, data = self._outbox.popleft()
                with contextlib.suppress(BlockingIOError, OSError):
                    os.write(master, data)

    def _take_lines(self, master: int, buf: bytes) -> bytes:
        """Act on every complete line in ``buf``; return the incomplete rest. A line
        that passes :data:`MAX_LINE` is dropped as it comes and answered once, at its LF."""
        while True:
            if b"\n" in buf:
                raw, buf = buf.split(b"\n", 1)
                if self._overlong:
                    self._overlong = False
                    self._reply_err(master, _Refused(2, "line too long"))
                else:
                    self._on_host_line(master, raw)
                continue
            if len(buf.replace(b"\r", b"")) > MAX_LINE:
                self._overlong, buf = True, b""
            return buf

    def _on_host_line(self, master: int, raw: bytes) -> None:
        raw = raw.replace(b"\r", b"")
        if self.impostor is not None:
            self._send_raw(master, self.impostor)
            return
        if len(raw) > MAX_LINE:
            self._reply_err(master, _Refused(2, "line too long"))
            return
        if any(b < 0x20 or b > 0x7E for b in raw):
            self._reply_err(master, _Refused(7, "bad character"))
            return
        text = raw.decode("ascii").strip()
        if not text:
            return
        self.lines_received.append(text)
        if len(text) >= 3 and text[-3] == "*":
            body, given = text[:-3], text[-2:].upper()
            if checksum(body) != given:
                self._reply_err(
                    master, _Refused(6, f"bad checksum {given}, expected {checksum(body)}")
                )
                return
            text = body.strip()
        with self._lock:
            try:
                reply = self._command(text.split())
            except _Refused as exc:
                self._reply_err(master, exc)
                return
            self._send(master, reply)

    def _reply_err(self, master: int, exc: _Refused) -> None:
        with self._lock:
            self._send(master, f"ERR {exc.code} {exc.reason}")

    def _command(self, tokens: list[str]) -> str:
        s = self.state
        word = tokens[0].upper()
        args = tokens[1:]

        def arity(n: int) -> None:
            if len(args) != n:
                raise _Refused(3, f"{word} takes {n} argument(s), got {len(args)}")

        if word == "ID?":
            arity(0)
            return f"OK ID rigsync-trigger {VERSION} proto=1 mcu=atmega328p f_cpu={F_CPU}"
        if word == "STATUS?":
            arity(0)
            return (
                f"STATUS running={int(s.running)} rate={s.rate:.6f} width={_num(s.width_us)} "
                f"count={s.count} uptime_us={int(self.device_us())} polarity={s.polarity} "
                f"stamps={s.stamps} lost={s.lost}"
            )
        if word == "RATE":
            arity(1)
            hz = _decimal(args[0], 6)
            if not Decimal("0.5") <= hz <= Decimal(200):
                raise _Refused(4, f"rate {args[0]} out of range 0.5..200")
            presc, top = timer_for_rate(float(hz))
            rate = F_CPU / (presc * (top + 1))
            ticks = round(s.width_us * F_CPU / presc / 1e6)
            if ticks * presc * 1e6 / F_CPU > 1e6 / rate / 2:
                raise _Refused(4, f"width {_num(s.width_us)} us exceeds half the new period")
            self._retime(presc, top, ticks)
            return f"OK RATE {s.rate:.6f}"
        if word == "WIDTH":
            arity(1)
            if not args[0].isdigit():
                raise _Refused(3, f"width {args[0]!r} is not an integer")
            us = int(args[0])
            if not 10 <= us <= s.period_us / 2:
                raise _Refused(4, f"width {us} out of range 10..{int(s.period_us / 2)}")
            s.width_ticks = max(1, round(us * F_CPU / s.presc / 1e6))
            return f"OK WIDTH {_num(s.width_us)}"
        if word == "POLARITY":
            arity(1)
            if args[0].upper() not in ("HIGH", "LOW"):
                raise _Refused(3, f"polarity {args[0]!r}, expected HIGH or LOW")
            s.polarity = args[0].upper()
            return f"OK POLARITY {s.polarity}"
        if word == "START":
            arity(0)
            if not s.running:
                s.running, s.burst_left = True, 0
                s.next_pulse_dev_us = self.device_us()
            return "OK START"
        if word == "STOP":
            arity(0)
            s.running, s.burst_left = False, 0
            return "OK STOP"
        if word == "BURST":
            arity(1)
            if not args[0].isdigit():
                raise _Refused(3, f"burst {args[0]!r} is not an integer")
            n = int(args[0])
            if not 1 <= n <= 2**32 - 1:
                raise _Refused(4, f"burst {n} out of range 1..4294967295")
            if s.running:
                raise _Refused(5, "burst while running")
            s.running, s.burst_left = True, n
            s.next_pulse_dev_us = self.device_us()
            return f"OK BURST {n}"
        if word == "STAMPS":
            if len(args) == 1 and args[0].upper() in ("ON", "OFF"):
                s.stamps = 1 if args[0].upper() == "ON" else 0
                return f"OK STAMPS {args[0].upper()}"
            if len(args) == 2 and args[0].upper() == "EVERY":
                if not args[1].isdigit():
                    raise _Refused(3, f"stamps every {args[1]!r} is not an integer")
                n = int(args[1])
                if not 1 <= n <= 65535:
                    raise _Refused(4, f"stamps every {n} out of range 1..65535")
                s.stamps = n
                return f"OK STAMPS EVERY {n}"
            raise _Refused(3, "STAMPS ON, STAMPS OFF or STAMPS EVERY <n>")
        if word == "RESET":
            arity(0)
            s.count = 0
            return "OK RESET"
        raise _Refused(1, f"unknown command {tokens[0][:16]}")

    def _retime(self, presc: int, top: int, ticks: int) -> None:
        """A new period takes effect from the last pulse on (as the firmware's reload does)."""
        s = self.state
        if s.running:
            last = s.next_pulse_dev_us - s.period_us
            s.presc, s.top, s.width_ticks = presc, top, ticks
            s.next_pulse_dev_us = max(last + s.period_us, self.device_us())
        else:
            s.presc, s.top, s.width_ticks = presc, top, ticks


def _decimal(text: str, digits: int) -> Decimal:
    try:
        value = Decimal(text)
    except InvalidOperation:
        raise _Refused(3, f"{text!r} is not a decimal number") from None
    exponent = value.as_tuple().exponent
    if not value.is_finite() or not isinstance(exponent, int) or -exponent > digits:
        raise _Refused(3, f"{text!r}: at most {digits} fraction digits")
    if text.lstrip("+-").lower().startswith(("inf", "nan")) or "e" in text.lower():
        raise _Refused(3, f"{text!r} is not a plain decimal")
    return value


def _num(x: float) -> str:
    """A width as the firmware prints it (PROTOCOL.md): one decimal (500.0, 500.5)."""
    return f"{x:.1f}"

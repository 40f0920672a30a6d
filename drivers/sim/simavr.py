"""The real trigger firmware, compiled, running in simavr with no board.

Why: the Python fakes speak the protocol as we understood it; the compiled
firmware is what a board actually runs. The harness (``trigger_sim``, built
from firmware/arduino_trigger/sim) runs that ELF, bridges its UART to a
pseudo-terminal, which the host driver opens with pyserial exactly as it
opens /dev/ttyACM0, and logs every change of the trigger pins D9/D10 with the
simulated clock cycle, so timing is checked to the cycle (62.5 ns).

Standard library only: the ``rigsync`` CLI imports this to start the harness
and print its port, on machines with nothing else installed.
"""

from __future__ import annotations

import fcntl
import logging
import os
import selectors
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import IO, NamedTuple, Self

log = logging.getLogger(__name__)

HARNESS_ENV = "RIGSYNC_TRIGGER_SIM"
FIRMWARE_ENV = "RIGSYNC_TRIGGER_ELF"
BUILD_COMMAND = "make -C firmware/arduino_trigger"
F_CPU_HZ = 16_000_000
"""The simulated ATmega328P's clock: one cycle is 62.5 ns."""

PIN_D9 = 9
PIN_D10 = 10


class SimulatorError(RuntimeError):
    """The simulation harness could not start or failed while running."""


class SimulatorNotBuilt(SimulatorError, FileNotFoundError):
    """The harness or the firmware ELF is not there; the message says what to run."""


class PinEdge(NamedTuple):
    """One change of a trigger pin: the simulated cycle, the Arduino pin (9 or 10), the level."""

    cycle: int
    pin: int
    level: int


def firmware_dir() -> Path:
    """firmware/arduino_trigger of the source checkout this package runs from.

    The package is installed editable from the repository, so the firmware
    sits beside the Python sources; an installed wheel has no firmware.
    """
    here = Path(__file__).resolve()
    candidate = here.parents[2] / "firmware" / "arduino_trigger"
    if not (candidate / "Makefile").is_file():
        raise SimulatorNotBuilt(
            f"no firmware sources at {candidate} (expected a rigsync source checkout with "
            f"firmware/arduino_trigger/Makefile); set {HARNESS_ENV} and {FIRMWARE_ENV} instead"
        )
    return candidate


def _locate(env: str, name: str, *, executable: bool) -> Path:
    value = os.environ.get(env)
    if value:
        path = Path(value)
        if not path.is_file():
            raise SimulatorNotBuilt(f"{env}={value}: no such file")
        if executable and not os.access(path, os.X_OK):
            raise SimulatorNotBuilt(f"{env}={value}: not executable")
        return path
    path = firmware_dir() / "build" / name
    if not path.is_file():
        raise SimulatorNotBuilt(
            f"{path} is missing: run `{BUILD_COMMAND}` (needs gcc-avr, avr-libc, "
            f"arduino-core-avr, libsimavr-dev, libelf-dev) or set {env}"
        )
    return path


def find_harness() -> Path:
    """The built ``trigger_sim`` ($RIGSYNC_TRIGGER_SIM, else the checkout's build folder)."""
    return _locate(HARNESS_ENV, "trigger_sim", executable=True)


def find_firmware() -> Path:
    """The built firmware ELF ($RIGSYNC_TRIGGER_ELF, else the checkout's build folder)."""
    return _locate(FIRMWARE_ENV, "arduino_trigger.elf", executable=False)


def build_firmware(directory: Path | None = None, *, timeout: float = 600.0) -> None:
    """Run ``make -C firmware/arduino_trigger`` (the ELF, the .hex and the harness).

    Make decides what is out of date, so calling this when all is built costs
    little. Builds take turns (a lock file in the temporary folder): the
    firmware's and the harness's Makefiles share a build folder, and two
    processes building at once, as parallel test workers do, would each
    write the other's half-built objects. Raises :class:`SimulatorError`
    with make's output when it fails.
    """
    target = directory if directory is not None else firmware_dir()
    lock_path = Path(tempfile.gettempdir()) / "rigsync-firmware-build.lock"
    try:
        with open(lock_path, "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            done = subprocess.run(
                ["make", "-C", str(target)],
                capture_output=True,
                text=True,
                timeout=timeout,
                check=False,
            )
    except FileNotFoundError as exc:
        raise SimulatorError("`make` is not installed (needed to build the firmware)") from exc
    except subprocess.TimeoutExpired as exc:
        raise SimulatorError(f"make -C {target} took longer than {timeout:g}s") from exc
    if done.returncode != 0:
        raise SimulatorError(
            f"make -C {target} failed with exit code {done.returncode}:\n"
            f"{done.stdout[-2000:]}{done.stderr[-4000:]}"
        )
    log.debug("built %s:\n%s", target, done.stdout)


def parse_edges(text: str) -> list[PinEdge]:
    """Parse a pins log (``<cycle> <pin> <level>`` lines).

    A last line without its newline is still being written and is left out.
    """
    edges: list[PinEdge] = []
    lines = text.split("\n")
    for number, line in enumerate(lines[:-1], start=1):
        if not line.strip():
            continue
        parts = line.split()
        try:
            cycle, pin, level = (int(p) for p in parts)
        except ValueError:
            raise SimulatorError(
                f"pins log line {number}: {line!r}, expected '<cycle> <pin> <level>'"
            ) from None
        if pin not in (PIN_D9, PIN_D10) or level not in (0, 1):
            raise SimulatorError(
                f"pins log line {number}: {line!r}, expected pin 9 or 10 and level 0 or 1"
            )
        edges.append(PinEdge(cycle, pin, level))
    return edges


class SimAvrTrigger:
    """The trigger firmware in simavr, as a context manager giving its serial port.

    ``with SimAvrTrigger(find_firmware(), pins_log=p) as sim:`` then open
    ``sim.port`` at 115200 baud. ``throttle=False`` runs the MCU as fast as
    the host allows (serial included), for tests where only cycle counts
    matter; by default simulated time follows the wall clock.
    """

    def __init__(
        self,
        elf: Path,
        harness: Path | None = None,
        *,
        pins_log: Path | None = None,
        link: Path | None = None,
        throttle: bool = True,
        cycles: int | None = None,
        start_timeout: float = 10.0,
    ) -> None:
        if cycles is not None and cycles <= 0:
            raise ValueError(f"cycles={cycles}: expected a positive number of cycles")
        self.elf = Path(elf)
        self.harness = Path(harness) if harness is not None else find_harness()
        self.pins_log = Path(pins_log) if pins_log is not None else None
        self.link = Path(link) if link is not None else None
        self.throttle = throttle
        self.cycles = cycles
        self.start_timeout = start_timeout
        self._proc: subprocess.Popen[str] | None = None
        self._stderr: IO[str] | None = None
        self._port: str | None = None

    # -- lifecycle ---------------------------------------------------------------

    def command(self) -> list[str]:
        """The harness command line this instance runs."""
        cmd = [str(self.harness), str(self.elf)]
        if self.pins_log is not None:
            cmd += ["--pins", str(self.pins_log)]
        if self.link is not None:
            cmd += ["--link", str(self.link)]
        if not self.throttle:
            cmd.append("--no-throttle")
        if self.cycles is not None:
            cmd += ["--cycles", str(self.cycles)]
        return cmd

    def start(self) -> Self:
        """Start the harness and wait (up to ``start_timeout``) for its pty."""
        if self._proc is not None:
            raise SimulatorError(f"{self.elf}: simulation already started")
        # Closed in stop(): it lives as long as the harness does.
        self._stderr = tempfile.TemporaryFile(mode="w+", prefix="trigger_sim-", suffix=".log")  # noqa: SIM115
        try:
            self._proc = subprocess.Popen(
                self.command(),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=self._stderr,
                text=True,
            )
        except OSError as exc:
            self._stderr.close()
            self._stderr = None
            raise SimulatorError(f"cannot run the harness {self.harness}: {exc}") from exc
        try:
            self._port = self._await_pty()
        except BaseException:
            self.stop()
            raise
        log.info("firmware %s in simavr on %s (pid %d)", self.elf, self._port, self._proc.pid)
        return self

    def _await_pty(self) -> str:
        assert self._proc is not None and self._proc.stdout is not None
        deadline = time.monotonic() + self.start_timeout
        buffer = ""
        with selectors.DefaultSelector() as selector:
            selector.register(self._proc.stdout, selectors.EVENT_READ)
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SimulatorError(
                        f"harness {self.harness} printed no PTY line within "
                        f"{self.start_timeout:g}s{self._stderr_tail()}"
                    )
                if not selector.select(timeout=left):
                    continue
                chunk = os.read(self._proc.stdout.fileno(), 4096).decode(errors="replace")
                if not chunk:
                    code = self._proc.wait(timeout=5)
                    raise SimulatorError(
                        f"harness {self.harness} exited with code {code} before its pty was "
                        f"ready (firmware {self.elf}){self._stderr_tail()}"
                    )
                buffer += chunk
                while "\n" in buffer:
                    line, buffer = buffer.split("\n", 1)
                    if line.startswith("PTY "):
                        return line[4:].strip()
                    log.debug("trigger_sim: %s", line)

    def _stderr_tail(self) -> str:
        if self._stderr is None:
            return ""
        self._stderr.flush()
        self._stderr.seek(0)
        text = self._stderr.read()[-2000:].strip()
        return f"; its stderr: {text}" if text else ""

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM the harness, wait up to ``timeout``, SIGKILL if it hangs.

        Returns its exit code (0 for a clean stop), None if it never started.
        """
        proc = self._proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                log.warning("harness pid %d ignored SIGTERM for %gs; killing it", proc.pid, timeout)
                proc.kill()
                proc.wait(timeout=timeout)
        if proc.stdout is not None:
            proc.stdout.close()
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None
        return proc.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the harness to end by itself (``cycles`` reached); its exit code."""
        if self._proc is None:
            raise SimulatorError(f"{self.elf}: simulation not started")
        return self._proc.wait(timeout=timeout)

    @property
    def returncode(self) -> int | None:
        """The harness's exit code once it has ended, else None."""
        return None if self._proc is None else self._proc.poll()

    @property
    def stderr_text(self) -> str:
        """What the harness wrote to stderr so far (simavr's messages, errors)."""
        return self._stderr_tail().removeprefix("; its stderr: ")

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    # -- what it gives -----------------------------------------------------------

    @property
    def port(self) -> str:
        """The pty's slave path, to open at 115200 baud."""
        if self._port is None:
            raise SimulatorError(f"{self.elf}: simulation not started, no port yet")
        return self._port

    def edges(self) -> list[PinEdge]:
        """Every change of D9 and D10 logged so far, in order."""
        if self.pins_log is None:
            raise SimulatorError(f"{self.elf}: started without pins_log, so no edges are logged")
        try:
            text = self.pins_log.read_text()
        except FileNotFoundError:
            return []
        return parse_edges(text)

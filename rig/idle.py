"""A rig's costly checks, run in a child process that gets only idle CPU.

Why. The rectification check (SIFT on both full views, 0.3-0.6 s of CPU
every 10 s) ran on a thread at the lowest priority, but OpenCV spreads SIFT
over its own pool threads, which run at normal priority, and the check's
Python parts hold the GIL the rig's workers need. The pairs matched while a
check ran took twice as long: on the sim rig, processing p99 54-64 ms
against a median of 25 ms, and trigger to scans p99 77-92 ms, against
56 ms with the check off (benchmarks/pipeline.py, rig runs). In a process
of its own under ``SCHED_IDLE`` (nice 19 where that policy is refused), with
every thread it starts inheriting the policy, the check shares no GIL and
runs only on cores the rig leaves idle.

The child is ``python -m rigsync.rig.idle``, not a ``multiprocessing``
process: those re-run the parent's main script, which in a user's own
program without a ``__main__`` guard would start its rig (and open its
cameras) a second time. Calls are pickled over its stdin and stdout, one at
a time; one child serves every rig of the process, started at the first
call and again after it ended. A caller waits in short steps so that it can
give up when its rig stops (:class:`Gone`; the child, busy with a call no
one awaits, is ended); a check the machine has no idle time for comes late.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import pickle
import select
import subprocess
import sys
import threading
from collections.abc import Callable
from typing import IO, Any, TypeVar

T = TypeVar("T")


class Gone(Exception):
    """The caller stopped waiting (its rig is stopping): no answer."""


class IdleProcess:
    """The idle child and the one call it runs at a time."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._child: subprocess.Popen[bytes] | None = None
        self.started = 0  # children started (one that ended is replaced)

    def _start(self) -> subprocess.Popen[bytes]:
        if self._child is None or self._child.poll() is not None:
            # the parent's import path, so the child finds what the parent found
            path = os.pathsep.join(p for p in sys.path if p)
            self._child = subprocess.Popen(
                [sys.executable, "-m", "rigsync.rig.idle"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                close_fds=True,
                env={**os.environ, "PYTHONPATH": path},
            )
            self.started += 1
        return self._child

    def run(
        self, fn: Callable[..., T], *args: Any, stop: threading.Event, step_s: float = 0.2
    ) -> T:
        """``fn(*args)`` in the idle child (a module-level function and
        picklable arguments); raises what ``fn`` raised, and :class:`Gone`
        once ``stop`` is set."""
        while not self._lock.acquire(timeout=step_s):
            if stop.is_set():
                raise Gone
        try:
            child = self._start()
            assert child.stdin is not None and child.stdout is not None
            try:
                pickle.dump((fn, args), child.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                child.stdin.flush()
                while not select.select([child.stdout], [], [], step_s)[0]:
                    if stop.is_set():
                        self._end(child)
                        raise Gone
                ok, value = pickle.load(child.stdout)
            except Gone:
                raise
            except Exception as exc:  # it died, or its answer did not unpickle
                self._end(child)
                raise RuntimeError(
                    f"the idle process failed ({exc!r}); the next call starts another"
                ) from exc
        finally:
            self._lock.release()
        if not ok:
            raise value
        return value

    def _end(self, child: subprocess.Popen[bytes]) -> None:
        child.kill()
        child.wait()
        for pipe in (child.stdin, child.stdout):
            if pipe is not None:
                with contextlib.suppress(OSError):
                    pipe.close()
        if self._child is child:
            self._child = None

    def close(self) -> None:
        """End the child (the process is exiting)."""
        with self._lock:
            if self._child is not None:
                self._end(self._child)


#: the process's one idle child
IDLE = IdleProcess()
atexit.register(IDLE.close)


def _serve(requests: IO[bytes], answers: IO[bytes]) -> None:
    """The child: answer each pickled ``(fn, args)`` with ``(True, result)``
    or ``(False, exception)`` until the parent closes its end."""
    while True:
        try:
            fn, args = pickle.load(requests)
        except EOFError:
            return
        try:
            answer: tuple[bool, Any] = (True, fn(*args))
        except Exception as exc:
            answer = (False, exc)
        try:
            data = pickle.dumps(answer, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:
            data = pickle.dumps((False, RuntimeError(f"unpicklable answer: {exc!r}")))
        answers.write(data)
        answers.flush()


def _idle_only() -> None:
    """Idle CPU only, for this process and every thread it starts later."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):  # not Linux, or refused
        os.nice(19)


if __name__ == "__main__":
    _idle_only()
    answers = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # what a library prints goes to stderr, not into the answers
    _serve(sys.stdin.buffer, answers)

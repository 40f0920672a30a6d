"""The idle child: calls answered from another process that runs on idle CPU
only, errors passed back, and a caller that stops waiting or a child that
dies leaves the next call working."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator

import pytest
from rigsync.rig.idle import Gone, IdleProcess


@pytest.fixture
def idle() -> Iterator[IdleProcess]:
    proc = IdleProcess()
    yield proc
    proc.close()


NEVER = threading.Event()


def test_a_call_runs_in_another_process_on_idle_cpu(idle: IdleProcess) -> None:
    assert idle.run(os.getpid, stop=NEVER) != os.getpid()
    if hasattr(os, "SCHED_IDLE"):
        assert idle.run(os.sched_getscheduler, 0, stop=NEVER) == os.SCHED_IDLE
    else:
        assert idle.run(os.getpriority, os.PRIO_PROCESS, 0, stop=NEVER) == 19
    assert idle.started == 1  # one child for both calls


def test_what_the_call_raises_reaches_the_caller(idle: IdleProcess) -> None:
    with pytest.raises(ValueError, match="invalid literal"):
        idle.run(int, "x", stop=NEVER)
    assert idle.run(int, "7", stop=NEVER) == 7


def test_printing_does_not_garble_the_answers(idle: IdleProcess) -> None:
    assert idle.run(print, "a line on the child's stdout", stop=NEVER) is None
    assert idle.run(sum, [1, 2, 3], stop=NEVER) == 6


def test_a_caller_that_stops_waiting_gets_gone_and_the_next_call_an_answer(
    idle: IdleProcess,
) -> None:
    stop = threading.Event()
    timer = threading.Timer(0.5, stop.set)
    timer.start()
    t0 = time.monotonic()
    with pytest.raises(Gone):
        idle.run(time.sleep, 60, stop=stop)
    assert time.monotonic() - t0 < 30  # it did not wait for the sleep
    assert idle.run(sum, [2, 3], stop=NEVER) == 5
    assert idle.started == 2  # the busy child was ended, another started


def test_a_child_that_dies_is_replaced(idle: IdleProcess) -> None:
    with pytest.raises(RuntimeError, match="idle process failed"):
        idle.run(os._exit, 3, stop=NEVER)
    assert idle.run(sum, [4], stop=NEVER) == 4
    assert idle.started == 2

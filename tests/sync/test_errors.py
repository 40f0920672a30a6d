"""ThreadErrors: counts per stage, the last error with its time, and a
backoff that grows only while the same error repeats."""

from __future__ import annotations

import itertools
import logging
import time
from datetime import datetime

from rigsync.sync.errors import ThreadErrors


def raise_and_record(errors: ThreadErrors, stage: str, exc: Exception) -> float:
    try:
        raise exc
    except Exception as caught:
        return errors.record(stage, caught)


def test_counts_per_stage_and_the_last_error_with_its_time(caplog) -> None:
    errors = ThreadErrors("uav")
    before = time.time()
    with caplog.at_level(logging.ERROR, logger="rigsync.sync.errors"):
        raise_and_record(errors, "publish", ValueError("bad result"))
        raise_and_record(errors, "publish", KeyError("k"))
        raise_and_record(errors, "capture-left", OSError("usb"))
    assert errors.counts == {"publish": 2, "capture-left": 1}
    assert errors.total == 3
    last = errors.last
    assert (last.stage, last.type, last.error) == ("capture-left", "OSError", "usb")
    assert before <= last.at <= time.time()
    assert errors.last_in("publish").type == "KeyError"
    d = errors.as_dict()
    assert d["counts"] == {"publish": 2, "capture-left": 1} and d["total"] == 3
    assert d["last"]["stage"] == "capture-left"
    assert abs(datetime.fromisoformat(d["last"]["at"]).timestamp() - last.at) < 0.001
    assert 0.0 <= d["last"]["age_s"] < 5.0
    # logged with the rig and the stage, and the traceback
    first = caplog.records[0]
    assert first.getMessage() == "rig uav: publish failed" and first.exc_info is not None


def test_the_age_grows() -> None:
    errors = ThreadErrors("r")
    raise_and_record(errors, "pair", RuntimeError("x"))
    at = errors.last.at_monotonic
    assert errors.last.as_dict(now_monotonic=at + 7.5)["age_s"] == 7.5


def test_backoff_grows_while_the_same_error_repeats_and_resets() -> None:
    errors = ThreadErrors("r")
    delays = [raise_and_record(errors, "pair", RuntimeError("same")) for _ in range(10)]
    assert delays[0] == 0.0  # a new error: try again at once
    assert delays[1] == ThreadErrors.FIRST_BACKOFF_S
    growth = itertools.pairwise(delays[1:])
    assert all(b == min(2 * a, ThreadErrors.MAX_BACKOFF_S) for a, b in growth)
    assert delays[-1] == ThreadErrors.MAX_BACKOFF_S
    assert errors.repeats("pair") == 10
    # a different error is new
    assert raise_and_record(errors, "pair", RuntimeError("other")) == 0.0
    raise_and_record(errors, "pair", RuntimeError("other"))
    # success in between: the next one is new too
    errors.ok("pair")
    assert errors.repeats("pair") == 0
    assert raise_and_record(errors, "pair", RuntimeError("other")) == 0.0
    # stages back off independently
    assert raise_and_record(errors, "gain", RuntimeError("same")) == 0.0


def test_repeats_are_logged_sparsely(caplog) -> None:
    errors = ThreadErrors("r")
    with caplog.at_level(logging.ERROR, logger="rigsync.sync.errors"):
        for _ in range(16):
            raise_and_record(errors, "trigger", RuntimeError("same"))
    # the 1st, then the 2nd, 4th, 8th and 16th in a row
    assert len(caplog.records) == 5
    assert "16 times in a row" in caplog.records[-1].getMessage()

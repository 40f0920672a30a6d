"""``rigsync trigger`` against the Python fake board on a pty."""

from __future__ import annotations

import itertools
import json

import pytest
from rigsync.cli.main import app
from rigsync.drivers.sim.trigger_board import FakeTriggerBoard
from typer.testing import CliRunner

runner = CliRunner()


@pytest.fixture
def board():
    b = FakeTriggerBoard(banner=False).start()
    yield b
    b.stop()


def trig(port: str, *args: str):
    return runner.invoke(app, ["trigger", "--port", port, "--ready-timeout", "0.1", *args])


def test_id_prints_what_the_board_is(board) -> None:
    res = trig(board.port, "id")
    assert res.exit_code == 0, res.output
    assert (
        res.output == f"{board.port}: rigsync-trigger 1.0.0 proto=1 mcu=atmega328p f_cpu=16000000\n"
    )


def test_start_status_stop(board) -> None:
    res = trig(board.port, "start", "--rate", "30", "--width", "800")
    assert res.exit_code == 0, res.output
    assert res.output == f"{board.port}: started at 30.0012 Hz, width 800 us\n"
    res = trig(board.port, "--json", "status")
    doc = json.loads(res.output)
    assert (doc["running"], doc["rate_hz"], doc["width_us"]) == (True, 30.0012, 800)
    assert trig(board.port, "stop").output == f"{board.port}: stopped\n"
    assert json.loads(trig(board.port, "--json", "status").output)["running"] is False
    assert board.state.running is False


def test_stamps_prints_count_stamps_and_stops_a_trigger_it_started(board) -> None:
    res = trig(board.port, "stamps", "--count", "3", "--rate", "50")
    assert res.exit_code == 0, res.output
    rows = [list(map(int, row.split())) for row in res.output.splitlines()]
    assert [r[0] for r in rows] == [0, 1, 2]
    assert [b[1] - a[1] for a, b in itertools.pairwise(rows)] == [20000, 20000]
    assert all(r[3] <= r[2] for r in rows)  # the model's host time is never after arrival
    assert board.state.running is False
    res = trig(board.port, "--json", "stamps", "-n", "2")
    docs = [json.loads(x) for x in res.output.splitlines()]
    assert [set(d) for d in docs] == [{"seq", "t_us", "arrival_ns", "host_ns"}] * 2


def test_a_refused_value_is_one_line_with_the_code(board) -> None:
    res = trig(board.port, "start", "--rate", "500")
    assert res.exit_code == 2
    assert res.output == (
        f"error: {board.port}: 'RATE 500' refused: value out of range: "
        "rate 500 out of range 0.5..200 (code 4)\n"
    )


def test_a_missing_port_is_named(tmp_path) -> None:
    missing = tmp_path / "ttyACM7"
    res = trig(str(missing), "status")
    assert res.exit_code == 2
    assert res.output == (
        f"error: {missing}: no such serial port: nothing at {missing} (is it plugged in?)\n"
    )


@pytest.mark.slow
def test_a_device_that_is_not_a_trigger_is_named() -> None:
    with FakeTriggerBoard(impostor="Marlin 2.0 echo:start") as other:
        res = trig(other.port, "id")
    assert res.exit_code == 2
    assert res.output.startswith(f"error: {other.port} is not a rigsync trigger: it said ")
    assert "Marlin 2.0" in res.output and len(res.output.splitlines()) == 1

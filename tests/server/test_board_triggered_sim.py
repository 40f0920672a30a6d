"""A sim rig timed by a trigger board over a serial port: the Python fake of
the board (the same protocol as the firmware, on a pseudo-terminal, through
real pyserial). Its reported pulses expose the simulated cameras, so the
trigger number burnt into each image is the board's own pulse sequence
number; the rig pairs them through the service with no mixed triggers, and
``/rigs/{rig}/health`` shows the board's fitted clock."""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from rigsync.drivers.sim import code
from rigsync.drivers.sim.trigger_board import FakeTriggerBoard
from rigsync.rig.config import ConfigFile, rig_model
from rigsync.server.app import create_app

from tests.waiting import wait_until

PPM = 400.0  # the fake board's crystal error: large enough to see in a few seconds


@pytest.fixture
def board() -> Iterator[FakeTriggerBoard]:
    b = FakeTriggerBoard(banner=False, ppm=PPM).start()
    try:
        yield b
    finally:
        b.stop()


def served_codes(client: TestClient, base: str) -> tuple[int, int]:
    resp = client.get(f"{base}/images/pair/latest")
    assert resp.status_code == 200, resp.text
    img = cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_UNCHANGED)
    return code.decode(img[:, :752]), code.decode(img[:, 752:])


@pytest.mark.parametrize("sync", ["trigger", "frame_counter"])
def test_board_pulses_expose_the_sim_cameras_and_pair_through_the_service(
    board: FakeTriggerBoard, sync: str
) -> None:
    rig = rig_model("sim")(
        name=f"board-{sync.replace('_', '-')}",
        kind="sim",
        # no banner comes from this board: ask ID? after 0.3 s
        trigger={
            "port": board.port,
            "rate_hz": 20.0,
            "width_us": 500.0,
            "polarity": "low",
            "ready_timeout_s": 0.3,
            "latency_floor_us": 250.0,
        },
        sim={"sync": sync},
    )
    base = f"/rigs/{rig.name}"
    with TestClient(create_app(ConfigFile(rigs=[rig]))) as client:
        wait_until(lambda: client.get(base).json()["state"] == "running", 60, "the rig running")
        # the board was configured and started by the rig, not by the test
        assert board.state.running and board.state.rate == 20.0
        assert board.state.polarity == "LOW" and board.state.width_us == 500.0
        first = wait_until(
            lambda: client.get(f"{base}/scans/latest").status_code == 200, 60, "a pair"
        )
        assert first
        seen = []
        for _ in range(5):
            left, right = served_codes(client, base)
            assert left == right, (left, right)
            seen.append(left)
        fired = board.state.count
        # numbers the board itself gave its pulses, the newest of them (20 Hz, sub-second lag)
        assert seen == sorted(seen) and fired - 40 < max(seen) < fired, (seen, fired)
        wait_until(
            lambda: (
                (client.get(f"{base}/health").json()["trigger_clock"] or {}).get("samples", 0) >= 60
            ),
            60,
            "three seconds of stamps in the clock fit",
        )
        health = client.get(f"{base}/health").json()
        clock = health["trigger_clock"]
        assert clock["resets"] == 0
        assert abs(clock["drift_ppm"] - PPM) < 150, clock  # the board's crystal, seen by the host
        assert 0.0 <= clock["residual_s"] < 0.05, clock
        assert clock["latency_floor_s"] == pytest.approx(250e-6)  # the config's, taken off
        trig = health["devices"]["trigger"]
        assert trig["name"] == board.port and trig["state"] == "ok"
        assert trig["counters"]["pulses"] > 0 and trig["counters"]["bad_lines"] == 0
        metrics = client.get("/metrics").text
        assert f'rigsync_trigger_clock_drift_ppm{{rig="{rig.name}"}}' in metrics
    assert not board.state.running  # stopping the service stopped the board's pulses

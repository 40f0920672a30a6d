"""End to end on the real firmware: a sim rig whose trigger is the compiled
trigger firmware running in simavr, reached over its pty by the Arduino
driver with real pyserial (``trigger: {port: <pty>}``). Every pulse the
firmware reports exposes the simulated cameras once, with the firmware's
own sequence number burnt into both images, so a pair served over HTTP
shows in both halves the number of one pulse the firmware fired, and the
pins log says that pulse really happened on D9 and D10.

Throttled: simulated time follows the wall clock, so the 115200-baud stamps
and the board's microsecond clock meet the host's as a board's would.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from rigsync.drivers.sim import code
from rigsync.drivers.sim.simavr import SimAvrTrigger
from rigsync.rig.config import ConfigFile, rig_model
from rigsync.server.app import create_app

from tests.hil.test_driver import wait_for_banner
from tests.waiting import wait_until


@pytest.fixture
def board(harness: Path, firmware_elf: Path, tmp_path: Path) -> Iterator[SimAvrTrigger]:
    with SimAvrTrigger(firmware_elf, harness, pins_log=tmp_path / "pins.log") as running:
        wait_for_banner(running.port)
        yield running
        assert running.returncode is None, f"harness died: {running.stderr_text}"


def test_a_sim_rig_triggered_by_the_simulated_firmware_serves_true_pairs(
    board: SimAvrTrigger,
) -> None:
    rig = rig_model("sim")(
        name="avr",
        kind="sim",
        trigger={"port": board.port, "rate_hz": 20.0, "width_us": 500.0, "ready_timeout_s": 0.3},
    )
    seen: list[int] = []
    with TestClient(create_app(ConfigFile(rigs=[rig]))) as client:
        wait_until(lambda: client.get("/rigs/avr").json()["state"] == "running", 60, "running")
        wait_until(lambda: client.get("/rigs/avr/scans/latest").status_code == 200, 60, "a pair")
        for _ in range(8):
            resp = client.get("/rigs/avr/images/pair/latest")
            img = cv2.imdecode(np.frombuffer(resp.content, np.uint8), cv2.IMREAD_UNCHANGED)
            left, right = code.decode(img[:, :752]), code.decode(img[:, 752:])
            assert left == right, f"a mixed pair: left {left}, right {right}"
            seen.append(left)

        def settled() -> tuple[dict, dict] | None:
            # a first pair and eight quick reads say nothing of how many pairs have come
            detail = client.get("/rigs/avr").json()
            health = client.get("/rigs/avr/health").json()
            pairs = detail["health"]["pairing"]["pairs"]
            samples = (health["trigger_clock"] or {}).get("samples", 0)
            return (health, detail) if pairs >= 5 and samples > 5 else None

        health, detail = wait_until(settled, 60, "five pairs and six clock samples")
    assert detail["health"]["pairing"]["pairs"] >= 5
    trig = health["devices"]["trigger"]
    assert trig["counters"]["bad_lines"] == 0 and trig["counters"]["stamp_gaps"] == 0, trig
    assert health["trigger_clock"]["samples"] > 5
    # the firmware really fired those pulses: rising edges on D9, each with D10 in the same cycle
    rises = {
        pin: [e.cycle for e in board.edges() if e.pin == pin and e.level == 1] for pin in (9, 10)
    }
    assert rises[9] == rises[10] and len(rises[9]) > max(seen), (len(rises[9]), seen)
    periods = {b - a for a, b in zip(rises[9], rises[9][1:], strict=False)}
    assert periods == {800_000}, periods  # 20 Hz to the crystal's cycle

"""The zenoh sink in this process: two sessions on loopback, one publishing
results as a rig hands them over, one subscribing as another machine would."""

from __future__ import annotations

import dataclasses
import itertools
import threading
from collections.abc import Iterator
from typing import Any

import pytest
from rigsync.rig.ros2 import typestore
from rigsync.rig.zenoh_link import open_session
from rigsync.rig.zenoh_sink import ZenohSink, parse_options

from tests.conftest import free_port
from tests.rig.test_wire import _result
from tests.waiting import wait_until


@pytest.fixture
def link() -> Iterator[tuple[Any, Any]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    here = open_session(listen=[endpoint])
    there = open_session(connect=[endpoint])
    try:
        yield here, there
    finally:
        there.close()
        here.close()


class Received:
    def __init__(self) -> None:
        self.keys: list[str] = []
        self.payloads: list[bytes] = []
        self.lock = threading.Lock()

    def __call__(self, sample: Any) -> None:
        with self.lock:
            self.keys.append(str(sample.key_expr))
            self.payloads.append(sample.payload.to_bytes())


def _pairs(n: int, hz: float) -> Iterator[Any]:
    base = _result()
    for i in range(n):
        stamp = base.stamp_ns + int(i * 1e9 / hz)
        yield dataclasses.replace(base, seq=i, stamp_ns=stamp)


def test_a_rate_limit_keeps_evenly_spaced_pairs_and_unread_topics_cost_nothing(
    link: tuple[Any, Any],
) -> None:
    here, there = link
    options = parse_options({"rate_hz": {"scan/horizontal": 2.5}})
    sink = ZenohSink("front", options, session=here)
    got = Received()
    sub = there.declare_subscriber("rigsync/front/scan/**", got)
    try:
        wait_until(
            lambda: sink._publisher("scan/horizontal").matching_status.matching, 30, "a match"
        )
        for result in _pairs(20, 10.0):  # two seconds of a 10 Hz rig
            sink.write(result)
        wait_until(lambda: got.keys.count("rigsync/front/scan/vertical") == 20, 30, "20 scans")
    finally:
        sub.undeclare()
    horizontal = [
        typestore().deserialize_cdr(p, "sensor_msgs/msg/LaserScan")
        for k, p in zip(got.keys, got.payloads, strict=True)
        if k.endswith("horizontal")
    ]
    # 2.5 Hz of 10 Hz: every fourth pair, 0.4 s apart by their trigger stamps
    stamps = [s.header.stamp.sec * 10**9 + s.header.stamp.nanosec for s in horizontal]
    assert len(stamps) == 5, stamps
    assert {b - a for a, b in itertools.pairwise(stamps)} == {400_000_000}
    books = sink.books()["published"]
    assert books["scan/vertical"] == 20 and books["scan/horizontal"] == 5
    # nobody subscribed to these: not one was encoded
    assert "depth/image_rect" not in books and "rigsync/result" not in books
    assert "left/image_raw" not in books
    sink.close()


def test_a_services_rig_with_a_zenoh_sink_publishes_beside_http(tmp_path: Any) -> None:
    from rigsync.rig.config import load_config
    from rigsync.rig.managed import ManagedRig

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "rigs.yaml"
    config.write_text(
        "rigs:\n  - kind: sim\n    name: sim\n    cameras: {width: 376, height: 240}\n"
        "    trigger: {port: 'sim://', rate_hz: 5.0}\n    sim: {supersample: 1}\n"
        f"    sinks: [{{kind: zenoh, listen: ['{endpoint}']}}]\n"
    )
    rig = ManagedRig(load_config(config).rigs[0], 0)
    there = open_session(connect=[endpoint])
    got = Received()
    sub = there.declare_subscriber("rigsync/sim/**", got)
    rig.start()
    try:
        wanted = {"rigsync/sim/scan/horizontal", "rigsync/sim/rigsync/health"}
        wait_until(lambda: wanted <= set(got.keys), 60, "a scan and a health message")
        assert rig.error is None and rig.state == "running"
    finally:
        rig.stop()
        rig.close()
        sub.undeclare()
        there.close()
    scan = got.payloads[got.keys.index("rigsync/sim/scan/horizontal")]
    message = typestore().deserialize_cdr(scan, "sensor_msgs/msg/LaserScan")
    assert message.header.frame_id == "sim_scan_horizontal"

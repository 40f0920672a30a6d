"""Sinks: every result reaches each sink in trigger order on a thread of its
own; a slow sink loses its oldest results, counted; a failing one is counted
and keeps getting results; neither touches the rig or another sink; close()
comes when the rig stops."""

from __future__ import annotations

import threading

import pytest
from fastapi.testclient import TestClient
from rigsync.rig import sinks as sinks_module
from rigsync.rig.config import ConfigError, ConfigFile, load_config, rig_model
from rigsync.rig.managed import ManagedRig
from rigsync.rig.sinks import SinkRunner, open_sinks, sink_kinds
from rigsync.server.app import create_app

from tests.rig.sink_fakes import MADE
from tests.waiting import wait_until

SimRig = rig_model("sim")


@pytest.fixture(autouse=True)
def fake_kinds(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sinks_module.BUILTIN, "collect", "tests.rig.sink_fakes:collect")
    monkeypatch.setitem(sinks_module.BUILTIN, "broken", "tests.rig.sink_fakes:broken")
    MADE.clear()


class Item:
    def __init__(self, seq: int) -> None:
        self.seq = seq


class Recorder:
    def __init__(self, fail_every: int = 0, gate: threading.Event | None = None) -> None:
        self.seqs: list[int] = []
        self.fail_every = fail_every
        self.gate = gate
        self.closed_on: str | None = None
        self.entered = threading.Event()

    def write(self, result: Item) -> None:
        self.entered.set()
        if self.gate is not None:
            self.gate.wait()
        self.seqs.append(result.seq)
        if self.fail_every and result.seq % self.fail_every == 0:
            raise ValueError(f"no {result.seq}")

    def close(self) -> None:
        self.closed_on = threading.current_thread().name


def test_a_runner_delivers_in_order_on_its_own_thread_and_closes_after_draining() -> None:
    sink = Recorder()
    runner = SinkRunner("r", "rec", "rec", sink, queue_size=1000)
    for seq in range(200):
        runner.offer("write", Item(seq))
    assert runner.close(timeout=30)
    assert sink.seqs == list(range(200))
    assert sink.closed_on == "r-sink-rec"
    status = runner.status()
    assert status["offered"] == status["written"] == 200
    assert status["dropped"] == status["errors"] == 0 and status["closed"]


def test_a_slow_sink_loses_its_oldest_results_counted_and_never_blocks_the_offer() -> None:
    gate = threading.Event()
    sink = Recorder(gate=gate)
    runner = SinkRunner("r", "slow", "slow", sink, queue_size=4)
    runner.offer("write", Item(0))
    wait_until(sink.entered.is_set, 30, "the sink busy with the first result")
    for seq in range(1, 50):  # returns at once although the sink is stuck
        runner.offer("write", Item(seq))
    status = runner.status()
    assert status["queued"] == 4 and status["dropped"] == 45 and status["written"] == 0
    gate.set()
    assert runner.close(timeout=30)
    assert sink.seqs == [0, 46, 47, 48, 49]  # the newest kept, in order
    assert runner.status()["written"] == 5


def test_a_sink_that_raises_is_counted_and_keeps_getting_results() -> None:
    sink = Recorder(fail_every=3)
    runner = SinkRunner("r", "flaky", "flaky", sink, queue_size=100)
    for seq in range(1, 31):
        runner.offer("write", Item(seq))
    runner.close(timeout=30)
    assert sink.seqs == list(range(1, 31))
    status = runner.status()
    assert status["errors"] == 10 and status["written"] == 20
    assert status["last_error"] == "write: ValueError: no 30"


def test_an_inline_sink_is_called_on_the_offering_thread_with_errors_counted() -> None:
    sink = Recorder(fail_every=2)
    runner = SinkRunner("r", "inline", "inline", sink, inline=True)
    for seq in (1, 2, 3):
        runner.offer("write", Item(seq))
    assert sink.seqs == [1, 2, 3]  # already there: no thread in between
    assert runner.status()["errors"] == 1


def test_a_sink_whose_factory_fails_is_listed_with_the_reason() -> None:
    (runner,) = open_sinks("r", [{"kind": "broken", "path": "/nowhere"}])
    status = runner.status()
    assert status["closed"] and status["errors"] == 1
    assert status["last_error"] == "cannot start: OSError: cannot open '/nowhere' for rig r"


def test_sink_options_reach_the_factory_without_rigsyncs_keys() -> None:
    (runner,) = open_sinks(
        "r", [{"kind": "collect", "key": "a", "name": "mine", "queue_size": 8, "path": "x.mcap"}]
    )
    assert runner.name == "mine" and runner.queue_size == 8
    assert MADE["a"].options == {"key": "a", "path": "x.mcap"}
    runner.close()
    two = open_sinks("r", [{"kind": "collect", "key": "b"}, {"kind": "collect", "key": "c"}])
    assert [r.name for r in two] == ["collect", "collect-2"]
    for r in two:
        r.close()


def test_a_config_naming_a_sink_kind_nobody_installed_is_refused(tmp_path) -> None:
    path = tmp_path / "rigs.yaml"
    path.write_text("rigs:\n  - name: a\n    kind: sim\n    sinks:\n      - kind: nosuch\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    (issue,) = err.value.issues
    text = issue.format(str(path))
    assert "rigs[0].sinks[0].kind" in text and "nosuch" in text
    assert "udp" in text and "collect" in text  # the kinds there are
    assert "udp" in sink_kinds()


@pytest.mark.slow
def test_a_rigs_sinks_get_every_result_in_order_and_a_failing_one_costs_nothing() -> None:
    """Three sinks on a running sim rig: a plain one, one that raises on every
    third result, one stuck in write. The first two get the same results, in
    trigger order, the stuck one loses its oldest; the rig stays running and
    /rigs/{rig} shows each sink's books; stopping the rig closes them."""
    config = SimRig(
        name="sinks",
        kind="sim",
        sinks=[
            {"kind": "collect", "key": "plain"},
            {"kind": "collect", "key": "flaky", "name": "flaky", "fail_every": 3},
            {"kind": "collect", "key": "stuck", "name": "stuck", "hold": True, "queue_size": 3},
        ],
    )
    with TestClient(create_app(ConfigFile(rigs=[config]))) as client:
        rig: ManagedRig = client.app.state.manager.get("sinks")
        plain, flaky, stuck = MADE["plain"], MADE["flaky"], MADE["stuck"]
        wait_until(lambda: len(flaky.seqs()) >= 12, 120, "12 results through the flaky sink")
        assert rig.state == "running"
        body = client.get("/rigs/sinks").json()
        books = {s["name"]: s for s in body["sinks"]}
        assert {"latest", "collect", "flaky", "stuck"} <= set(books)
        assert books["flaky"]["errors"] >= 4 and "refused" in books["flaky"]["last_error"]
        assert books["stuck"]["written"] == 0 and books["stuck"]["dropped"] > 0
        assert books["stuck"]["queued"] <= 3
        published = rig.latest.seq
        stuck.gate.set()
        rig.stop()
        for sink in (plain, flaky, stuck):
            assert sink.closed.is_set()
            assert sink.threads <= {
                f"sinks-sink-{rig_sink}" for rig_sink in ("collect", "flaky", "stuck")
            }
        seqs = plain.seqs()
        assert seqs == sorted(set(seqs)) and seqs[-1] >= published  # in order, none twice
        assert flaky.seqs() == seqs  # raising cost it no result
        books = {s["name"]: s for s in rig.sink_status()}
        assert books["collect"]["offered"] == books["collect"]["written"] == len(seqs)
        assert books["flaky"]["errors"] == len(seqs) // 3
        assert books["stuck"]["written"] + books["stuck"]["dropped"] == len(seqs)
        assert stuck.seqs()[-1] == seqs[-1]  # the newest survived the drops
        # the settings in force come before the first result
        assert plain.kinds()[0] == "settings"
        first = plain.events[0][1]
        assert first["rig"] == "sinks" and first["matcher"]["num_disparities"] == 64
        # (a health report, once a second, may come before a first result that is slow)
        result = next(e for e in plain.events if e[0] == "result")
        assert result[3] == tuple(reversed(config.image_size))  # full-frame depth


@pytest.mark.slow
def test_settings_go_to_the_sinks_with_every_change() -> None:
    config = SimRig(name="settings", kind="sim", sinks=[{"kind": "collect", "key": "s"}])
    with TestClient(create_app(ConfigFile(rigs=[config]))) as client:
        sink = MADE["s"]
        wait_until(lambda: len(sink.seqs()) >= 2, 120, "two results")
        resp = client.patch(
            "/rigs/settings/matcher",
            json={"uniqueness_ratio": 7},
            headers={"Authorization": f"Bearer {client.app.state.token}"},
        )
        assert resp.status_code == 200, resp.text
        wait_until(
            lambda: any(
                e[0] == "settings" and e[1]["matcher"]["uniqueness_ratio"] == 7
                for e in list(sink.events)
            ),
            60,
            "the new matcher in a settings snapshot",
        )


@pytest.mark.slow
def test_the_udp_sink_sends_each_obstacle_report_as_a_datagram() -> None:
    import json
    import socket

    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(120)
    port = receiver.getsockname()[1]
    config = SimRig(  # small and at 5 Hz: one report is all the test reads
        name="udp",
        kind="sim",
        cameras={"width": 376, "height": 240},
        trigger={"port": "sim://", "rate_hz": 5.0},
        sim={"supersample": 1},
        obstacles={"enabled": True},
        sinks=[{"kind": "udp", "address": f"127.0.0.1:{port}"}],
    )
    rig = ManagedRig(config, wall_offset_ns=0)
    rig.start()
    try:
        doc = json.loads(receiver.recv(65536))
        assert doc["rig"] == "udp" and isinstance(doc["obstacles"], list)
        assert doc["stamp"]["sec"] > 0
        (books,) = [s for s in rig.sink_status() if s["kind"] == "udp"]
        assert books["errors"] == 0
    finally:
        rig.stop()
        receiver.close()
    assert [s["closed"] for s in rig.sink_status() if s["kind"] == "udp"] == [True]

"""Rigs on other machines: ``rigsync agent`` processes on loopback, and one
``rigsync serve`` whose ``kind: remote`` rigs are theirs (multicast scouting
off, every endpoint named)."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from rigsync.rig.ros2 import typestore
from rigsync.rig.zenoh_link import open_session

from tests.conftest import free_port
from tests.server.foxglove_client import FoxgloveClient
from tests.serving import Service, sim_at, stop_process
from tests.waiting import wait_until

START_S = 90.0  # two agents and a service importing at once on two loaded cores


class AgentProcess:
    """One ``rigsync agent`` on ``tcp/127.0.0.1:<port>`` with a small sim rig."""

    def __init__(
        self, folder: Path, rig: str, port: int | None = None, args: list[str] | None = None
    ) -> None:
        """``args``: the agent's own (a ``--zenoh-config`` instead of ``--listen``)."""
        self.rig = rig
        self.args = args or []
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.config = folder / f"{rig}.yaml"
        self.config.write_text(sim_at(5, small=True).replace("name: sim", f"name: {rig}"))
        self.proc: subprocess.Popen[str] | None = None
        self.lines: list[str] = []
        self.start()

    def start(self) -> None:
        self.lines = []
        self.proc = subprocess.Popen(
            [
                *(sys.executable, "-m", "rigsync.cli.main", "agent", "--config", str(self.config)),
                *(self.args or ("--listen", self.endpoint)),
                *("--log-level", "warning"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1", "RIGSYNC_TOKEN": "agent-token-0123456789"},
        )
        proc = self.proc
        threading.Thread(target=lambda: self.lines.extend(proc.stdout or []), daemon=True).start()

    def stop(self) -> None:
        if self.proc is not None:
            stop_process(self.proc)

    @property
    def output(self) -> str:
        return "".join(self.lines)


@pytest.fixture
def agents(tmp_path: Path) -> Iterator[list[AgentProcess]]:
    started = [AgentProcess(tmp_path, "sim"), AgentProcess(tmp_path, "sim2")]
    try:
        yield started
    finally:
        for agent in started:
            agent.stop()


@pytest.fixture
def service(tmp_path: Path, agents: list[AgentProcess]) -> Iterator[Service]:
    config = tmp_path / "service.yaml"
    rigs = ", ".join(f"{{name: {a.rig}, kind: remote, connect: [{a.endpoint}]}}" for a in agents)
    config.write_text(f"rigs: [{rigs}]\n")
    svc = Service(config, timeout_s=30.0)
    try:
        both = {"sim": "running", "sim2": "running"}
        svc.wait(lambda c: _states(c) == both, "both rigs running", START_S)
        yield svc
    finally:
        svc.stop()
        for agent in agents:
            assert "Traceback" not in agent.output, agent.output


def _states(client: httpx.Client) -> dict[str, str]:
    resp = client.get("/rigs")
    return {r["name"]: r["state"] for r in resp.json()} if resp.status_code == 200 else {}


def _rig(client: httpx.Client, name: str) -> dict[str, Any]:
    return {r["name"]: r for r in client.get("/rigs").json()}[name]


def _min_range(client: httpx.Client, rig: str) -> float:
    resp = client.get(f"/rigs/{rig}/scans/latest")
    assert resp.status_code == 200, resp.text
    ranges = [r for r in resp.json()["horizontal"]["ranges"] if r is not None]
    return min(ranges)


def test_two_agents_serve_their_rigs_through_one_service(
    agents: list[AgentProcess], service: Service
) -> None:
    client = service.client
    for rig in ("sim", "sim2"):
        assert _min_range(client, rig) == pytest.approx(4.0, rel=0.08)  # the sim's box
        resp = client.get(f"/rigs/{rig}/depth/latest", params={"format": "npy"})
        assert resp.status_code == 200 and int(resp.headers["X-Rigsync-Seq"]) >= 0
    # a change goes to the agent, and the agent's own answer comes back
    resp = client.patch("/rigs/sim2/camera", json={"auto_gain": False, "gain": 5.5})
    assert resp.status_code == 200, resp.text
    assert resp.json()["cameras"]["left"]["gain"] == 5.5
    # asked of the agent itself, over Zenoh and not through the service
    session = open_session(connect=[agents[1].endpoint])
    try:
        (reply,) = list(session.get("rigsync/sim2/rigsync/settings", timeout=20))
        settings = json.loads(reply.ok.payload.to_string())
    finally:
        session.close()
    assert settings["cameras"]["left"]["gain"] == 5.5
    assert settings["cameras"]["left"]["auto_gain"] is False
    # refused by the agent as its HTTP API refuses it: the field named
    resp = client.patch("/rigs/sim/matcher", json={"block_size": 4})
    assert resp.status_code == 422
    assert resp.json()["detail"][0]["field"] == "matcher.block_size"
    # a change without the service's token never reaches the agent
    anonymous = httpx.Client(base_url=service.url, timeout=10)
    assert anonymous.patch("/rigs/sim/matcher", json={"block_size": 9}).status_code == 401
    anonymous.close()

    agents[1].stop()
    wait_until(lambda: _rig(client, "sim2")["state"] == "degraded", 15, "sim2 degraded")
    reason = _rig(client, "sim2")["reason"]
    assert agents[1].endpoint in reason and "silent for" in reason, reason
    assert _rig(client, "sim")["state"] == "running"
    detail = client.get("/rigs/sim2")  # answered here while the agent is away
    assert detail.status_code == 200 and detail.json()["state"] == "degraded"
    assert client.patch("/rigs/sim2/camera", json={"gain": 1.0}).status_code == 503

    seq = int(client.get("/rigs/sim2/scans/latest").headers["X-Rigsync-Seq"])
    agents[1].start()
    wait_until(lambda: _rig(client, "sim2")["state"] == "running", 30, "sim2 running again")

    def fresh() -> bool:
        resp = client.get("/rigs/sim2/scans/latest")
        return resp.status_code == 200 and int(resp.headers["X-Rigsync-Seq"]) != seq

    wait_until(fresh, 30, "a new pair from the restarted agent")
    # the agent's config wins: the gain it starts with, not the one set before
    cameras = client.get("/rigs/sim2/camera").json()["cameras"]
    assert cameras["left"]["auto_gain"] is True

    # a cut link (the agent frozen: nothing comes, nothing is closed), then healed
    resp = client.patch("/rigs/sim/camera", json={"auto_gain": False, "gain": 3.25})
    assert resp.status_code == 200, resp.text
    assert agents[0].proc is not None
    os.kill(agents[0].proc.pid, signal.SIGSTOP)
    try:
        wait_until(lambda: _rig(client, "sim")["state"] == "degraded", 15, "sim degraded")
        assert "silent for" in _rig(client, "sim")["reason"]
    finally:
        os.kill(agents[0].proc.pid, signal.SIGCONT)
    wait_until(lambda: _rig(client, "sim")["state"] == "running", 30, "sim running again")
    cameras = client.get("/rigs/sim/camera").json()["cameras"]
    assert cameras["left"]["gain"] == 3.25 and cameras["left"]["auto_gain"] is False


def test_the_agent_publishes_ros2_messages_with_their_type(agents: list[AgentProcess]) -> None:
    session = open_session(connect=[agents[0].endpoint])
    got: list[tuple[str, str, bytes]] = []
    done = threading.Event()

    def on_sample(sample: Any) -> None:
        got.append((str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes()))
        done.set()

    sub = session.declare_subscriber("rigsync/sim/scan/horizontal", on_sample)
    try:
        assert done.wait(START_S), agents[0].output
    finally:
        sub.undeclare()
        session.close()
    key, encoding, payload = got[0]
    assert key == "rigsync/sim/scan/horizontal"
    assert encoding == "application/cdr;sensor_msgs/msg/LaserScan"
    scan = typestore().deserialize_cdr(payload, "sensor_msgs/msg/LaserScan")
    assert scan.header.frame_id == "sim_scan_horizontal"
    finite = [r for r in scan.ranges if math.isfinite(r)]
    assert min(finite) == pytest.approx(4.0, rel=0.08)


@pytest.fixture
def one_agent(tmp_path: Path) -> Iterator[tuple[AgentProcess, Service, int]]:
    """One agent, and a service with its rig as ``front`` and a Foxglove port."""
    agent = AgentProcess(tmp_path, "sim")
    config = tmp_path / "service.yaml"
    config.write_text(
        f"rigs: [{{name: front, kind: remote, rig: sim, connect: [{agent.endpoint}]}}]\n"
    )
    foxglove = free_port()
    svc = Service(config, timeout_s=30.0, args=["--foxglove-port", str(foxglove)])
    try:
        svc.wait(lambda c: _states(c) == {"front": "running"}, "the remote rig running", START_S)
        yield agent, svc, foxglove
    finally:
        svc.stop()
        agent.stop()
    assert "Traceback" not in agent.output, agent.output


def _metric(text: str, name: str, **labels: str) -> float | None:
    from prometheus_client.parser import text_string_to_metric_families

    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == name and all(sample.labels.get(k) == v for k, v in labels.items()):
                return float(sample.value)
    return None


def test_a_remote_rig_records_counts_and_persists_as_a_local_one(
    tmp_path: Path, one_agent: tuple[AgentProcess, Service, int]
) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    agent, svc, foxglove = one_agent
    client = svc.client
    # the service's name for the agent's rig "sim"
    assert client.get("/rigs/front").json()["name"] == "front"

    # on Foxglove's live view, as a local rig's scans are
    async def foxglove_scan() -> Any:
        c = await FoxgloveClient.connect(f"ws://127.0.0.1:{foxglove}")
        await c.until(lambda c: "/front/scan/horizontal" in c.topics(), 60)
        await c.subscribe("/front/scan/horizontal")
        await c.until(lambda c: bool(c.of("/front/scan/horizontal")), 60)
        await c.close()
        return c.of("/front/scan/horizontal")[-1]

    scan = asyncio.run(foxglove_scan())
    assert scan.frame_id == "front_scan_horizontal"
    assert min(r for r in scan.ranges if math.isfinite(r)) == pytest.approx(4.0, rel=0.08)
    # streamed from the results as they arrive: a JPEG of the left view
    with client.stream("GET", "/rigs/front/stream/left.mjpg") as stream:
        data = b""
        for chunk in stream.iter_bytes():
            data += chunk
            if b"\xff\xd9" in data:
                break
    jpeg = data[data.index(b"\xff\xd8") : data.index(b"\xff\xd9") + 2]
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (240, 376)  # the agent's small sim rig
    # recorded here, from the results the agent sent
    resp = client.post("/rigs/front/recording", json={"path": "flights/r.mcap", "pairs": 3})
    assert resp.status_code == 201, resp.text
    done = wait_until(
        lambda: (s := client.get("/rigs/front/recording").json())["state"] == "stopped" and s,
        60,
        "three pairs recorded",
    )
    assert done["pairs"] == 3 and done["error"] is None, done
    with (tmp_path / "flights" / "r.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        scans = [
            m for _, c, _, m in reader.iter_decoded_messages() if c.topic.endswith("horizontal")
        ]
    assert len(scans) == 3
    assert min(r for r in scans[0].ranges if math.isfinite(r)) == pytest.approx(4.0, rel=0.08)
    # counted: the agent's books, and the latency measured on arrival here
    text = client.get("/metrics").text
    assert _metric(text, "rigsync_rig_state", rig="front", state="running") == 1.0
    assert (_metric(text, "rigsync_pairs_total", rig="front") or 0) >= 3
    assert (_metric(text, "rigsync_trigger_pulses_total", rig="front") or 0) >= 3
    assert (_metric(text, "rigsync_pair_latency_seconds_count", rig="front") or 0) >= 3
    # ?persist=true writes the agent's config file, as its own service would
    resp = client.patch("/rigs/front/trigger", params={"persist": "true"}, json={"rate_hz": 4.0})
    assert resp.status_code == 200, resp.text
    assert "rate_hz: 4.0" in agent.config.read_text()
    assert client.get("/rigs/front/trigger").json()["rate_hz"] == 4.0
    # a calibration goes to the agent, and comes back from it
    text = client.get("/rigs/front/calibration").text
    assert "baseline" in text or "T:" in text, text[:200]
    yaml_type = {"content-type": "application/yaml"}
    resp = client.put("/rigs/front/calibration", content=text, headers=yaml_type)
    assert resp.status_code == 200, resp.text
    assert resp.json()["stored"].startswith(str(agent.config.parent))  # beside the agent's config
    resp = client.put("/rigs/front/calibration", content=b"K1: [1, 2", headers=yaml_type)
    assert resp.status_code == 422 and resp.json()["detail"][0]["field"].startswith("calibration")

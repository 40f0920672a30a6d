"""``GET /metrics`` and ``GET /rigs/{rig}/health`` on a running sim rig whose
left camera misses 5 % of the triggers and whose right camera exposes 3 ms
late: the injected faults are the outside truth, the rig's own counters
(``GET /rigs/{rig}``) the cross-check, and Prometheus's promtool the judge of
the exposition format."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import httpx
import pytest
from fastapi.testclient import TestClient
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from prometheus_client.parser import text_string_to_metric_families
from rigsync.rig.config import ConfigFile, rig_model
from rigsync.server.app import create_app

from tests.conftest import require_tools
from tests.waiting import wait_until

SimRig = rig_model("sim")

SKEW_MS = 3.0
RATE_HZ = 10.0  # the sim trigger's (half its default: rates to check, less CPU to spend)

# every metric the issue asks for, with its Prometheus type (the parser names a
# counter family without its _total suffix)
REQUIRED = {
    "rigsync_pairs": "counter",
    "rigsync_frames": "counter",
    "rigsync_frames_dropped": "counter",
    "rigsync_frames_missing": "counter",
    "rigsync_trigger_pulses": "counter",
    "rigsync_pair_skew_seconds": "histogram",
    "rigsync_pipeline_stage_seconds": "histogram",
    "rigsync_gain": "gauge",
    "rigsync_gain_mismatch": "gauge",
    "rigsync_rig_state": "gauge",
    "rigsync_rectification_error_pixels": "gauge",
    "rigsync_processed_pairs": "counter",
    "rigsync_thread_errors": "counter",
    "rigsync_info": "gauge",
}


Samples = dict[tuple[str, frozenset[tuple[str, str]]], float]


def parse(text: str) -> tuple[dict[str, str], Samples]:
    """Family name -> type, and (sample name, labels) -> value."""
    types: dict[str, str] = {}
    samples: Samples = {}
    for family in text_string_to_metric_families(text):
        types[family.name] = family.type
        for s in family.samples:
            samples[(s.name, frozenset(s.labels.items()))] = s.value
    return types, samples


def value(samples: Samples, name: str, **labels: str) -> float:
    key = (name, frozenset(labels.items()))
    assert key in samples, f"no sample {name}{labels}"
    return samples[key]


def scrape(client: TestClient | httpx.Client) -> Samples:
    resp = client.get("/metrics")
    assert resp.status_code == 200
    return parse(resp.text)[1]


def faulty_rig(name: str = "sim") -> ConfigFile:
    return ConfigFile(
        rigs=[
            SimRig(
                name=name,
                kind="sim",
                trigger={"port": "sim://", "rate_hz": RATE_HZ},
                sim={"drop_left": 0.05, "skew_ms": SKEW_MS},
            )
        ]
    )


@pytest.fixture(scope="module")
def client() -> Iterator[TestClient]:
    with TestClient(create_app(faulty_rig())) as c:
        wait_until(
            lambda: (
                c.get("/rigs/sim").json()["health"]["pairing"]["pairs"] > 10
                and c.get("/rigs/sim").json()["state"] == "running"
            ),
            60,
            "ten pairs from the sim rig, running",
        )
        yield c


def test_every_required_metric_with_its_type(client: TestClient) -> None:
    resp = client.get("/metrics")
    assert resp.headers["content-type"] == CONTENT_TYPE_LATEST
    types, samples = parse(resp.text)
    for name, kind in REQUIRED.items():
        assert types.get(name) == kind, f"{name}: {types.get(name)}, expected {kind}"
    wait_until(
        lambda: (
            ("rigsync_rectification_error_pixels", frozenset({("rig", "sim")})) in scrape(client)
        ),
        240,  # the row check runs at the lowest priority: minutes beside busy test workers
        "the first row check",
    )
    samples = scrape(client)
    for name in REQUIRED:
        if name in ("rigsync_info", "rigsync_thread_errors"):
            continue  # not per rig; no series until a thread fails
        rigs = {dict(labels).get("rig") for n, labels in samples if n.startswith(name)}
        assert rigs == {"sim"}, f"{name}: rig labels {rigs}"
    states = {
        dict(labels)["state"]: v for (n, labels), v in samples.items() if n == "rigsync_rig_state"
    }
    assert states == {"starting": 0, "running": 1, "degraded": 0, "stopped": 0, "failed": 0}
    for side in ("left", "right"):
        assert value(samples, "rigsync_frames_total", rig="sim", side=side) > 0
    left = value(samples, "rigsync_gain", rig="sim", side="left")
    right = value(samples, "rigsync_gain", rig="sim", side="right")
    assert value(samples, "rigsync_gain_mismatch", rig="sim") == pytest.approx(abs(left - right))


def test_counters_increase_and_agree_with_the_rig(client: TestClient) -> None:
    first = scrape(client)
    detail = client.get("/rigs/sim").json()["health"]
    wait_until(
        lambda: (
            value(scrape(client), "rigsync_processed_pairs_total", rig="sim")
            > value(first, "rigsync_processed_pairs_total", rig="sim") + 5
        ),
        60,
        "five more processed pairs",
    )
    second = scrape(client)
    pairing, runtime = detail["pairing"], detail["runtime"]
    checks = {
        "rigsync_pairs_total": pairing["pairs"],
        "rigsync_processed_pairs_total": runtime["processed"],
        "rigsync_trigger_pulses_total": detail["triggers"]["pulses"],
    }
    for name, seen in checks.items():
        a, b = value(first, name, rig="sim"), value(second, name, rig="sim")
        # /rigs/sim was read between the two scrapes
        assert a <= seen <= b, f"{name}: {a} .. {b}, /rigs/sim says {seen}"
        assert b > a, f"{name} did not increase: {a} -> {b}"
    for samples in (first, second):
        # the skew histogram is the pairer's: read under its lock with the pair count
        assert value(samples, "rigsync_pair_skew_seconds_count", rig="sim") == value(
            samples, "rigsync_pairs_total", rig="sim"
        )


def test_injected_left_drops_are_counted(client: TestClient) -> None:
    """A missed left trigger is a missing left frame, and the right frame of
    that trigger is thrown away as an orphan."""

    def missing(samples: Samples) -> float:
        return value(samples, "rigsync_frames_missing_total", rig="sim", side="left")

    def orphans(samples: Samples) -> float:
        labels = {"rig": "sim", "side": "right", "cause": "orphan"}
        return value(samples, "rigsync_frames_dropped_total", **labels)

    wait_until(lambda: missing(scrape(client)) > 0, 60, "a missed left frame")
    first = scrape(client)
    dropped_left = client.get("/rigs/sim").json()["health"]["pairing"]["dropped_left"]
    second = scrape(client)
    assert missing(first) <= dropped_left <= missing(second)
    assert orphans(first) <= dropped_left <= orphans(second)
    health = client.get("/rigs/sim/health").json()
    by_cause = {(d["side"], d["cause"]): d["frames"] for d in health["frame_drops"]}
    assert by_cause[("right", "orphan")] >= dropped_left > 0
    assert health["missing_frames"]["left"] >= dropped_left


def test_skew_histogram_is_the_pairers(client: TestClient) -> None:
    """Bucket for bucket what the pairer counted (read between two scrapes),
    in seconds; the right camera's 3 ms lateness puts the mean in the
    millisecond range (how much of it survives the host's scheduling depends
    on the load, so only the order of magnitude is checked)."""
    first = scrape(client)
    histogram = client.get("/rigs/sim").json()["health"]["pairing"]["skew_ms"]["histogram"]
    second = scrape(client)

    def buckets(samples: Samples) -> list[float]:
        """Per-bucket (not cumulative) counts, in the pairer's bucket order."""
        cumulative = [
            value(samples, "rigsync_pair_skew_seconds_bucket", rig="sim", le=le)
            for le in ("0.0001", "0.0005", "0.001", "0.002", "0.005", "0.01", "0.02", "0.05")
        ]
        cumulative.append(value(samples, "rigsync_pair_skew_seconds_bucket", rig="sim", le="+Inf"))
        return [b - a for a, b in zip([0.0, *cumulative[:-1]], cumulative, strict=True)]

    pairer = [histogram[f"le_{b:g}ms"] for b in (0.1, 0.5, 1, 2, 5, 10, 20, 50)]
    pairer.append(histogram["gt_last"])
    for a, seen, b in zip(buckets(first), pairer, buckets(second), strict=True):
        assert a <= seen <= b, (buckets(first), pairer, buckets(second))
    count = value(second, "rigsync_pair_skew_seconds_count", rig="sim")
    mean = value(second, "rigsync_pair_skew_seconds_sum", rig="sim") / count
    assert 0.001 < mean < 0.1, mean
    skew = client.get("/rigs/sim/health").json()["skew"]
    assert skew["pairs"] > 0
    assert 0.0 < skew["p50_s"] <= skew["p99_s"] <= skew["max_s"] < 1.0
    # the all-time maximum is kept in ms by the pairer: equal to a float's rounding
    assert skew["max_s"] <= skew["max_ever_s"] * (1 + 1e-12) < 1.0


def test_health_state_rates_and_devices(client: TestClient) -> None:
    before = datetime.now(UTC)
    h = wait_until(
        lambda: (r := client.get("/rigs/sim/health").json())["rates"]["window_s"] and r,
        10,
        "rates over a window",
    )
    assert h["name"] == "sim" and h["error"] is None
    state = h["state"]
    assert state["state"] == "running" and state["reason"] is None
    since = datetime.fromisoformat(state["since"])
    assert since <= before and state["for_s"] > 0
    rates = h["rates"]
    assert 0.5 * RATE_HZ < rates["trigger_pulses"] < 1.5 * RATE_HZ
    for key in ("frames_left", "frames_right", "pairs", "processed_pairs"):
        assert 0 < rates[key] <= rates["trigger_pulses"] * 1.2, (key, rates)
    assert h["devices"]["left"]["state"] == "ok" and h["devices"]["right"]["state"] == "ok"
    assert h["devices"]["left"]["frames"] > 0 and h["devices"]["trigger"]["frames"] is None
    assert h["gain"]["mismatch"] == pytest.approx(abs(h["gain"]["master"] - h["gain"]["slave"]))
    assert h["pairs"] >= h["processed_pairs"] > 0
    assert h["last_error"] is None and h["thread_errors"] == {}


def test_promtool_accepts_the_exposition(client: TestClient) -> None:
    require_tools("promtool")
    text = client.get("/metrics").text
    check = subprocess.run(
        ["promtool", "check", "metrics"], input=text, capture_output=True, text=True, timeout=30
    )
    assert check.returncode == 0 and check.stdout == "" and check.stderr == "", (
        check.returncode,
        check.stdout,
        check.stderr,
    )
    # control: the same check flags a counter named against the conventions
    bad = "# HELP rigsync_pairs Pairs.\n# TYPE rigsync_pairs counter\nrigsync_pairs 1\n"
    control = subprocess.run(
        ["promtool", "check", "metrics"], input=bad, capture_output=True, text=True, timeout=30
    )
    assert control.returncode != 0 or control.stdout + control.stderr != ""


def test_histograms_count_every_published_pair() -> None:
    """Once the rig has stopped nothing moves: each histogram's count is the
    rig's own count exactly."""
    app = create_app(faulty_rig("exact"))
    with TestClient(app) as c:

        def enough() -> bool:
            health = c.get("/rigs/exact").json()["health"]
            return health["runtime"]["processed"] >= 10 and health["pairing"]["dropped_left"] > 0

        wait_until(enough, 60, "ten processed pairs and a missed left frame")
    rig = app.state.manager.get("exact")
    assert rig.state == "stopped"
    processed = rig.runtime.counters.processed
    pairs = rig.runtime.pairer.stats.pairs
    samples = parse(generate_latest(app.state.metrics.registry).decode())[1]
    assert value(samples, "rigsync_processed_pairs_total", rig="exact") == processed
    assert value(samples, "rigsync_pair_skew_seconds_count", rig="exact") == pairs
    assert value(samples, "rigsync_pair_latency_seconds_count", rig="exact") == processed
    stages = {
        dict(labels)["stage"]: v
        for (n, labels), v in samples.items()
        if n == "rigsync_pipeline_stage_seconds_count"
    }
    assert {"rectify", "match", "depth", "scans", "total"} <= set(stages)
    assert stages["total"] == processed
    assert all(n <= processed for n in stages.values())
    missing = rig.runtime.pairer.stats.dropped_left
    assert missing > 0  # the left camera misses 5 % of the triggers
    assert value(samples, "rigsync_frames_missing_total", rig="exact", side="left") == missing
    orphans = {"rig": "exact", "side": "right", "cause": "orphan"}
    assert value(samples, "rigsync_frames_dropped_total", **orphans) == missing


def test_health_follows_a_disconnected_camera() -> None:
    """The left camera goes away for 2 s: the health says degraded since then,
    why, and the device's error with its time; then running again, later."""
    config = ConfigFile(
        rigs=[
            SimRig(
                name="dis",
                kind="sim",
                sim={"disconnect_left_at_s": 4.0, "disconnect_for_s": 2.0},
            )
        ]
    )
    opened = datetime.now(UTC)
    with TestClient(create_app(config)) as c:

        def health() -> dict:
            return c.get("/rigs/dis/health").json()

        def in_state(state: str) -> dict | None:
            h = health()
            return h if h["state"]["state"] == state else None

        # the disconnection: the left camera reconnecting (under load the rig
        # may not have reached running before it)
        degraded = wait_until(
            lambda: (
                (h := in_state("degraded"))
                and h["devices"]["left"]["state"] == "reconnecting"
                and h
            ),
            60,
            "the rig degraded, its left camera reconnecting",
        )
        assert "left" in degraded["state"]["reason"]
        went = datetime.fromisoformat(degraded["state"]["since"])
        assert went >= opened - timedelta(seconds=1)
        last = degraded["last_error"]
        assert last is not None and datetime.fromisoformat(last["at"]) >= opened
        wait_until(
            lambda: (
                value(scrape(c), "rigsync_rig_state", rig="dis", state="degraded") == 1
                or in_state("running")
            ),
            30,
            "/metrics saying degraded (or the rig already back)",
        )
        back = wait_until(lambda: in_state("running"), 60, "the rig running again")
        assert datetime.fromisoformat(back["state"]["since"]) > went
        assert back["devices"]["left"]["reconnects"] >= 1
        assert back["devices"]["left"]["state"] == "ok"
        samples = scrape(c)
        assert value(samples, "rigsync_device_reconnects_total", rig="dis", device="left") >= 1
        assert value(samples, "rigsync_device_errors_total", rig="dis", device="left") >= 1
        assert value(samples, "rigsync_rig_state", rig="dis", state="running") == 1


def test_a_rig_added_over_http_is_tracked_and_forgotten(caplog: pytest.LogCaptureFixture) -> None:
    """Health state, rates and series for a rig that was not in the config file:
    added with POST /rigs while the service runs, then removed."""
    slow = {"port": "sim://", "rate_hz": 5.0}  # the rig that was there: only there
    app = create_app(ConfigFile(rigs=[rig_model("sim")(name="sim", kind="sim", trigger=slow)]))
    with TestClient(app) as client:
        client.headers["Authorization"] = f"Bearer {app.state.token}"
        body = {"kind": "sim", "name": "two", "trigger": {"port": "sim://", "rate_hz": 10.0}}
        assert client.post("/rigs", json=body).status_code == 201
        h = wait_until(
            lambda: (
                (r := client.get("/rigs/two/health").json())["state"]["state"] == "running"
                and r["rates"]["window_s"]
                # past its start: a loaded machine takes seconds to open it
                and 5.0 < r["rates"]["trigger_pulses"] < 15.0
                and r
            ),
            120,
            "the added rig running, with a 10 Hz trigger rate",
        )
        assert 5.0 < h["rates"]["trigger_pulses"] < 15.0, h["rates"]
        pairs_key = ("rigsync_pairs_total", frozenset({("rig", "two")}))
        samples = wait_until(
            lambda: (s := scrape(client)).get(pairs_key, 0) > 0 and s,
            30,
            "the added rig's pairs in /metrics",
        )
        assert value(samples, "rigsync_rig_state", rig="two", state="running") == 1.0
        assert client.delete("/rigs/two").status_code == 200
        assert all(dict(labels).get("rig") != "two" for _, labels in scrape(client))
    assert not [r for r in caplog.records if "health sampling failed" in r.getMessage()]

"""Property-based: schemathesis generates requests from the app's own
OpenAPI schema (valid ones and ones that break it); no answer may be a 500
or an undocumented 5xx, and every 4xx must come with a JSON body.

The app runs the sim rig, so the data routes answer from real results; the
mutating routes get the token, so they are exercised beyond the 401. Runs
are seeded (``derandomize``) and bounded in examples per operation."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from rigsync.rig.config import ConfigFile, ServiceConfig, rig_model
from rigsync.server.app import create_app

from tests.waiting import wait_until

MAX_EXAMPLES = 10
WAIT_CAP_S = 0.3  # ?wait=true answers 504 after timeout_s; keep each case short
STREAMS = r"(\.mjpg|/events|/ws)$"  # endless answers: covered by their own tests


DATA = tempfile.TemporaryDirectory(prefix="rigsync-schemathesis-")


def _app() -> FastAPI:
    """The sim rig, triggered at 5 Hz and at 376x240 (results to answer from,
    without the rig taking the CPU the run needs), and a token of its own (no
    token file)."""
    slow = rig_model("sim")(
        name="sim",
        kind="sim",
        trigger={"port": "sim://", "rate_hz": 5.0},
        cameras={"width": 376, "height": 240},
        sim={"supersample": 1},
    )
    # files it is asked to write (a recording) go to a folder of its own
    token = ServiceConfig(token="schemathesis-token-0123456789", data_dir=Path(DATA.name))
    return create_app(ConfigFile(rigs=[slow], service=token))


app = _app()
schema = schemathesis.openapi.from_asgi("/openapi.json", app).exclude(path_regex=STREAMS)
# the schema's examples and seeded fuzzing (valid and invalid inputs), bounded
# by MAX_EXAMPLES; the coverage phase's exhaustive boundary sweep is left out:
# its number of cases grows with every parameter and no setting bounds it
schema.config.phases.update(phases=["examples", "fuzzing"])
CALLS: list[int] = []


@pytest.fixture(scope="module", autouse=True)
def running_rig() -> Iterator[None]:
    """The app's lifespan (its rigs) runs for the whole module; schemathesis'
    own client calls into the same app."""
    with TestClient(app) as client:
        wait_until(
            lambda: client.get("/rigs/sim/scans/latest").status_code == 200, 60, "a first scan"
        )
        yield
    DATA.cleanup()


def _documented(case: schemathesis.Case, status: int) -> bool:
    operation = app.openapi()["paths"][case.path][case.method.lower()]
    return str(status) in operation["responses"]


def _media_types(case: schemathesis.Case, status: int) -> set[str]:
    operation = app.openapi()["paths"][case.path][case.method.lower()]
    content = operation["responses"].get(str(status), {}).get("content", {})
    return {media.split(";")[0].strip() for media in content}


def check_answer(response: schemathesis.Response, case: schemathesis.Case) -> None:
    """No 500 ever; a 503/504 only where the route documents it (a rig with no
    result yet, a wait that timed out: answers with a meaning, not failures);
    a 404 or 422 only where documented; a 4xx is JSON with a ``detail``, a 422
    names each field; every answer's media type is one its status documents."""
    status = response.status_code
    where = f"{case.method} {case.formatted_path} {case.query}"
    assert status != 500 and (status < 500 or _documented(case, status)), f"{status} from {where}"
    kind = response.headers.get("content-type", [""])
    kind = kind[0] if isinstance(kind, list) else kind
    if status in (404, 422):
        assert _documented(case, status), f"undocumented {status} from {where}"
    if _documented(case, status):
        documented = _media_types(case, status)
        if documented or response.content:  # a documented empty answer (204) has no type
            assert kind.split(";")[0].strip() in documented, (
                f"{kind!r} not in {documented} ({where})"
            )
    if 400 <= status < 500:
        assert kind.startswith("application/json"), f"{status} with {kind!r} from {where}"
        body = response.json()
        assert isinstance(body, dict) and body.get("detail"), body
        if status == 422 and isinstance(body["detail"], list):
            assert all(isinstance(e.get("field"), str) and e["field"] for e in body["detail"])


@schema.parametrize()
@settings(
    max_examples=MAX_EXAMPLES,
    derandomize=True,
    deadline=None,
    suppress_health_check=list(HealthCheck),
    database=None,
)
def test_no_5xx_and_every_4xx_is_json(case: schemathesis.Case) -> None:
    # FastAPI looks the rig up before it checks the query, so a random rig
    # name is a 404 whatever else is wrong: every other case names the rig
    # that runs, so the parameters behind it are reached too
    if case.path_parameters and "rig" in case.path_parameters and len(CALLS) % 2:
        case.path_parameters["rig"] = "sim"
    if case.query and "timeout_s" in case.query:
        case.query["timeout_s"] = WAIT_CAP_S
    response = case.call(headers={"Authorization": f"Bearer {app.state.token}"})
    CALLS.append(response.status_code)
    check_answer(response, case)


def test_the_run_reached_the_routes() -> None:
    """Guards the run itself: it made requests, some answered 200 and some 422
    (a run that only ever got 401s or 404s would prove nothing)."""
    assert len(CALLS) >= MAX_EXAMPLES
    assert 200 in CALLS and 422 in CALLS, sorted(set(CALLS))

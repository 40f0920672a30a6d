"""The service's own routes and what every route shares: ``/ready`` for
orchestrators, ``HEAD`` wherever ``GET`` works, links in ``/`` that do not
take the request's ``Host``, documentation served from the package, and the
generated token printed by ``rigsync serve`` on its first start only.

Mostly against ``rigsync serve`` itself (uvicorn in its own process) on the
built-in sim rig; TestClient where no rig needs to run."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi import APIRouter
from fastapi.responses import StreamingResponse
from fastapi.testclient import TestClient
from rigsync.rig.config import ConfigFile, rig_model
from rigsync.server import auth
from rigsync.server.app import create_app

from tests.serving import Service, listening
from tests.waiting import wait_until


def fresh(token_file: Path) -> Service:
    """``rigsync serve`` with no token given: it generates one into ``token_file``."""
    env = {auth.TOKEN_ENV: None, auth.TOKEN_FILE_ENV: str(token_file)}
    return Service(env=env, token=None, rate_hz=5.0, small=True)


@pytest.fixture(scope="module")
def token_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("state") / "rigsync" / "token"


@pytest.fixture(scope="module")
def service(token_file: Path) -> Iterator[Service]:
    server = fresh(token_file)
    try:
        server.wait(listening, "rigsync serve listening")
        server.wait(lambda c: c.get("/ready").status_code == 200, "the sim rig running")
        yield server
    finally:
        server.stop()


# -- /ready --------------------------------------------------------------------------


def test_ready_is_200_when_every_rig_runs(service: Service) -> None:
    r = service.client.get("/ready")
    assert r.status_code == 200
    assert r.json() == {
        "ready": True,
        "rigs": {"sim": {"state": "running", "reason": None}},
        "reasons": [],
    }


def test_ready_is_503_with_each_rig_that_does_not_run(tmp_path: Path, monkeypatch) -> None:
    """A rig that cannot be built (a zed rig without a calibration) fails
    alone: the sim rig runs, /ready says which one does not and why."""
    monkeypatch.setenv(auth.TOKEN_FILE_ENV, str(tmp_path / "token"))
    config = ConfigFile(
        rigs=[rig_model("zed")(name="uav", kind="zed"), rig_model("sim")(name="sim", kind="sim")]
    )
    with TestClient(create_app(config)) as client:
        wait_until(
            lambda: client.get("/health").json()["rigs"]["sim"] == "running", 60, "sim running"
        )
        r = client.get("/ready")
    assert r.status_code == 503
    assert r.headers["retry-after"] == "1"
    body = r.json()
    assert body["ready"] is False
    assert body["rigs"]["sim"] == {"state": "running", "reason": None}
    assert body["rigs"]["uav"]["state"] == "failed"
    assert "calibration" in body["rigs"]["uav"]["reason"]
    (reason,) = body["reasons"]
    assert reason.startswith("rig 'uav' is failed: ") and "calibration" in reason


def test_ready_is_503_with_a_reason_when_no_rig_is_configured() -> None:
    """Nothing to serve (the last rig removed over HTTP) is not ready, and an
    orchestrator is told why."""
    app = create_app(ConfigFile(rigs=[rig_model("sim")(name="sim", kind="sim")]))
    with TestClient(app) as client:
        client.headers["Authorization"] = f"Bearer {app.state.token}"
        assert client.delete("/rigs/sim").status_code == 200
        r = client.get("/ready")
    assert r.status_code == 503
    assert r.json() == {"ready": False, "rigs": {}, "reasons": ["no rigs configured"]}


def test_ready_is_503_before_the_rigs_start(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv(auth.TOKEN_FILE_ENV, str(tmp_path / "token"))
    client = TestClient(create_app())  # no lifespan: the rig never starts
    r = client.get("/ready")
    assert r.status_code == 503
    assert r.json()["ready"] is False and r.json()["rigs"]["sim"]["state"] != "running"


# -- links and HEAD ------------------------------------------------------------------


def test_index_links_are_paths_whatever_the_host_header(service: Service) -> None:
    r = service.client.get("/", headers={"Host": "evil.example:666"})
    assert r.status_code == 200
    links = r.json()["links"]
    assert links["health"] == "/health" and links["sim.scans"] == "/rigs/sim/scans/latest"
    assert "evil" not in r.text
    for link in links.values():
        assert link.startswith("/") and not link.startswith("//")
        # (a result route answers 503 until the rig's first result: wait for it)
        wait_until(lambda link=link: service.client.get(link).status_code == 200, 60, link)


def test_head_answers_like_get_without_a_body(service: Service) -> None:
    get = service.client.get("/openapi.json")
    head = service.client.head("/openapi.json")
    assert head.status_code == 200
    assert head.content == b""
    assert int(head.headers["content-length"]) == len(get.content)
    assert head.headers["content-type"] == get.headers["content-type"]
    # a rig's image: the pair's headers come with it
    head = service.client.head("/rigs/sim/depth/latest")
    assert (head.status_code, head.headers["content-type"], head.content) == (
        200,
        "image/png",
        b"",
    )
    assert int(head.headers["x-rigsync-seq"]) >= 0
    for path in ("/health", "/ready", "/rigs", "/rigs/sim", "/metrics", "/docs", "/"):
        assert service.client.head(path).status_code == 200, path


def test_head_keeps_get_errors(service: Service) -> None:
    assert service.client.head("/rigs/nope").status_code == 404
    assert service.client.head("/no-such-page").status_code == 404
    assert service.client.head("/rigs/sim/scans/latest?wait=maybe").status_code == 422


def test_head_of_an_endless_stream_returns_at_once(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv(auth.TOKEN_FILE_ENV, str(tmp_path / "token"))
    made = []

    async def endless() -> Iterator[bytes]:
        for i in range(10_000):  # bounded, so a broken HEAD fails instead of hanging
            made.append(i)
            yield b"--frame\r\n"

    router = APIRouter()

    @router.get("/probe/stream")
    def stream() -> StreamingResponse:
        return StreamingResponse(endless(), media_type="multipart/x-mixed-replace; boundary=frame")

    app = create_app()
    app.include_router(router)
    r = TestClient(app).head("/probe/stream")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("multipart/x-mixed-replace")
    assert r.content == b""
    assert len(made) < 10  # the stream was stopped after the headers


def test_head_is_not_added_where_get_is_not(service: Service) -> None:
    """A POST-only route answers HEAD as it answers GET: 405."""
    paths = service.client.get("/openapi.json").json()["paths"]
    post_only = [p for p, ops in paths.items() if "post" in ops and "get" not in ops]
    for path in post_only:
        concrete = re.sub(r"\{[^}]+\}", "sim", path)
        assert service.client.head(concrete).status_code == 405, path


# -- documentation -------------------------------------------------------------------


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_assets_are_local_and_load(service: Service, page: str) -> None:
    r = service.client.get(page)
    assert r.status_code == 200
    urls = re.findall(r"""(?:src|href|spec-url)\s*=\s*["']([^"']+)["']""", r.text)
    urls += re.findall(r"""url:\s*['"]([^'"]+)['"]""", r.text)  # the schema's
    assets = [u for u in urls if u.endswith((".js", ".css"))]
    assert any(u.endswith(".js") for u in assets), urls
    assert "http://" not in r.text.replace(f"127.0.0.1:{service.port}", "")
    assert "https://" not in r.text and "fonts.googleapis" not in r.text
    for url in urls:
        assert url.startswith("/") and not url.startswith("//"), url
        loaded = service.client.get(url)
        assert loaded.status_code == 200, url
        if url.endswith(".js"):
            assert "javascript" in loaded.headers["content-type"]
            assert len(loaded.content) > 100_000, url  # the bundle, not a stub
        if url.endswith(".css"):
            assert loaded.headers["content-type"].startswith("text/css")
    assert "/openapi.json" in urls


def test_service_routes_document_their_answers(service: Service) -> None:
    paths = service.client.get("/openapi.json").json()["paths"]
    for path in ("/", "/health", "/ready"):
        ok = paths[path]["get"]["responses"]["200"]
        assert "$ref" in ok["content"]["application/json"]["schema"], path
    ready = paths["/ready"]["get"]["responses"]
    assert ready["503"]["content"]["application/json"]["schema"]["$ref"].endswith("/Ready")


# -- the token printed once ----------------------------------------------------------


def test_generated_token_is_printed_on_the_first_start_only(
    service: Service, token_file: Path
) -> None:
    token = token_file.read_text().strip()
    assert (token_file.stat().st_mode & 0o777) == 0o600
    assert service.output.count(token) == 1
    assert str(token_file) in service.output
    # a second start with the same file
    again = fresh(token_file)
    try:
        again.wait(listening, "rigsync serve listening")
        wait_until(lambda: "serving" in again.output, 30, "the start-up lines")
        assert token_file.read_text().strip() == token  # reused, not replaced
        assert token not in again.output
        assert "token" not in again.output.lower()
    finally:
        again.stop()

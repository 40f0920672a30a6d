"""Secure by default: the token (where it comes from, how it is kept, how it
is checked), closed read access, CORS only when configured, size-limited
uploads, names that cannot reach outside a folder, and error bodies that name
the field and never leak a traceback.

The routes under test are a small probe router that uses the same
dependencies the management routes use, included into the real app."""

from __future__ import annotations

import logging
import os
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from fastapi import APIRouter, FastAPI, Request, WebSocket
from fastapi.testclient import TestClient
from pydantic import BaseModel, Field
from rigsync.rig.config import ConfigFile, ServiceConfig, default_config
from rigsync.server import auth
from rigsync.server.app import create_app, field_name
from rigsync.server.auth import RequireToken, load_token, read_limited, safe_name, shown
from starlette.testclient import WebSocketDenialResponse

from tests.conftest import free_port

FIXED = "a-fixed-token-for-tests-0123456789"


@pytest.fixture(autouse=True)
def token_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every test keeps its token file in its own folder, and no test sees a
    token from the environment unless it sets one."""
    path = tmp_path / "state" / "rigsync" / "token"
    monkeypatch.delenv(auth.TOKEN_ENV, raising=False)
    monkeypatch.setenv(auth.TOKEN_FILE_ENV, str(path))
    return path


class CameraChange(BaseModel):
    exposure_ms: float | None = Field(None, gt=0.0, le=1000.0)
    gain: int | None = Field(None, ge=0, le=100)


probe = APIRouter()


@probe.post("/probe/change")
def change(_: RequireToken) -> dict[str, bool]:
    return {"changed": True}


@probe.patch("/probe/camera")
def camera(body: CameraChange, _: RequireToken) -> dict[str, float | None]:
    return {"exposure_ms": body.exposure_ms}


@probe.put("/probe/upload")
async def upload(request: Request, _: RequireToken) -> dict[str, int]:
    return {"bytes": len(await read_limited(request, 100))}


@probe.put("/probe/upload-default")
async def upload_default(request: Request) -> dict[str, int]:
    return {"bytes": len(await read_limited(request))}


@probe.websocket("/probe/ws")
async def ws(socket: WebSocket) -> None:
    await socket.accept()
    await socket.send_text("hello")
    await socket.close()


@probe.get("/probe/fail")
def fail() -> dict[str, str]:
    raise RuntimeError("secret-internal-state 0xdeadbeef")


def app_with(service: ServiceConfig | None = None) -> FastAPI:
    config = default_config()
    if service is not None:
        config = ConfigFile(rigs=config.rigs, service=service)
    app = create_app(config)
    app.include_router(probe)
    return app


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


# -- the token -----------------------------------------------------------------------


def test_generated_token_is_0600_even_with_umask_000(token_home: Path) -> None:
    old = os.umask(0)
    try:
        token = load_token()
    finally:
        os.umask(old)
    assert token.generated and token.path == token_home
    assert stat.S_IMODE(token_home.stat().st_mode) == 0o600
    assert token_home.read_text().strip() == token.value
    assert len(token.value) >= 32
    # the temporary file of the atomic write is gone
    assert sorted(p.name for p in token_home.parent.iterdir()) == ["token"]


def test_token_is_generated_once_and_reused(token_home: Path) -> None:
    first = load_token()
    second = load_token()
    assert (first.source, second.source) == ("generated", "file")
    assert second.value == first.value
    assert not second.generated
    # a token file written by hand (an operator's choice) is used as it is
    token_home.write_text(FIXED + "\n")
    assert load_token().value == FIXED


def test_two_services_get_different_generated_tokens(tmp_path: Path, monkeypatch) -> None:
    values = set()
    for i in range(2):
        monkeypatch.setenv(auth.TOKEN_FILE_ENV, str(tmp_path / f"t{i}" / "token"))
        values.add(load_token().value)
    assert len(values) == 2


def test_environment_beats_config_beats_file(token_home: Path, monkeypatch) -> None:
    token_home.parent.mkdir(parents=True)
    token_home.write_text("from-the-file-0123456789\n")
    assert load_token().source == "file"
    assert load_token(FIXED) == auth.Token(FIXED, "config")
    monkeypatch.setenv(auth.TOKEN_ENV, "from-the-environment-0123")
    assert load_token(FIXED) == auth.Token("from-the-environment-0123", "env")


def test_a_short_token_is_refused_naming_where_it_came_from(monkeypatch) -> None:
    monkeypatch.setenv(auth.TOKEN_ENV, "short")
    with pytest.raises(ValueError, match=r"RIGSYNC_TOKEN.*at least 16.*got 5") as info:
        load_token()
    assert "short" not in str(info.value)  # a secret is not echoed


def test_state_dir_follows_xdg_then_home(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv(auth.TOKEN_FILE_ENV)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    assert auth.token_file() == tmp_path / "xdg" / "rigsync" / "token"
    monkeypatch.delenv("XDG_STATE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert auth.token_file() == tmp_path / "home" / ".local" / "state" / "rigsync" / "token"


def test_the_comparison_is_hmac_compare_digest(monkeypatch) -> None:
    """Constant time: the comparison goes through hmac.compare_digest."""
    calls = []
    real = auth.hmac.compare_digest

    def spy(a: bytes, b: bytes) -> bool:
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(auth.hmac, "compare_digest", spy)
    assert auth.token_matches(FIXED, FIXED)
    assert not auth.token_matches(FIXED[:-1] + "x", FIXED)
    assert not auth.token_matches(None, FIXED)
    assert len(calls) == 2


# -- mutating routes -----------------------------------------------------------------


@pytest.mark.parametrize(
    "headers, why",
    [
        ({}, "got none"),
        (bearer("wrong-token-0123456789"), "wrong"),
        ({"Authorization": f"Basic {FIXED}"}, "got none"),
        ({"Authorization": "Bearer"}, "got none"),
        (bearer(FIXED + "x"), "wrong"),
        (bearer(FIXED[:-1]), "wrong"),
    ],
)
def test_mutating_route_needs_the_token(headers: dict[str, str], why: str) -> None:
    client = TestClient(app_with(ServiceConfig(token=FIXED)))
    r = client.post("/probe/change", headers=headers)
    assert r.status_code == 401
    assert r.headers["www-authenticate"] == "Bearer"
    assert r.headers["content-type"] == "application/json"
    assert "Authorization" in r.json()["detail"] and why in r.json()["detail"]
    assert FIXED not in r.text


def test_mutating_route_answers_with_the_token() -> None:
    app = app_with()
    client = TestClient(app)
    assert client.post("/probe/change", headers=bearer(app.state.token)).json() == {"changed": True}


def test_read_routes_are_open_by_default_and_closed_by_config() -> None:
    open_client = TestClient(app_with())
    assert open_client.get("/health").status_code == 200
    app = app_with(ServiceConfig(read_only_open=False, token=FIXED))
    closed = TestClient(app)
    for path in ("/health", "/rigs", "/", "/ready"):
        r = closed.get(path)
        assert r.status_code == 401, path
        assert r.headers["www-authenticate"] == "Bearer"
        assert closed.get(path, headers=bearer("wrong-token-0123456789")).status_code == 401
    assert closed.get("/health", headers=bearer(FIXED)).status_code == 200
    # the documentation stays readable: it holds no rig data
    assert closed.get("/docs").status_code == 200


def test_closed_reads_cover_websockets() -> None:
    client = TestClient(app_with(ServiceConfig(read_only_open=False, token=FIXED)))
    with pytest.raises(WebSocketDenialResponse) as info, client.websocket_connect("/probe/ws"):
        pass
    assert info.value.status_code == 401
    with client.websocket_connect("/probe/ws", headers=bearer(FIXED)) as socket:
        assert socket.receive_text() == "hello"
    with TestClient(app_with()).websocket_connect("/probe/ws") as socket:  # open by default
        assert socket.receive_text() == "hello"


def test_a_read_cookie_opens_a_closed_service_to_reading_only() -> None:
    """The dashboard's way in: images and WebSockets cannot carry a header."""
    client = TestClient(app_with(ServiceConfig(read_only_open=False, token=FIXED)))
    assert client.post("/session").status_code == 401  # the cookie costs the token
    assert client.post("/session", headers=bearer("wrong-token-0123456789")).status_code == 401
    r = client.post("/session", headers=bearer(FIXED))
    assert r.status_code == 204
    attrs = [a.strip().lower() for a in r.headers["set-cookie"].split(";")]
    assert attrs[0].startswith("rigsync_read=") and {"httponly", "samesite=strict"} <= set(attrs)
    assert not any(a.startswith(("max-age", "expires")) for a in attrs)  # the session only
    value = client.cookies["rigsync_read"]
    assert FIXED not in value and len(value) >= 32  # derived from the token, not the token
    assert client.get("/rigs").status_code == 200
    with client.websocket_connect("/probe/ws") as socket:
        assert socket.receive_text() == "hello"
    # reading only: a change still needs the header
    refused = client.post("/probe/change")
    assert refused.status_code == 401 and "Bearer" in refused.json()["detail"]
    assert client.post("/probe/change", headers=bearer(FIXED)).status_code == 200
    # another service's cookie (another token) is refused, saying so
    other = TestClient(app_with(ServiceConfig(read_only_open=False, token=FIXED[::-1])))
    other.cookies.set("rigsync_read", value)
    r = other.get("/rigs")
    assert r.status_code == 401 and "rigsync_read cookie" in r.json()["detail"]
    # the page and its files are public (they hold no rig data); the JSON index is not
    assert other.get("/", headers={"Accept": "text/html"}).status_code == 200
    assert other.get("/static/dashboard.js").status_code == 200
    fresh = TestClient(other.app)
    assert fresh.get("/", headers={"Accept": "application/json"}).status_code == 401
    # DELETE /session forgets it
    gone = client.delete("/session")
    assert gone.status_code == 204 and "rigsync_read" not in client.cookies
    assert client.get("/rigs").status_code == 401


# -- CORS ----------------------------------------------------------------------------


def preflight(client: TestClient, origin: str) -> httpx.Response:
    return client.options(
        "/probe/change",
        headers={
            "Origin": origin,
            "Access-Control-Request-Method": "POST",
            "Access-Control-Request-Headers": "authorization",
        },
    )


def test_no_cors_headers_by_default() -> None:
    client = TestClient(app_with())
    r = client.get("/health", headers={"Origin": "http://evil.example"})
    assert r.status_code == 200
    assert not [h for h in r.headers if h.lower().startswith("access-control-")]
    r = preflight(client, "http://evil.example")
    assert "access-control-allow-origin" not in r.headers


def test_cors_for_configured_origins_only() -> None:
    ok = "http://localhost:3000"
    client = TestClient(app_with(ServiceConfig(cors_origins=[ok])))
    r = client.get("/health", headers={"Origin": ok})
    assert r.headers["access-control-allow-origin"] == ok
    r = preflight(client, ok)
    assert r.status_code == 200
    assert r.headers["access-control-allow-origin"] == ok
    assert "authorization" in r.headers["access-control-allow-headers"].lower()
    other = client.get("/health", headers={"Origin": "http://evil.example"})
    assert "access-control-allow-origin" not in other.headers


# -- uploads -------------------------------------------------------------------------


def test_upload_over_the_limit_is_413_with_a_json_body() -> None:
    app = app_with()
    client = TestClient(app)
    headers = bearer(app.state.token)
    assert client.put("/probe/upload", content=b"x" * 100, headers=headers).json() == {"bytes": 100}
    r = client.put("/probe/upload", content=b"x" * 101, headers=headers)
    assert r.status_code == 413
    assert "at most 100 bytes" in r.json()["detail"] and "101" in r.json()["detail"]


def test_chunked_upload_is_counted_as_it_arrives() -> None:
    app = app_with()
    client = TestClient(app)

    def body() -> Iterator[bytes]:
        for _ in range(50):
            yield b"y" * 10

    r = client.put("/probe/upload", content=body(), headers=bearer(app.state.token))
    assert r.status_code == 413
    assert "at most 100 bytes" in r.json()["detail"]


def test_upload_limit_comes_from_the_config() -> None:
    client = TestClient(app_with(ServiceConfig(max_upload_bytes=10)))
    assert client.put("/probe/upload-default", content=b"z" * 10).json() == {"bytes": 10}
    assert client.put("/probe/upload-default", content=b"z" * 11).status_code == 413


# -- names ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name",
    ["../etc", "..", "a/b", "a\\b", "", ".hidden", "x" * 65, "nul\x00", "Upper", "-lead", "a b"],
)
def test_unsafe_names_are_refused(name: str) -> None:
    with pytest.raises(ValueError, match="rig: expected 1 to 64 of a-z"):
        safe_name(name, "rig")


@pytest.mark.parametrize("name", ["sim", "left-2", "0", "x" * 64])
def test_safe_names_pass(name: str) -> None:
    assert safe_name(name) == name


def test_shown_cuts_and_escapes() -> None:
    long = "y" * 100_000
    text = shown(long)
    assert len(text) < 120 and "100000 characters" in text
    assert shown("a\nb\x00") == "'a\\\\nb\\\\x00'"
    assert "\n" not in shown("a\nb")


# -- error bodies --------------------------------------------------------------------


def test_422_names_the_field() -> None:
    app = app_with()
    client = TestClient(app)
    r = client.patch("/probe/camera", json={"exposure_ms": -1}, headers=bearer(app.state.token))
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err["field"] == "exposure_ms"
    assert "greater than 0" in err["message"] and "-1" in err["message"]
    assert err["loc"] == ["body", "exposure_ms"]  # FastAPI's own shape is kept
    r = client.patch(
        "/probe/camera", json={"exposure_ms": 1, "gain": "lots"}, headers=bearer(app.state.token)
    )
    assert [e["field"] for e in r.json()["detail"]] == ["gain"]


def test_422_for_bad_json_and_query_values() -> None:
    app = app_with()
    client = TestClient(app)
    r = client.patch(
        "/probe/camera",
        content=b"{not json",
        headers={**bearer(app.state.token), "Content-Type": "application/json"},
    )
    assert r.status_code == 422
    assert r.json()["detail"][0]["field"] == "body"
    assert "expected JSON" in r.json()["detail"][0]["message"]
    r = client.get("/rigs/sim/scans/latest", params={"wait": "maybe"})
    assert r.status_code == 422
    assert [e["field"] for e in r.json()["detail"]] == ["wait"]


def test_422_does_not_echo_a_long_value() -> None:
    app = app_with()
    client = TestClient(app)
    r = client.patch("/probe/camera", json={"gain": "g" * 50_000}, headers=bearer(app.state.token))
    assert r.status_code == 422
    assert len(r.content) < 2_000
    assert "50002 characters" in r.json()["detail"][0]["message"]


def test_500_has_no_traceback(caplog: pytest.LogCaptureFixture) -> None:
    client = TestClient(app_with(), raise_server_exceptions=False)
    with caplog.at_level(logging.ERROR, logger="rigsync.server.app"):
        r = client.get("/probe/fail")
    assert r.status_code == 500
    assert r.json() == {"detail": "internal error"}
    assert "secret-internal-state" not in r.text and "Traceback" not in r.text
    # the operator still finds it in the log
    assert any("secret-internal-state" in str(rec.exc_info[1]) for rec in caplog.records)


def test_unknown_rig_404_does_not_echo_a_long_name() -> None:
    client = TestClient(app_with())
    name = "q" * 5000
    r = client.get(f"/rigs/{name}")
    assert r.status_code == 404
    assert len(r.content) < 500
    assert "q" * 100 not in r.text


# -- over real HTTP ------------------------------------------------------------------

SERVER = """
import sys, uvicorn
sys.path.insert(0, {root!r})
from tests.server.test_security import app_with
from rigsync.rig.config import ServiceConfig
uvicorn.run(app_with(ServiceConfig(read_only_open={open})), host="127.0.0.1",
            port={port}, log_level="warning")
"""


def serve(port: int, env: dict[str, str], read_open: bool = True) -> subprocess.Popen[str]:
    root = str(Path(__file__).resolve().parents[2])
    code = SERVER.format(root=root, port=port, open=read_open)
    return subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, **env, "PYTHONUNBUFFERED": "1"},
    )


def wait_listening(proc: subprocess.Popen[str], client: httpx.Client) -> None:
    deadline = time.monotonic() + 60
    while True:
        if proc.poll() is not None:
            pytest.fail(f"server exited with {proc.returncode}:\n{proc.stdout.read()}")
        try:
            client.get("/docs")
            return
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            pytest.fail("server not listening within 60 s")
        time.sleep(0.1)


def test_real_server_auth_and_closed_reads(token_home: Path) -> None:
    port = free_port()
    proc = serve(port, {auth.TOKEN_ENV: FIXED}, read_open=False)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as client:
            wait_listening(proc, client)
            r = client.post("/probe/change")
            assert (r.status_code, r.headers["www-authenticate"]) == (401, "Bearer")
            assert client.post("/probe/change", headers=bearer("x" * 20)).status_code == 401
            assert client.post("/probe/change", headers=bearer(FIXED)).status_code == 200
            assert client.get("/health").status_code == 401
            assert client.get("/health", headers=bearer(FIXED)).status_code == 200
            r = client.get("/probe/fail", headers=bearer(FIXED))
            assert (r.status_code, r.json()) == (500, {"detail": "internal error"})
        assert not token_home.exists()  # the environment's token: nothing written
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def test_schema_documents_401_where_the_token_is_needed() -> None:
    schema = TestClient(app_with()).get("/openapi.json").json()
    change = schema["paths"]["/probe/change"]["post"]
    assert change["security"] == [{"bearer": []}]
    assert change["responses"]["401"]["headers"]["WWW-Authenticate"]
    assert schema["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
    # reading is open: a read route claims neither
    health = schema["paths"]["/health"]["get"]
    assert "401" not in health["responses"] and "security" not in health
    closed = app_with(ServiceConfig(read_only_open=False))
    schema = TestClient(closed).get("/openapi.json").json()
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            assert "401" in op["responses"], (method, path)
            assert op["security"] == [{"bearer": []}], (method, path)


def test_422_field_leaves_out_pydantic_tags() -> None:
    assert field_name(("body", "exposure_ms")) == "exposure_ms"
    assert field_name(("body", "sim", "name")) == "name"  # the tag of a rig kind
    assert field_name(("body", "rigs", 0, "sim", "matcher", "block_size")) == (
        "rigs[0].matcher.block_size"
    )
    assert field_name(("query", "wait")) == "wait"
    assert field_name(("body", "function-after[check(), float]", "gain")) == "gain"
    # a key that is no name (an empty one, one with a dot) is quoted, never empty
    assert field_name(("body", "")) == "['']"
    assert field_name(("body", "cameras", "a.b")) == "cameras['a.b']"


# -- error answers and media types in the schema -------------------------------------------

PROBLEM = {"$ref": "#/components/schemas/Problem"}
BINARY_ROUTES = {  # what each binary route answers, by the route's own format parameter
    ("get", "/rigs/{rig}/depth/latest"): {"image/png", "application/x-npy"},
    ("get", "/rigs/{rig}/disparity/latest"): {"image/png", "image/jpeg"},
    ("get", "/rigs/{rig}/images/{view}/latest"): {"image/png", "image/jpeg"},
    ("get", "/rigs/{rig}/cloud/latest"): {"application/x-ply", "application/x-npy"},
    ("get", "/rigs/{rig}/stream/{view}.mjpg"): {"multipart/x-mixed-replace"},
}
TEXT_ROUTES = {
    ("get", "/rigs/{rig}/calibration"): {"application/yaml"},
    ("get", "/rigs/{rig}/events"): {"text/event-stream"},
    ("get", "/metrics"): {"text/plain"},
}


def needs_token(route) -> bool:
    """Whether the route's handler (or a dependency of it) asks for the token."""
    pending, seen = [route.dependant], set()
    while pending:
        dep = pending.pop()
        if dep.call is auth.require_token:
            return True
        seen.add(id(dep))
        pending += [d for d in dep.dependencies if id(d) not in seen]
    return False


def test_every_error_a_route_can_answer_is_documented_with_the_error_body() -> None:
    from fastapi.routing import APIRoute
    from rigsync.server import routes

    schema = TestClient(create_app()).get("/openapi.json").json()
    checked = 0
    # every router of the app, the service's own too (/, /health, /ready; the
    # dashboard's static files are left out of the schema)
    walked = [getattr(routes, name) for name in routes.__all__]
    for route in [r for router in walked for r in router.routes]:
        if not isinstance(route, APIRoute) or not route.include_in_schema:
            continue
        for method in route.methods - {"HEAD"}:
            op = schema["paths"][route.path][method.lower()]
            responses = op["responses"]
            where = (method, route.path)
            if "{rig}" in route.path:  # looked up by name: 404 for an unknown one
                assert responses["404"]["content"]["application/json"]["schema"] == PROBLEM, where
            if needs_token(route):
                assert "application/json" in responses["401"]["content"], where
                assert "WWW-Authenticate" in responses["401"]["headers"], where
            has_input = route.dependant.path_params or route.dependant.query_params
            if has_input or route.dependant.body_params:
                # the service's own 422 (field, message), not FastAPI's loc/msg list
                assert responses["422"]["content"]["application/json"]["schema"] == PROBLEM, where
            for code, answer in responses.items():
                if code.startswith("4") and code != "401":
                    assert answer["content"]["application/json"]["schema"] == PROBLEM, (where, code)
            checked += 1
    assert checked >= 25  # every router's routes were walked
    manage_put = schema["paths"]["/rigs/{rig}/calibration"]["put"]["responses"]
    assert {"401", "404", "409", "413", "422"} <= set(manage_put)
    assert "409" in schema["paths"]["/rigs"]["post"]["responses"]
    problem = schema["components"]["schemas"]["Problem"]["properties"]["detail"]["anyOf"]
    assert {"$ref": "#/components/schemas/FieldError"} in [a.get("items") for a in problem]


def test_binary_and_text_routes_declare_their_media_types() -> None:
    schema = TestClient(create_app()).get("/openapi.json").json()
    for table, body in (
        (BINARY_ROUTES, {"type": "string", "format": "binary"}),
        (TEXT_ROUTES, None),
    ):
        for (method, path), wanted in table.items():
            content = schema["paths"][path][method]["responses"]["200"]["content"]
            assert {m.split(";")[0] for m in content} == wanted, path
            for media in content.values():
                if body is not None:
                    assert media["schema"] == body, path
                else:
                    assert media["schema"]["type"] == "string", path

"""Limits on request bodies, held before any route reads one (server/limits.py):
an unauthenticated change is refused before its body is read, a body over the
cap is refused by its Content-Length or as it arrives, and a body that stops
arriving is answered 408 instead of holding a worker. Driven over raw sockets
against a real uvicorn, since what matters is what the server reads (an ASGI
test client hands the app the whole body at once)."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator

import pytest
import uvicorn
from fastapi import FastAPI
from pydantic import BaseModel
from rigsync.server.auth import RequireToken
from rigsync.server.limits import BodyLimits, upload

from tests.conftest import free_port
from tests.serving import serve
from tests.waiting import wait_until

pytestmark = pytest.mark.integration

TOKEN = "limits-test-token-0123456789abcdef"
CAP = 1000
UPLOAD_CAP = 5000
TIMEOUT_S = 0.5
ANSWER_S = 30.0  # the most an answer is waited for on a loaded machine


class Change(BaseModel):
    value: str


def small_app() -> FastAPI:
    app = FastAPI()
    app.state.token = TOKEN

    @app.patch("/change")
    def change(body: Change, _: RequireToken) -> dict[str, int]:
        return {"length": len(body.value)}

    @app.post("/open")
    def open_route(body: Change) -> dict[str, int]:
        return {"length": len(body.value)}

    @app.put("/upload")
    @upload
    async def put_upload(body: Change, _: RequireToken) -> dict[str, int]:
        return {"length": len(body.value)}

    app.add_middleware(
        BodyLimits, max_body_bytes=CAP, max_upload_bytes=UPLOAD_CAP, body_timeout_s=TIMEOUT_S
    )
    return app


@pytest.fixture(scope="module")
def port() -> Iterator[int]:
    chosen = free_port()
    server = uvicorn.Server(
        uvicorn.Config(small_app(), host="127.0.0.1", port=chosen, log_level="warning")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    wait_until(lambda: server.started, ANSWER_S, "uvicorn to listen")
    yield chosen
    server.should_exit = True
    thread.join(ANSWER_S)


def head(method: str, path: str, length: int | None, token: str | None = TOKEN) -> bytes:
    lines = [f"{method} {path} HTTP/1.1", "Host: test", "Content-Type: application/json"]
    if token is not None:
        lines.append(f"Authorization: Bearer {token}")
    lines.append(
        f"Content-Length: {length}" if length is not None else "Transfer-Encoding: chunked"
    )
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def answer(sock: socket.socket) -> tuple[int, dict]:
    """The status and JSON body of the one response on ``sock``."""
    sock.settimeout(ANSWER_S)
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        assert chunk, f"connection closed after {data!r}"
        data += chunk
    top, _, rest = data.partition(b"\r\n\r\n")
    headers = dict(
        line.split(": ", 1) for line in top.decode("latin-1").split("\r\n")[1:] if ": " in line
    )
    length = int({k.lower(): v for k, v in headers.items()}["content-length"])
    while len(rest) < length:
        chunk = sock.recv(65536)
        assert chunk, "connection closed inside the body"
        rest += chunk
    return int(top.split()[1]), json.loads(rest[:length])


def body(value: str) -> bytes:
    return json.dumps({"value": value}).encode()


def test_a_change_within_the_cap_is_answered(port: int) -> None:
    with socket.create_connection(("127.0.0.1", port)) as sock:
        data = body("x" * 100)
        sock.sendall(head("PATCH", "/change", len(data)) + data)
        assert answer(sock) == (200, {"length": 100})


@pytest.mark.parametrize("token", [None, "a-wrong-token-0123456789"], ids=["none", "wrong"])
def test_an_unauthenticated_change_is_refused_before_its_body_is_read(
    port: int, token: str | None
) -> None:
    """200 MB announced and not one byte sent: a server that read the body
    first would answer 408 after the timeout, not 401."""
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.sendall(head("PATCH", "/change", 200_000_000, token=token))
        status, doc = answer(sock)
    assert status == 401 and "Authorization" in doc["detail"]


def test_a_content_length_over_the_cap_is_refused_before_reading(port: int) -> None:
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.sendall(head("PATCH", "/change", CAP + 1))  # and no body
        status, doc = answer(sock)
    assert status == 413 and f"at most {CAP} bytes" in doc["detail"], doc


def test_a_chunked_body_is_refused_once_it_passes_the_cap(port: int) -> None:
    """Chunks past the cap and no end chunk: the server must refuse on what
    it counted, not wait for the body's end. (Nothing more is sent after, so
    the answer is not lost to a reset of a connection the server closed.)"""
    data = body("y" * (CAP + 200))
    chunks = b"".join(
        f"{len(data[i : i + 100]):x}\r\n".encode() + data[i : i + 100] + b"\r\n"
        for i in range(0, len(data), 100)
    )
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.sendall(head("PATCH", "/change", None) + chunks)
        status, doc = answer(sock)
    assert status == 413 and f"at most {CAP} bytes" in doc["detail"], doc


def test_an_upload_route_has_the_larger_cap(port: int) -> None:
    data = body("z" * (2 * CAP))
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.sendall(head("PUT", "/upload", len(data)) + data)
        assert answer(sock) == (200, {"length": 2 * CAP})
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.sendall(head("PUT", "/upload", UPLOAD_CAP + 1))
        assert answer(sock)[0] == 413


def test_an_open_route_is_capped_too(port: int) -> None:
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.sendall(head("POST", "/open", CAP + 1, token=None))
        assert answer(sock)[0] == 413


def test_a_body_shorter_than_its_content_length_is_answered_408(port: int) -> None:
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.sendall(head("PATCH", "/change", 500) + b'{"value": "')
        started = time.monotonic()
        status, doc = answer(sock)
        waited = time.monotonic() - started
    assert status == 408 and "11 bytes arrived" in doc["detail"], doc
    assert waited >= TIMEOUT_S  # it did wait for the rest, as long as it was told


def rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise AssertionError("no VmRSS")


def test_the_real_service_does_not_read_an_unauthenticated_64_mb_body() -> None:
    """64 MB sent to PATCH /rigs/sim/camera without the token: the service
    answers 401 at the headers and its memory does not grow by the body."""
    with serve(rate_hz=2.0, small=True) as service:
        before = rss_kib(service.pid)
        with socket.create_connection(("127.0.0.1", service.port)) as sock:
            sock.sendall(head("PATCH", "/rigs/sim/camera", 64 << 20, token=None))
            status, _ = answer(sock)
            sent = 0
            chunk = b"x" * (1 << 20)
            try:  # the rest of the body, into a connection the server has closed
                while sent < 64 << 20:
                    sock.sendall(chunk)
                    sent += len(chunk)
            except OSError:
                pass
        grown_mib = (rss_kib(service.pid) - before) / 1024
    assert status == 401
    assert grown_mib < 16, f"the service grew by {grown_mib:.0f} MiB"

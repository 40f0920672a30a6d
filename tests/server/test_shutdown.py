"""Stopping ``rigsync serve`` with clients connected: an MJPEG stream, an
event stream, a long poll and a WebSocket. Each ends on the signal instead of
holding the service for uvicorn's graceful timeout (after which uvicorn
cancelled them, logging ``Exception in ASGI application`` and answering the
long poll 500): the streams' bodies end, the long poll answers 503, the
WebSocket is closed with 1012, and the service exits 0 on SIGINT and SIGTERM
alike."""

from __future__ import annotations

import asyncio
import signal
import threading

import httpx
import pytest
import websockets

from tests.serving import serve
from tests.waiting import wait_until

pytestmark = pytest.mark.integration

WAIT_S = 60.0  # the most any one step is waited for on a loaded machine


class Reader(threading.Thread):
    """One streaming client on a thread: reads until the server ends the body
    (``ended``), keeping the first chunk (``started``) and any error."""

    def __init__(self, client: httpx.Client, path: str) -> None:
        super().__init__(daemon=True)
        self.client, self.path = client, path
        self.started = threading.Event()
        self.ended = threading.Event()
        self.status: int | None = None
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            with self.client.stream("GET", self.path) as resp:
                self.status = resp.status_code
                for _ in resp.iter_raw():
                    self.started.set()
        except BaseException as exc:  # what the test reports
            self.error = exc
        finally:
            self.ended.set()


class LongPoll(threading.Thread):
    def __init__(self, client: httpx.Client, path: str) -> None:
        super().__init__(daemon=True)
        self.client, self.path = client, path
        self.response: httpx.Response | None = None
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self.response = self.client.get(self.path)
        except BaseException as exc:
            self.error = exc


def sink_names(client: httpx.Client) -> set[str]:
    return {s["name"] for s in client.get("/rigs/sim").json()["sinks"]}


async def ws_until_closed(url: str, opened: threading.Event) -> int | None:
    async with websockets.connect(url) as ws:
        await ws.send('{"topics": ["scans"]}')
        await ws.recv()
        opened.set()
        try:
            while True:
                await ws.recv()
        except websockets.ConnectionClosed as closed:
            return closed.rcvd.code if closed.rcvd else None


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_open_streams_end_on_the_signal_and_the_service_exits_0(sig: signal.Signals) -> None:
    with serve(rate_hz=5.0, small=True) as service:
        streams = httpx.Client(base_url=service.url, timeout=WAIT_S)
        mjpeg = Reader(streams, "/rigs/sim/stream/left.mjpg")
        events = Reader(streams, "/rigs/sim/events")
        poll = LongPoll(
            httpx.Client(base_url=service.url, timeout=WAIT_S),
            "/rigs/sim/scans/latest?wait=true&after=1000000000&timeout_s=30",
        )
        for client in (mjpeg, events, poll):
            client.start()
        ws_opened = threading.Event()
        ws_code: list[int | None] = []
        ws_thread = threading.Thread(
            target=lambda: ws_code.append(
                asyncio.run(
                    ws_until_closed(f"ws://127.0.0.1:{service.port}/rigs/sim/ws", ws_opened)
                )
            ),
            daemon=True,
        )
        ws_thread.start()
        for what, ready in (
            ("the MJPEG stream's first part", mjpeg.started),
            ("the event stream's first event", events.started),
            ("the WebSocket's first message", ws_opened),
        ):
            assert ready.wait(WAIT_S), what
        # the long poll registers as the rig's http-waiters sink before it waits
        wait_until(lambda: "http-waiters" in sink_names(service.client), WAIT_S, "the long poll")

        service.proc.send_signal(sig)
        # much less than WAIT_S in fact; the output below shows that nobody was
        # cancelled at uvicorn's graceful timeout
        code = service.proc.wait(timeout=WAIT_S)
        for client in (mjpeg, events):
            assert client.ended.wait(WAIT_S), client.path
            assert client.status == 200 and client.error is None, (client.path, client.error)
        poll.join(WAIT_S)
        ws_thread.join(WAIT_S)
        service._reader.join(timeout=10)
        output = service.output
    assert code == 0, output
    assert poll.error is None and poll.response is not None, poll.error
    assert poll.response.status_code == 503, poll.response.text
    assert "stopping" in poll.response.json()["detail"]
    assert ws_code == [1012]
    for text in ("Traceback", "Exception in ASGI application", "CancelledError"):
        assert text not in output, output

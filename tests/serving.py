"""``rigsync serve`` as a user runs it, for the tests that need the real thing:
a subprocess (uvicorn, its own threads and memory) on a free port, given a
config file and environment, waited on until it answers what the test needs
(by default the first scan of the sim rig).

``rate_hz`` runs the built-in sim rig at another trigger rate (a config file
of its own, in a temporary folder): a test that needs results, not 20 of them
a second, leaves the CPU to the tests beside it, since each pair costs a
full depth pipeline; ``small`` runs it at 376x240 too, where the test asks
nothing of the images' size.

Its output is read as it comes by a thread of its own, so a chatty service
never blocks on a full pipe, and a service that exits early fails the test
with what it said. Unless the test names one, the service gets a fixed token
(``RIGSYNC_TOKEN``), so no generated token lands in a user's state folder.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest

from tests.conftest import free_port
from tests.waiting import wait_until

TOKEN = "serving-test-token-0123456789abcdef"
START_S = 60.0  # a loaded two-core machine takes seconds to import and start a rig

Check = Callable[[httpx.Client], bool]


def first_scan(rig: str = "sim") -> Check:
    """Ready once ``rig`` answers a scan (a pair went through the pipeline)."""
    return lambda client: client.get(f"/rigs/{rig}/scans/latest").status_code == 200


def processed(at_least: int, rig: str = "sim") -> Check:
    """Ready once ``rig`` has processed ``at_least`` pairs."""

    def check(client: httpx.Client) -> bool:
        resp = client.get(f"/rigs/{rig}")
        return resp.status_code == 200 and resp.json()["health"]["runtime"]["processed"] >= at_least

    return check


def listening(client: httpx.Client) -> bool:
    """Ready once the service answers at all (its documentation page)."""
    return client.get("/docs").status_code == 200


class Service:
    """One ``rigsync serve`` process: ``url``, ``client`` (with the token as
    its bearer, unless ``token`` is None), ``output`` so far, ``pid``."""

    def __init__(
        self,
        config: Path | None = None,
        env: Mapping[str, str | None] | None = None,
        token: str | None = TOKEN,
        timeout_s: float = 10.0,
        rate_hz: float | None = None,
        small: bool = False,
        args: list[str] | None = None,
    ) -> None:
        self._folder: tempfile.TemporaryDirectory[str] | None = None
        if rate_hz is not None:
            assert config is None, "rate_hz is the built-in sim rig's; a config file has its own"
            self._folder = tempfile.TemporaryDirectory(prefix="rigsync-serve-")
            config = Path(self._folder.name) / "rigs.yaml"
            config.write_text(sim_at(rate_hz, small=small))
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.token = token
        full = {**os.environ, "PYTHONUNBUFFERED": "1"}
        if token is not None:
            full["RIGSYNC_TOKEN"] = token
        for key, value in (env or {}).items():  # None removes a variable
            if value is None:
                full.pop(key, None)
            else:
                full[key] = value
        extra = list(args or [])
        args = ["--port", str(self.port), "--log-level", "warning", *extra]
        if config is not None:
            args += ["--config", str(config)]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rigsync.cli.main", "serve", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=full,
        )
        self.pid = self.proc.pid
        self._lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        headers = {"Authorization": f"Bearer {token}"} if token is not None else {}
        self.client = httpx.Client(base_url=self.url, timeout=timeout_s, headers=headers)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for text in self.proc.stdout:
            self._lines.append(text)

    @property
    def output(self) -> str:
        return "".join(self._lines)

    def wait(self, until: Check, what: str, timeout_s: float = START_S) -> None:
        """Poll ``until`` (transport errors: not yet) until it says yes; fail
        with the service's output if it exits first."""

        def ready() -> bool:
            if self.proc.poll() is not None:
                self._reader.join(timeout=5)
                pytest.fail(f"rigsync serve exited with {self.proc.returncode}:\n{self.output}")
            try:
                return until(self.client)
            except httpx.TransportError:
                return False

        wait_until(ready, timeout_s, what, poll=0.1)

    def stop(self) -> None:
        self.client.close()
        stop_process(self.proc)
        self._reader.join(timeout=5)
        if self._folder is not None:
            self._folder.cleanup()


def stop_process(proc: subprocess.Popen[str]) -> None:
    """SIGTERM, and SIGKILL if it has not exited 20 s later."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def sim_at(rate_hz: float, *, small: bool = False) -> str:
    """A config file's text: the built-in sim rig, triggered at ``rate_hz``;
    ``small``: at 376x240 without supersampling, a sixteenth of the render and
    a quarter of the matching, for tests that need results but not their size."""
    trigger = f'{{port: "sim://", rate_hz: {rate_hz}}}'
    text = f"rigs:\n  - kind: sim\n    name: sim\n    trigger: {trigger}\n"
    if small:
        text += "    cameras: {width: 376, height: 240}\n    sim: {supersample: 1}\n"
    return text


@contextmanager
def serve(
    config: Path | None = None,
    *,
    env: Mapping[str, str | None] | None = None,
    token: str | None = TOKEN,
    until: Check | None = None,
    what: str = "a first scan from the sim rig",
    timeout_s: float = 10.0,
    rate_hz: float | None = None,
    small: bool = False,
    args: list[str] | None = None,
) -> Iterator[Service]:
    """A running ``rigsync serve`` (``--config config``, or the built-in sim
    rig, at ``rate_hz`` if given), ready by ``until`` (default
    :func:`first_scan`), stopped on exit."""
    service = Service(
        config, env=env, token=token, timeout_s=timeout_s, rate_hz=rate_hz, small=small, args=args
    )
    try:
        service.wait(until or first_scan(), what)
        yield service
    finally:
        service.stop()

"""A real ``rigsync serve`` process and a real headless Chromium, for tests
(and the screenshot script) that look at the dashboard as a person would.

Chromium is Debian's (``chromium``), driven by Playwright for Python with that
executable: Playwright's own browser download is never used. Where either is
missing a test skips with the reason, except under ``CI=true``, where it fails.
"""

from __future__ import annotations

import atexit
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.conftest import require_tools

TOKEN = "dashboard-test-token-0123456789"
START_S = 60.0  # a loaded machine takes a while to render the sim's first pairs


def require_browser() -> None:
    """Chromium and Playwright, or a skip (a failure under ``CI=true``)."""
    require_tools("chromium")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError as exc:
        reason = f"needs playwright ({exc}; installed by `make test` with the test extras)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true and {reason}", pytrace=False)
        pytest.skip(reason)


def short_runtime_dir() -> str:
    """A folder of the browser's own under a short path. Chromium puts its
    singleton socket under ``TMPDIR``, and a Unix socket's path has at most
    108 bytes: a ``TMPDIR`` inside a deep checkout fails with "Socket path too
    long". Removed when the tests end."""
    for base in ("/tmp", "/var/tmp", tempfile.gettempdir()):
        if len(base) < 32 and os.path.isdir(base) and os.access(base, os.W_OK | os.X_OK):
            break
    folder = tempfile.mkdtemp(prefix="rigsync-chromium-", dir=base)
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return folder


def launch(playwright: Any) -> Any:
    """Headless Chromium from the system (root needs ``--no-sandbox``), with a
    short runtime folder of its own (:func:`short_runtime_dir`)."""
    return playwright.chromium.launch(
        executable_path=shutil.which("chromium"),
        args=["--no-sandbox"],
        env={**os.environ, "TMPDIR": short_runtime_dir()},
    )


class Service:
    """``rigsync serve`` in its own process on ``port``, with a known token;
    :meth:`stop` and :meth:`start` again restart it on the same port."""

    def __init__(self, port: int, config: Path | None = None) -> None:
        self.port = port
        self.config = config
        self.proc: subprocess.Popen[str] | None = None
        self.url = f"http://127.0.0.1:{port}"
        self.client = httpx.Client(base_url=self.url, timeout=5.0)

    def start(self, wait_for_scans: bool = True) -> None:
        cmd = [sys.executable, "-m", "rigsync.cli.main", "serve", "--port", str(self.port)]
        if self.config is not None:
            cmd += ["--config", str(self.config)]
        self.proc = subprocess.Popen(
            [*cmd, "--log-level", "warning"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1", "RIGSYNC_TOKEN": TOKEN},
        )
        deadline = time.monotonic() + START_S
        path = "/rigs/sim/scans/latest" if wait_for_scans else "/health"
        while True:
            if self.proc.poll() is not None:
                out = self.proc.stdout.read() if self.proc.stdout else ""
                raise AssertionError(f"rigsync serve exited with {self.proc.returncode}:\n{out}")
            try:
                if self.client.get(path).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise AssertionError(f"GET {path} did not answer 200 within {START_S:g} s")
            time.sleep(0.2)

    def stop(self, kill: bool = False) -> None:
        """End the process (``kill``: at once, as a crash or a power cut would)."""
        if self.proc is None:
            return
        if kill:
            self.proc.kill()
        else:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self.proc = None

    def close(self) -> None:
        self.stop()
        self.client.close()

    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {TOKEN}"}

    def cameras(self, rig: str = "sim") -> dict[str, dict[str, Any]]:
        """The cameras' settings as they report them (an empty change changes nothing)."""
        r = self.client.patch(f"/rigs/{rig}/camera", json={}, headers=self.auth())
        assert r.status_code == 200, r.text
        return r.json()["cameras"]


def decode_png(data: bytes) -> np.ndarray:
    """A screenshot as an RGB array."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None, "the screenshot is not a PNG"
    return img[:, :, ::-1]


def crop(img: np.ndarray, box: dict[str, float]) -> np.ndarray:
    """The pixels inside an element's bounding box (CSS pixels = screenshot
    pixels at a device scale factor of 1)."""
    x0, y0 = round(box["x"]), round(box["y"])
    return img[y0 : y0 + round(box["height"]), x0 : x0 + round(box["width"])]


def near_colour(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> np.ndarray:
    """Where ``img`` has ``rgb`` within ``tol`` per channel (antialiasing blends edges)."""
    return (np.abs(img.astype(np.int16) - np.array(rgb, np.int16)) <= tol).all(axis=-1)

"""Shared test helpers.

Hardware-simulation tests need Debian packages (avr-gcc, simavr) that
``make test`` installs when it can. Where they are missing such a test skips
with the reason, except under ``CI=true``, where a missing tool is a failure:
CI must never pass by skipping.
"""

from __future__ import annotations

import os
import shutil
import socket
from pathlib import Path

import cv2
import pytest

if os.environ.get("PYTEST_XDIST_WORKER"):
    cv2.setNumThreads(1)  # one worker per core: OpenCV's own threads would fight them


@pytest.fixture(autouse=True)
def _token_file(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every app a test builds keeps its generated token in a test folder, never
    in the user's state dir (a test that checks token files sets its own)."""
    if "RIGSYNC_TOKEN_FILE" not in os.environ:
        folder = tmp_path_factory.mktemp("token", numbered=True)
        monkeypatch.setenv("RIGSYNC_TOKEN_FILE", str(folder / "token"))


def require_tools(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if not missing:
        return
    reason = f"needs {', '.join(missing)} (installed by `make test` as root with apt)"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI=true and {reason}", pytrace=False)
    pytest.skip(reason)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- tiers --------------------------------------------------------------------------

NETWORK_ENV = "RIGSYNC_TEST_NETWORK"


def network_allowed() -> bool:
    """Tests marked ``network`` (pip downloading from the package index) run
    under CI=true or RIGSYNC_TEST_NETWORK=1; elsewhere they are deselected."""
    return os.environ.get("CI", "").lower() == "true" or os.environ.get(NETWORK_ENV) == "1"


#: folders whose every test starts a server (in a subprocess or in-process with its
#: rigs), a simulator or the compiled fake SDK
INTEGRATION_FOLDERS = ("hil", "firmware", "server", "client", os.path.join("drivers", "ueye"))
#: a module that imports one of these starts a server, a browser or a subprocess
INTEGRATION_IMPORTS = ("subprocess", "tests.serving", "tests.server.browser", "tests.client.live")


def _integration(item: pytest.Item) -> bool:
    path = str(item.path.relative_to(Path(__file__).parent))
    if path.startswith(INTEGRATION_FOLDERS):
        return True
    module = getattr(item, "module", None)
    if module is None:
        return False
    names = vars(module)
    return any(
        getattr(value, "__name__", None) in INTEGRATION_IMPORTS
        or getattr(value, "__module__", None) in INTEGRATION_IMPORTS
        for value in names.values()
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark the integration tier (``make test-fast`` leaves it out) and leave
    out the network tests where the network is not to be used."""
    for item in items:
        if _integration(item):
            item.add_marker(pytest.mark.integration)
    if network_allowed():
        return
    offline = [i for i in items if i.get_closest_marker("network") is None]
    if len(offline) < len(items):
        config.hook.pytest_deselected(items=[i for i in items if i not in offline])
        items[:] = offline


def pytest_report_header(config: pytest.Config) -> str:
    if network_allowed():
        return "network tests: run (CI=true or RIGSYNC_TEST_NETWORK=1)"
    return f"network tests: deselected (CI=true or {NETWORK_ENV}=1 runs them)"

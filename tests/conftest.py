"""Shared test helpers.

Hardware-simulation tests need Debian packages (avr-gcc, simavr) that
``make test`` installs when it can. Where they are missing such a test skips
with the reason, except under ``CI=true``, where a missing tool is a failure:
CI must never pass by skipping.
"""

from __future__ import annotations

import collections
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


def _integration(item: pytest.Item, modules: dict[Path, bool]) -> bool:
    """Whether ``item``'s module is of the integration tier (``modules``: the
    answers so far, one per module, since every test of a module shares it)."""
    if item.path not in modules:
        path = str(item.path.relative_to(Path(__file__).parent))
        module = getattr(item, "module", None)
        modules[item.path] = path.startswith(INTEGRATION_FOLDERS) or (
            module is not None
            and any(
                getattr(value, "__name__", None) in INTEGRATION_IMPORTS
                or getattr(value, "__module__", None) in INTEGRATION_IMPORTS
                for value in vars(module).values()
            )
        )
    return modules[item.path]


def _module_fixture(item: pytest.Item) -> bool:
    """The test uses a fixture set up once per module (a server, a recorded run)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(defs and defs[-1].scope == "module" for defs in info.name2fixturedefs.values())


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark the integration tier (``make test-fast`` leaves it out); keep a
    module whose tests share a module fixture on one worker (``--dist
    loadgroup``: set up once, and what its tests count together stays in one
    process); leave out the network tests where the network is not to be used."""
    seen = collections.Counter(item.nodeid for item in items)
    modules: dict[Path, bool] = {}
    for item in items:
        if seen[item.nodeid] > 1 and not item.nodeid.endswith("]"):
            # schemathesis names each operation's test alike: workers, which know a
            # test by its node id, would run one of them
            if hasattr(item, "_id"):  # pytest 9 keeps the node id as a NodeId
                item._id = item.parent.id.child(item.name)  # type: ignore[union-attr]
            else:
                item._nodeid = f"{item.nodeid.rpartition('::')[0]}::{item.name}"
        if _integration(item, modules):
            item.add_marker(pytest.mark.integration)
        if _module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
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

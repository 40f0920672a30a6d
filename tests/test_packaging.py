"""What a user's ``pip install rigsync`` gets: every module, every command, under
``rigsync.*`` only, with the runtime dependencies alone.

The editable install of the development environment hides packaging mistakes:
the source folders are on hand whatever the wheel holds, and the test extras
are installed. So the wheel is built from a copy of the repository, installed
into a fresh virtual environment with nothing but its declared dependencies,
and run from a folder outside the repository.
"""

from __future__ import annotations

import ast
import importlib
import json
import os
import pkgutil
import shutil
import subprocess
import sys
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import typer
from rigsync.cli.main import app

REPO = Path(__file__).resolve().parents[1]
# the folders, as rigsync.*
PACKAGES = ("calibration", "cli", "client", "depth", "drivers", "rig", "server", "sync", "udev")
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())


def source_modules() -> set[str]:
    """Every module the source folders hold, by its installed name."""
    names = set()
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            names.add(".".join(("rigsync", *parts)))
    return names


def walked_modules() -> Iterator[str]:
    """Every module of the packages, found and imported as Python finds them."""

    def onerror(name: str) -> None:
        raise ImportError(f"cannot import {name}")

    for package in PACKAGES:
        pkg = importlib.import_module(f"rigsync.{package}")
        yield pkg.__name__
        for info in pkgutil.walk_packages(pkg.__path__, f"{pkg.__name__}.", onerror=onerror):
            yield info.name


def test_every_module_imports() -> None:
    found = set()
    for name in walked_modules():
        importlib.import_module(name)
        found.add(name)
    assert found == source_modules()  # the walk missed none, and found nothing else


def test_every_package_folder_is_in_the_wheel_list() -> None:
    """``[tool.setuptools] packages`` lists packages by hand (each folder maps to
    rigsync.*): a new sub-package missing there would be left out of the wheel."""
    folders = {
        ".".join(("rigsync", *init.parent.relative_to(REPO).parts))
        for package in PACKAGES
        for init in (REPO / package).rglob("__init__.py")
    }
    assert set(PYPROJECT["tool"]["setuptools"]["packages"]) == folders
    mapping = PYPROJECT["tool"]["setuptools"]["package-dir"]
    assert mapping == {f"rigsync.{p}": p for p in PACKAGES}


def imported_names() -> dict[str, str]:
    """The top-level name of every absolute import in the packages, those inside
    functions included (``import httpx`` in the one command that needs it), with a
    file that imports it; imports guarded by ``except ImportError`` are optional."""

    def guarded(node: ast.Try) -> bool:
        names = set()
        for handler in node.handlers:
            kinds = handler.type.elts if isinstance(handler.type, ast.Tuple) else [handler.type]
            names |= {k.id for k in kinds if isinstance(k, ast.Name)}
        return bool(names & {"ImportError", "ModuleNotFoundError"})

    found: dict[str, str] = {}

    def visit(node: ast.AST, where: str, optional: bool) -> None:
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            names = []
        if not optional:
            for name in names:
                found.setdefault(name.split(".")[0], where)
        try_body = node.body if isinstance(node, ast.Try) and guarded(node) else []
        for child in ast.iter_child_nodes(node):
            inside = optional or child in try_body
            visit(child, where, inside)

    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            visit(ast.parse(path.read_text(encoding="utf-8")), str(path.relative_to(REPO)), False)
    return found


def command_words() -> list[list[str]]:
    """The words of every subcommand (``["serve"]``, ...), from the command tree."""

    def walk(cmd: Any, words: list[str]) -> Iterator[list[str]]:
        if words:
            yield words
        for name, sub in getattr(cmd, "commands", {}).items():
            yield from walk(sub, [*words, name])

    return list(walk(typer.main.get_command(app), []))


# -- the wheel in a fresh environment -----------------------------------------------------

_IGNORE_NAMES = shutil.ignore_patterns(
    ".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", "*.whl"
)


def copy_ignore(folder: str, names: list[str]) -> set[str]:
    """What the copy of the repository leaves out: build outputs, caches, and
    the temporary folder where it lies inside the repository (a ``TMPDIR``
    in the checkout: the copy would otherwise copy itself without end)."""
    temp = Path(tempfile.gettempdir()).resolve()
    skip = set(_IGNORE_NAMES(folder, names))
    return skip | {name for name in names if (Path(folder) / name).resolve() == temp}


def _run(args: list[str], cwd: Path, **kwargs: Any) -> subprocess.CompletedProcess[str]:
    # the installed environment's bytecode is written as its modules are first
    # imported (the install compiles none of it), so later commands reuse it
    dropped = ("PYTHONPATH", "PYTHONHOME", "PYTHONDONTWRITEBYTECODE")
    env = {k: v for k, v in os.environ.items() if k not in dropped}
    env["COLUMNS"] = "200"
    return subprocess.run(
        args, cwd=cwd, env=env, capture_output=True, text=True, check=False, **kwargs
    )


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A virtual environment (of this interpreter) holding the wheel built from the
    repository and the runtime dependencies it declares, nothing else; returns its bin/."""
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"  # the build writes build/ and *.egg-info: not into the work tree
    shutil.copytree(REPO, src, ignore=copy_ignore)
    dist = root / "dist"
    built = _run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(dist), str(src)],
        cwd=root,
        timeout=600,
    )
    assert built.returncode == 0, built.stdout + built.stderr
    (wheel,) = dist.glob("rigsync-*.whl")
    # this interpreter's pip installs into a venv made without one (``--python``):
    # the venv then holds the wheel and its dependencies only, and is made in a
    # fraction of a second rather than the seconds ensurepip takes; the install
    # leaves bytecode to the first import (``--no-compile``), which compiles
    # only the modules used rather than every dependency's (scipy's, matplotlib's)
    venv = root / "venv"
    made = _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=root, timeout=300)
    assert made.returncode == 0, made.stderr
    bin_dir = venv / ("Scripts" if os.name == "nt" else "bin")
    done = _run(
        [
            sys.executable, "-m", "pip", "--python", str(bin_dir / "python"),
            "install", "-q", "--no-compile", str(wheel),
        ],
        cwd=root,
        timeout=900,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    return bin_dir


@pytest.mark.packaging
@pytest.mark.network  # pip installs the declared dependencies from the index
def test_the_wheel_imports_every_module(installed: Path, tmp_path: Path) -> None:
    modules = sorted(source_modules())
    code = (
        "import importlib, sys\n"
        f"for name in {modules!r}:\n"
        "    m = importlib.import_module(name)\n"
        "    assert 'site-packages' in m.__file__, (name, m.__file__)\n"
        "print(len(sys.modules))\n"
    )
    proc = _run([str(installed / "python"), "-c", code], cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.packaging
@pytest.mark.network  # pip installs the declared dependencies from the index
def test_every_import_is_a_declared_dependency(installed: Path, tmp_path: Path) -> None:
    """Each module the code imports, even only inside a function, is installed by the
    wheel's dependencies or is part of Python."""
    names = imported_names()
    assert {"numpy", "cv2", "typer", "httpx", "uvicorn"} <= set(names)  # the scan sees them
    code = (
        "import importlib.util, sys\n"
        f"names = {sorted(names)!r}\n"
        "print(' '.join(n for n in names if importlib.util.find_spec(n) is None))\n"
    )
    proc = _run([str(installed / "python"), "-c", code], cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    missing = proc.stdout.split()
    assert missing == [], {name: names[name] for name in missing}


@pytest.mark.packaging
@pytest.mark.network  # pip installs the declared dependencies from the index
def test_the_wheel_installs_nothing_generic(installed: Path, tmp_path: Path) -> None:
    """Only ``rigsync`` is importable: no top-level ``server`` or ``depth``, and none
    of the test extras."""
    for name in (*PACKAGES, "tests", "pytest", "ruff"):
        proc = _run([str(installed / "python"), "-c", f"import {name}"], cwd=tmp_path)
        assert proc.returncode != 0, name
        assert f"No module named '{name}'" in proc.stderr, (name, proc.stderr)


@pytest.mark.packaging
@pytest.mark.network  # pip installs the declared dependencies from the index
def test_the_wheels_commands_run(installed: Path, tmp_path: Path) -> None:
    rigsync = str(installed / "rigsync")
    version = _run([rigsync, "version"], cwd=tmp_path, timeout=120)
    assert version.returncode == 0, version.stderr
    assert version.stdout == f"rigsync {PYPROJECT['project']['version']}\n"
    top = _run([rigsync, "--help"], cwd=tmp_path, timeout=120)
    assert top.returncode == 0 and top.stdout.startswith("Usage: rigsync"), top.stderr
    words = command_words()
    assert {"serve", "check-config", "version", "calibrate", "depth"} <= {w[0] for w in words}
    # every subcommand's help, in one process of the installed environment (the entry
    # point is proven above; a process per command would only repeat the imports)
    helps = _run(
        [str(installed / "python"), "-c", EVERY_HELP, json.dumps(words)], cwd=tmp_path, timeout=300
    )
    assert helps.returncode == 0, helps.stderr
    for command, (code, start) in zip(words, json.loads(helps.stdout), strict=True):
        assert code == 0 and start.startswith("Usage: rigsync"), (command, code, start)


EVERY_HELP = """\
import json, sys
from typer.testing import CliRunner
from rigsync.cli.main import app
runner = CliRunner()
answers = []
for words in json.loads(sys.argv[1]):
    result = runner.invoke(app, [*words, "--help"], prog_name="rigsync")
    answers.append([result.exit_code, result.output[:200]])
print(json.dumps(answers))
"""


@pytest.mark.packaging
@pytest.mark.network  # pip installs the declared dependencies from the index
def test_the_wheel_ships_the_udev_rules(installed: Path, tmp_path: Path) -> None:
    """``rigsync udev install`` from an installed wheel has its rules (package
    data, not the checkout's udev/ folder)."""
    proc = _run([str(installed / "rigsync"), "udev", "install", "--dry-run"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == (REPO / "udev" / "99-rigsync.rules").read_text(encoding="utf-8")

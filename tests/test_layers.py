"""The packages import only downward (docs/architecture.md): server and cli
-> rig -> sync, depth, calibration -> drivers, and the HTTP modules reach
devices only through rig. Read from the sources' import statements, those
inside functions included."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: package -> the rigsync packages it must not import
FORBIDDEN = {
    "drivers": {"sync", "depth", "calibration", "rig", "server", "cli", "client"},
    "sync": {"rig", "server", "cli"},
    "depth": {"rig", "server", "cli"},
    "calibration": {"rig", "server", "cli"},
    "rig": {"server", "cli"},
    "server": {"drivers", "cli"},
    "client": {"drivers", "sync", "depth", "calibration", "rig", "server", "cli"},
}


def imported(path: Path, package: str, root: Path = ROOT) -> set[str]:
    """The rigsync packages a module imports (``rigsync.X``, absolute or relative)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    inside = path.relative_to(root / package).parts[:-1]
    found = set()
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: within this package unless it climbs out of it
                up = node.level - 1
                if up > len(inside):
                    names = [f"rigsync.{node.module or ''}"]
                else:
                    names = [f"rigsync.{package}"]
            else:
                names = [node.module or ""]
        for name in names:
            parts = name.split(".")
            if parts[0] == "rigsync" and len(parts) > 1:
                found.add(parts[1])
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
@pytest.mark.slow
def test_a_package_imports_only_downward(package: str) -> None:
    wrong = {
        str(path.relative_to(ROOT)): sorted(imported(path, package) & FORBIDDEN[package])
        for path in sorted((ROOT / package).rglob("*.py"))
        if "fake" not in path.parts
    }
    assert {k: v for k, v in wrong.items() if v} == {}


def test_the_check_sees_an_upward_import(tmp_path: Path) -> None:
    """The reader itself: an import that breaks the layering is found, inside
    a function too, and through a relative import out of the package; one
    within the package is not."""
    path = tmp_path / "server" / "routes" / "y.py"
    path.parent.mkdir(parents=True)
    path.write_text("def f():\n    from rigsync.depth import pipeline\n")
    assert imported(path, "server", tmp_path) == {"depth"}
    path.write_text("from ...drivers import base\nfrom ..auth import x\n")
    assert imported(path, "server", tmp_path) == {"drivers", "server"}

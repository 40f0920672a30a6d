#!/usr/bin/env bash
# mypy over the installed namespace rigsync.*: the packages live in top-level
# folders (setuptools package-dir), so a tree of links gives mypy the names
# they are imported by.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
tree="$root/build/typecheck"
rm -rf "$tree"
mkdir -p "$tree/rigsync"
for pkg in calibration cli client depth drivers rig server sync udev; do
    ln -s "$root/$pkg" "$tree/rigsync/$pkg"
done
cd "$tree"
exec "$root/.venv/bin/mypy" --config-file "$root/pyproject.toml" -p rigsync "$@"

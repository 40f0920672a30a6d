"""rigsync's version, from the installed distribution's metadata: the one place
every package asks (files rigsync writes record it; ``rigsync version`` shows it)."""

from __future__ import annotations

from importlib import metadata


def version() -> str:
    """The installed version, or ``0+unknown`` when run from a tree that is not installed."""
    try:
        return metadata.version("rigsync")
    except metadata.PackageNotFoundError:
        return "0+unknown"

"""The installed rigsync version, from the package metadata: one place for it."""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _dist_version


def version() -> str:
    try:
        return _dist_version("rigsync")
    except PackageNotFoundError:
        return "0+unknown"

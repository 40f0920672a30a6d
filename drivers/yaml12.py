"""YAML as rigsync reads it: PyYAML's safe loader with YAML 1.2's numbers.

PyYAML follows YAML 1.1, whose floats need a dot and a signed exponent:
``2e-1``, ``1.5e3`` and ``1e400`` are
strings there, so a config saying ``gain: 2e-1`` was refused as "must be a
number, got '2e-1'".  YAML 1.2 (the core schema), and every other tool that
writes these files, reads them as numbers.  This loader adds 1.2's float form;
everything else stays as PyYAML reads it (the line marks the config's errors
point to included).  ``1e400`` reads as infinity, which the config refuses as
not finite.
"""

from __future__ import annotations

import re
from typing import Any

import yaml

__all__ = ["Loader", "compose", "safe_load"]


class Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` plus YAML 1.2's exponent floats (``2e-1``, ``1.5e3``, ``1E5``)."""


Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    # the core schema's float, where 1.1's does not reach: an exponent without a
    # sign (1.5e3), or without a dot (2e-1)
    re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)[eE][-+]?[0-9]+$"),
    list("-+.0123456789"),
)


def safe_load(text: str) -> Any:
    return yaml.load(text, Loader=Loader)


def compose(text: str) -> yaml.Node | None:
    return yaml.compose(text, Loader=Loader)

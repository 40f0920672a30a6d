"""Malformed-file tests: save a valid file, edit its YAML, load it again."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from rigsync.calibration.formats import CalibrationFileError


def edited_file_error(
    path: Path, edit: Callable[[dict], Any], load: Callable[[Path], Any]
) -> CalibrationFileError:
    """The error ``load`` raises on the file at ``path`` once ``edit`` has
    changed its YAML document."""
    doc = yaml.safe_load(path.read_text())
    edit(doc)
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationFileError) as info:
        load(path)
    return info.value

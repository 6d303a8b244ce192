"""Helpers for the tests of the bridge and of what runs it (no ROS): a CAN configuration changed
from the package's, as a user's own vehicle YAML would be."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import yaml

from .can_config import default_config_path


def changed_can_config(path: str | Path, change: Callable[[dict], None]) -> str:
    """Write the package's CAN configuration with ``change(raw mapping)`` applied to ``path``, its
    EDS and DBC named by absolute path (they stay the package's); returns the path as a string."""
    source = default_config_path()
    raw = yaml.safe_load(source.read_text())
    change(raw)
    for key in ("eds", "dbc"):
        raw[key] = str(source.parent / raw[key])
    Path(path).write_text(yaml.safe_dump(raw))
    return str(path)

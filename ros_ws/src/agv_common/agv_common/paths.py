"""Finding installed files the way ``ros2 run`` and ament do: through AMENT_PREFIX_PATH (no ROS
import, so pure cores may use it)."""

from __future__ import annotations

import os
from pathlib import Path


def find_installed(relative: str) -> Path | None:
    """The first ``<prefix>/<relative>`` that exists over the AMENT_PREFIX_PATH prefixes."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            path = Path(prefix) / relative
            if path.exists():
                return path
    return None


def node_executable(package: str, executable: str) -> str:
    """Path of an installed node executable (install/<pkg>/lib/<pkg>/<exe>)."""
    path = find_installed(f"lib/{package}/{executable}")
    if path is None:
        raise FileNotFoundError(f"{package}/{executable} is not installed (run scripts/agv setup)")
    return str(path)

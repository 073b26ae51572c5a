"""Where the packaged files are: a checkout, a pip install or a colcon install (share/)."""
from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "pam_actuator_ros"
_PKG_DIR = Path(__file__).resolve().parent


def config_dir() -> Path:
    """The directory holding sim.yaml, hardware.yaml, the EDS files and the model files."""
    candidates = [_PKG_DIR.parent / "config"]  # source checkout / editable install
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]:
        if prefix:
            candidates.append(Path(prefix) / "share" / PACKAGE / "config")
    for c in candidates:
        if (c / "rig.yaml").is_file():
            return c
    raise FileNotFoundError(
        f"cannot find the {PACKAGE} config directory (looked in: {', '.join(map(str, candidates))})")


def config_file(name: str) -> Path:
    """A file in config/, or ``name`` itself when it is an existing path."""
    p = Path(name).expanduser()
    if p.is_file():
        return p
    return config_dir() / name


def data_file(name: str) -> Path:
    """A measurement file shipped in the package (pam_actuator_ros/data)."""
    return _PKG_DIR / "data" / name

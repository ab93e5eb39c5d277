"""Locating the Baxter URDF that the example-robot-data wheel ships.

The wheel has no Python loader: it installs data under ``<site-packages>/cmeel.prefix/share``.
"""

from __future__ import annotations

import site
import sys
from pathlib import Path

from teleop.errors import TeleopError

_RELATIVE = Path("example-robot-data/robots/baxter_description/urdf/baxter.urdf")


def package_share_dir() -> Path:
    """The ``cmeel.prefix/share`` folder that holds example-robot-data's files.

    Returns:
        Path of the ``share`` folder (the ROS package root for mesh URIs).

    Raises:
        TeleopError: if example-robot-data is not installed in this interpreter.
    """
    candidates = [*site.getsitepackages(), site.getusersitepackages(), *sys.path]
    for base in candidates:
        share = Path(base) / "cmeel.prefix" / "share"
        if (share / _RELATIVE).is_file():
            return share
    raise TeleopError(
        "the Baxter URDF was not found: install example-robot-data (pip install example-robot-data)"
    )


def baxter_urdf_path() -> Path:
    """Path of ``baxter.urdf`` inside the installed example-robot-data."""
    return package_share_dir() / _RELATIVE

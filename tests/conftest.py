"""Project-wide test options: tests marked ``px4sitl`` run only against a PX4 SITL build.

The environment variable KILC_PX4_SITL names the build (a folder holding ``bin/px4`` and
``etc/``, e.g. ``PX4-Autopilot/build/px4_sitl_default``); without it, or when it names no
build, every ``px4sitl`` test (and every ``px4sitl`` parameter of a fixture) is skipped.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SITL_ENV = "KILC_PX4_SITL"
SITL_SKIP = "KILC_PX4_SITL does not name a PX4 SITL build (bin/px4, etc/)"


def px4_sitl_build() -> Path | None:
    """The PX4 SITL build KILC_PX4_SITL names, or None."""
    text = os.environ.get(SITL_ENV, "")
    if not text:
        return None
    path = Path(text).expanduser()
    px4 = path / "bin" / "px4"
    if px4.is_file() and os.access(px4, os.X_OK) and (path / "etc").is_dir():
        return path
    return None


def pytest_collection_modifyitems(config, items) -> None:
    if px4_sitl_build() is not None:
        return
    skip = pytest.mark.skip(reason=SITL_SKIP)
    for item in items:
        if "px4sitl" in item.keywords:
            item.add_marker(skip)

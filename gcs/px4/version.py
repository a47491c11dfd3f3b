"""The autopilot's flight software version, read at connect through MAVSDK's Info plugin
(AUTOPILOT_VERSION) and said the way PX4's `ver all` does (`src/systemcmds/ver/ver.cpp`).

PX4 sends `flight_sw_version` = major << 24 | minor << 16 | patch << 8 | type (type 0 dev,
64 alpha, 128 beta, 192 rc, 255 release: `src/lib/version/version.c`) and in
`flight_custom_version` the first 5 bytes of its git hash (the 3 bytes below them carry the
vendor version: `src/modules/mavlink/mavlink_main.cpp` send_autopilot_capabilities); MAVSDK
gives the type as `Version.FlightSoftwareVersionType` and the 8 bytes as 16 hex digits.
"""

from __future__ import annotations

import asyncio

__all__ = ["format_version", "read_version"]

_TYPES = {0: "", 1: "dev", 2: "alpha", 3: "beta", 4: "rc", 5: ""}
"""MAVSDK's FlightSoftwareVersionType (UNKNOWN, DEV, ALPHA, BETA, RC, RELEASE) -> suffix."""


def format_version(major: int, minor: int, patch: int, version_type: int = 5,
                   git_hash: str = "") -> str:  # fmt: skip
    """E.g. "PX4 v1.14.3", "PX4 v1.13.0 dev (c7a09d8a)": the version, its type unless a
    release (or unknown), and the first 8 digits of the git hash when it is not all zeros."""
    text = f"PX4 v{int(major)}.{int(minor)}.{int(patch)}"
    kind = _TYPES.get(int(version_type), "")
    if kind:
        text += f" {kind}"
    h = (git_hash or "").strip().lower()
    if h and h.strip("0"):
        text += f" ({h[:8]})"
    return text


async def read_version(system, timeout_s: float = 5.0) -> str | None:
    """The version of the MAVSDK `system` as `format_version` says it; None when the autopilot
    has not sent AUTOPILOT_VERSION within `timeout_s` (MAVSDK asks for it at connect)."""
    from mavsdk.asyncio.plugins.info import InfoAsync
    from mavsdk.plugins.info import InfoError

    info = InfoAsync(system)
    try:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            try:
                v = await info.get_version()
                break
            except InfoError:
                if loop.time() >= deadline:
                    return None
                await asyncio.sleep(0.2)
    finally:
        info.destroy()
    return format_version(v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch,
                          int(v.flight_sw_version_type), v.flight_sw_git_hash)  # fmt: skip

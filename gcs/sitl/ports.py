"""Which PX4 SITL to use: the build folder, the UDP ports of an instance, free or in use.

Instance i of PX4 SITL binds UDP 18570+i (GCS link), 14580+i (offboard link), 14280+i
(payload), 13030+i (gimbal) and, with SIH, 19450+i (`ROMFS/px4fmu_common/init.d-posix/
px4-rc.mavlink`); the bridge binds 14540+i (where the offboard link sends) and 24540+i (its
socket on the GCS link, `gcs.sitl.bridge`). An instance is free when all of them are.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mission.config_spec import ConfigError

__all__ = [
    "BRIDGE_PORTS", "ENV", "PX4_PORTS", "build_dir_of", "check_attach", "first_free_instance",
    "instance_free", "udp_free",
]  # fmt: skip

ENV = "KILC_PX4_SITL"
"""The environment variable naming the default ``sitl.px4_build_dir``."""
PX4_PORTS = (18570, 14580, 14280, 13030, 19450)
"""The UDP ports PX4 SITL instance i binds, minus i."""
BRIDGE_PORTS = (14540, 24540)
"""The UDP ports the bridge of instance i binds, minus i."""
MAX_INSTANCE = 9  # PX4 gives instances > 9 one shared offboard port (px4-rc.mavlink)


def udp_free(port: int) -> bool:
    """True when UDP ``port`` can be bound on every address (PX4 binds INADDR_ANY)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def instance_free(i: int) -> bool:
    """True when every port of PX4 instance ``i`` and of its bridge is free."""
    return all(udp_free(base + i) for base in PX4_PORTS + BRIDGE_PORTS)


def first_free_instance() -> int:
    """The first instance >= 0 whose ports are all free; SimError when none is."""
    from gcs.simproc import SimError

    for i in range(MAX_INSTANCE + 1):
        if instance_free(i):
            return i
    raise SimError(f"no free PX4 SITL instance 0..{MAX_INSTANCE}: their UDP ports are taken")


def is_build(path: Path) -> bool:
    """True when ``path`` is a PX4 SITL build: ``bin/px4`` (executable) and ``etc/``."""
    px4 = path / "bin" / "px4"
    return px4.is_file() and os.access(px4, os.X_OK) and (path / "etc").is_dir()


def build_dir_of(sitl: Mapping[str, Any]) -> Path | None:
    """The build folder of ``sitl.px4_build_dir``, else of KILC_PX4_SITL, else None (attach
    to a running SITL). ConfigError naming the key (or the variable) when it is not a build."""
    text = str(sitl.get("px4_build_dir", "") or "")
    key = "sitl.px4_build_dir"
    if not text:
        text, key = os.environ.get(ENV, ""), f"{ENV} (the default sitl.px4_build_dir)"
    if not text:
        return None
    path = Path(text).expanduser()
    if not is_build(path):
        raise ConfigError(key, "not a PX4 SITL build (a folder holding bin/px4 and etc/, e.g. "
                          "PX4-Autopilot/build/px4_sitl_default)")  # fmt: skip
    return path.resolve()


def check_attach(i: int) -> None:
    """ConfigError naming sitl.px4_build_dir unless a PX4 SITL instance ``i`` runs (its GCS
    link port is bound) and the bridge's ports are free."""
    from gcs.simproc import SimError

    if udp_free(PX4_PORTS[0] + i):
        raise ConfigError(
            "sitl.px4_build_dir",
            f"empty and no PX4 SITL instance {i} runs (UDP {PX4_PORTS[0] + i} is free): name a "
            f"PX4 build (bin/px4, etc/) there or in {ENV}, or start one with "
            "`make px4_sitl sihsim_quadx`",
        )
    for base in BRIDGE_PORTS:
        if not udp_free(base + i):
            raise SimError(f"UDP {base + i} is taken: another program listens to PX4 SITL "
                           f"instance {i} (stop it; the GCS relays that link itself)")  # fmt: skip

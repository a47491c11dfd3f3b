"""The vehicles of the conformance scenarios: `Vehicle`, one running simulated PX4 or PX4 SITL
as a GCS command sees it (see conftest.py's docstring for its API), and `running`, which
starts one."""

from __future__ import annotations

import asyncio
import contextlib
import json
import shutil
import subprocess
import sys
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from gcs.runner import FlyOptions
from gcs.simproc import SimEndpoints, SimProcess
from gcs.sitl.process import SitlProcess

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Vehicle:
    """One running vehicle of a conformance scenario (see the module docstring)."""

    name: str
    endpoints: SimEndpoints
    process: SimProcess | SitlProcess

    def mocap_overrides(self) -> dict[str, Any]:
        """Dotted keys pointing the GCS at this vehicle."""
        ep = self.endpoints
        return {
            "vehicle.url": ep.mavlink_url,
            "mocap.source": "zenoh",
            "mocap.endpoints": [ep.zenoh_endpoint],
            "mocap.key": ep.mocap_key,
            "mocap.format": ep.mocap_format,
            "mocap.frame": ep.mocap_frame,
        }

    def set_args(self) -> list[str]:
        out = []
        for key, value in self.mocap_overrides().items():
            out += ["--set", f"{key}={json.dumps(value)}"]
        return out

    def options_for(self, tmp_path: Path, **overrides: Any) -> FlyOptions:
        over = dict(self.mocap_overrides(), **{"session.root": str(tmp_path / "sessions")})
        over.update(overrides)
        return FlyOptions(overrides=over)

    async def gcs(
        self, *args: str, timeout: float = 180.0, on_vehicle: bool = True
    ) -> subprocess.CompletedProcess:
        """`gcs ARGS` run to its end; `on_vehicle`: with this vehicle's mocap settings."""
        argv = [sys.executable, "-m", "gcs", *args, *(self.set_args() if on_vehicle else ())]
        proc = await asyncio.create_subprocess_exec(
            *argv, cwd=REPO, stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        try:
            out, err = await asyncio.wait_for(proc.communicate(), timeout)
        except TimeoutError:
            proc.kill()
            await proc.wait()
            raise
        return subprocess.CompletedProcess(argv, proc.returncode, out.decode(), err.decode())

    def put(self, obj: dict) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([self.endpoints.zenoh_endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(conf) as session:
            session.put(self.endpoints.control_key, json.dumps(obj))

    async def restart(self) -> None:
        if isinstance(self.process, SitlProcess):
            await self.process.restart()


@contextlib.asynccontextmanager
async def running(
    name: str, tmp_path: Path, lab: bool = False, saved: Path | None = None
) -> AsyncIterator[Vehicle]:
    """The vehicle `name` ("mockpx4" or "px4sitl") running for the block: from PX4's default
    parameters, or with `lab` as `gcs px4 setup` leaves it (the mock's ``lab`` profile; PX4
    SITL started from the parameters saved in the working folder `saved`, nothing else)."""
    if name == "mockpx4":
        proc: SimProcess | SitlProcess = SimProcess(
            {"profile": "lab" if lab else "fresh"}, log_path=tmp_path / "mockpx4.log"
        )
    else:
        work = tmp_path / "px4"
        work.mkdir(exist_ok=True)
        for params in saved.glob("parameters*.bson") if lab and saved is not None else ():
            shutil.copy2(params, work / params.name)
        proc = SitlProcess({"work_dir": str(work)})
    endpoints = await proc.start()
    try:
        yield Vehicle(name, endpoints, proc)
    finally:
        await proc.stop()

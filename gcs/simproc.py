"""The embedded simulated vehicle: `mockpx4` as a child process on free loopback ports.

`SimProcess.start()` launches `python -m tools.mockpx4` with MAVLink sent to a free UDP port
(the GCS listens there with ``udpin://127.0.0.1:PORT``) and its Zenoh session listening on a
free TCP port, waits for its ``mockpx4 ready ...`` line, and reports the URL, endpoint and key
the GCS must use. `stop()` ends it (SIGINT, then SIGKILL after a grace period). A `[sim]`
parameter the simulator refuses at start (`sim.params`: unknown, or outside PX4's range) is a
ConfigError naming `sim.params.<NAME>`, its value and range, before anything flies.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import os
import re
import signal
import socket
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from mission.config_spec import ConfigError

__all__ = [
    "SimEndpoints", "SimError", "SimProcess", "free_tcp_port", "free_udp_port", "param_error",
]  # fmt: skip


class SimError(RuntimeError):
    """The simulated vehicle could not be started or ended unexpectedly."""


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago on `host`."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago on `host`."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class SimEndpoints:
    """Where the GCS reaches the running simulator."""

    mavlink_url: str  # MAVSDK connection URL, e.g. "udpin://127.0.0.1:40123"
    zenoh_endpoint: str  # e.g. "tcp/127.0.0.1:40124"
    mocap_key: str  # e.g. "mocap/vehicle/pose"
    control_key: str  # sibling "control" key taking JSON fault commands
    dds_domain: int | None = None  # the DDS domain of the ros2 relay, when one runs
    mocap_format: str = "ros2-posestamped"  # [mocap] format of the poses (gcs.mocap.formats)
    mocap_frame: str = "enu"  # [mocap] frame they are published in ("enu" or "ned")

    def config_overrides(self) -> dict[str, dict[str, Any]]:
        """Overrides for `mission.config.load_config` that point the GCS at this simulator."""
        mocap: dict[str, Any] = {
            "endpoints": [self.zenoh_endpoint],
            "key": self.mocap_key,
            "format": self.mocap_format,
            "frame": self.mocap_frame,
        }
        if self.dds_domain is not None:
            mocap["domain_id"] = self.dds_domain
        return {"vehicle": {"url": self.mavlink_url}, "mocap": mocap}


def free_dds_domain(start: int = 0) -> int:
    """A DDS domain id (1..232) whose first unicast discovery port (7410 + 250 d, RTPS's
    default port mapping) is free on loopback, searched from ``start``."""
    for i in range(232):
        d = 1 + (start + i) % 232
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", 7410 + 250 * d))
        except OSError:
            continue
        return d
    raise SimError("no free DDS domain on loopback")


def sim_config_toml(sim: Mapping[str, Any]) -> str:
    """The `mockpx4 --config` TOML for the GCS's `[sim]` table (a plain dict).

    `vehicle` -> `[vehicle] preset`; `wind_ned` -> `[wind] steady`; `turbulence` [m/s, 1 sigma]
    -> `[wind] dryden_sigma` on every axis; `mocap_noise_m`, `mocap_noise_deg`, `mocap_delay_s`
    -> `[mocap] pos_std, att_std_deg, delay`; an optional `params` table passes PX4 parameter
    overrides. `seed`, `mocap_rate`, `profile`, `px4` (`--px4`), `yaw0`,
    `mocap_yaw`, `body_yaw` and `rc` go on the command line (`--profile`, `--yaw0`,
    `--mocap-yaw`, `--body-yaw`, `--rc` / `--no-rc`).
    """
    doc: dict[str, Any] = {}
    if "vehicle" in sim:
        doc["vehicle"] = {"preset": str(sim["vehicle"])}
    wind: dict[str, Any] = {}
    if "wind_ned" in sim:
        wind["steady"] = [float(x) for x in sim["wind_ned"]]
    if float(sim.get("turbulence", 0.0)) > 0.0:
        wind["dryden_sigma"] = [float(sim["turbulence"])] * 3
    if wind:
        doc["wind"] = wind
    mocap: dict[str, Any] = {}
    for ours, theirs in (
        ("mocap_noise_m", "pos_std"),
        ("mocap_noise_deg", "att_std_deg"),
        ("mocap_delay_s", "delay"),
    ):
        if ours in sim:
            mocap[theirs] = float(sim[ours])
    if mocap:
        doc["mocap"] = mocap
    if sim.get("params"):
        doc["params"] = dict(sim["params"])
    return tomli_w.dumps(doc)


class SimProcess:
    """`mockpx4` as a child process (an async context manager).

    `sim` is the `[sim]` table as a plain dict; `faults` are `--fault SPEC` strings;
    `log_path` receives the mock's stderr (a temporary file when None).
    """

    def __init__(
        self,
        sim: Mapping[str, Any] | None = None,
        *,
        faults: Sequence[str] = (),
        mocap_key: str = "mocap/vehicle/pose",
        mocap_rate_hz: float | None = None,
        log_path: str | Path | None = None,
        ready_timeout_s: float = 30.0,
        python: str = sys.executable,
        dds_topic: str | None = None,
    ):
        self.sim = dict(sim or {})
        self.faults = list(faults)
        self.mocap_key = mocap_key
        self.mocap_rate_hz = mocap_rate_hz
        self.log_path = Path(log_path) if log_path else None
        self.ready_timeout_s = ready_timeout_s
        self.python = python
        self.dds_topic = dds_topic  # also relay the poses on this ROS 2 topic over DDS
        self._relay: asyncio.subprocess.Process | None = None
        self.endpoints: SimEndpoints | None = None
        self.ready_line = ""
        self._proc: asyncio.subprocess.Process | None = None
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._stdout_task: asyncio.Task | None = None

    @property
    def returncode(self) -> int | None:
        return None if self._proc is None else self._proc.returncode

    async def start(self) -> SimEndpoints:
        self._tmp = tempfile.TemporaryDirectory(prefix="gcs-sim-")
        tmp = Path(self._tmp.name)
        cfg_path = tmp / "mockpx4.toml"
        cfg_path.write_text(sim_config_toml(self.sim))
        log_path = self.log_path or (tmp / "mockpx4.log")
        log_path.parent.mkdir(parents=True, exist_ok=True)
        udp = free_udp_port()
        tcp = free_tcp_port()
        endpoint = f"tcp/127.0.0.1:{tcp}"
        args = [
            self.python, "-m", "tools.mockpx4",
            "--mavlink-out", f"127.0.0.1:{udp}",
            "--zenoh-listen", endpoint,
            "--mocap-key", self.mocap_key,
            "--config", str(cfg_path),
            "--exit-with-parent",  # a GCS killed outright takes its simulator with it
        ]  # fmt: skip
        if "seed" in self.sim:
            args += ["--seed", str(int(self.sim["seed"]))]
        rate = self.mocap_rate_hz if self.mocap_rate_hz is not None else self.sim.get("mocap_rate")
        if rate is not None:
            args += ["--mocap-rate", str(float(rate))]
        # start conditions and the parameter profile (the GCS's `[sim]` table)
        args += ["--profile", str(self.sim.get("profile", "lab"))]
        if "px4" in self.sim:  # the PX4 line the simulator follows: 1.14 or 1.17
            args += ["--px4", str(self.sim["px4"])]
        for key, flag in (("yaw0", "--yaw0"), ("mocap_yaw", "--mocap-yaw"),
                          ("body_yaw", "--body-yaw")):  # fmt: skip
            if float(self.sim.get(key, 0.0)) != 0.0:
                args += [flag, str(float(self.sim[key]))]
        args += ["--rc" if self.sim.get("rc", False) else "--no-rc"]
        for fault in self.faults:
            args += ["--fault", fault]
        self._log_file = open(log_path, "ab")  # noqa: SIM115 (closed in stop())
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._proc = await asyncio.create_subprocess_exec(
            *args, stdout=asyncio.subprocess.PIPE, stderr=self._log_file,
            stdin=asyncio.subprocess.DEVNULL, env=env, start_new_session=True,
        )  # fmt: skip
        try:
            line = await asyncio.wait_for(self._wait_ready(), self.ready_timeout_s)
        except (TimeoutError, SimError) as exc:
            if self._proc.returncode is None:
                with contextlib.suppress(ProcessLookupError):
                    self._proc.kill()
                await self._proc.wait()
            self._log_file.flush()
            tail = _tail(log_path)
            await self.stop()
            refused = param_error(tail) if isinstance(exc, SimError) else None
            if refused is not None:
                raise refused from None
            why = "did not report ready" if isinstance(exc, TimeoutError) else str(exc)
            raise SimError(f"mockpx4 {why} (log {log_path}):\n{tail}") from exc
        self.ready_line = line
        fields = dict(part.split("=", 1) for part in line.split()[2:] if "=" in part)
        key = fields.get("key", self.mocap_key)
        control = key.rsplit("/", 1)[0] + "/control" if "/" in key else "control"
        self.endpoints = SimEndpoints(
            mavlink_url=f"udpin://127.0.0.1:{udp}",
            zenoh_endpoint=fields.get("zenoh", endpoint),
            mocap_key=key,
            control_key=control,
        )
        self._stdout_task = asyncio.create_task(self._drain_stdout())
        if self.dds_topic is not None:
            await self._start_relay(log_path)
        return self.endpoints

    async def _start_relay(self, log_path: Path) -> None:
        """Republish the poses on DDS (``tools.dds_mocap relay``), the way a ROS 2 driver
        publishes them, on a free domain; DDS stays on loopback unless CYCLONEDDS_URI is set
        (set here for this process too, so the GCS's reader finds the relay)."""
        from gcs.mocap.sources import LOOPBACK_CYCLONEDDS

        assert self.endpoints is not None
        os.environ.setdefault("CYCLONEDDS_URI", LOOPBACK_CYCLONEDDS)
        domain = free_dds_domain(os.getpid())
        self._relay = await asyncio.create_subprocess_exec(
            self.python, "-m", "tools.dds_mocap", "relay",
            "--zenoh", self.endpoints.zenoh_endpoint, "--key", self.endpoints.mocap_key,
            "--topic", self.dds_topic, "--domain", str(domain), "--exit-with-parent",
            stdout=asyncio.subprocess.PIPE, stderr=self._log_file,
            stdin=asyncio.subprocess.DEVNULL, env=dict(os.environ), start_new_session=True,
        )  # fmt: skip
        assert self._relay.stdout is not None
        try:
            line = await asyncio.wait_for(self._relay.stdout.readline(), self.ready_timeout_s)
        except TimeoutError:
            line = b""
        if not line.startswith(b"dds_mocap ready"):
            await self.stop()
            raise SimError(f"the DDS relay did not report ready (log {log_path})")
        self.endpoints = dataclasses.replace(self.endpoints, dds_domain=domain)

    async def _wait_ready(self) -> str:
        assert self._proc is not None and self._proc.stdout is not None
        while True:
            raw = await self._proc.stdout.readline()
            if not raw:
                raise SimError(f"exited with code {await self._proc.wait()} before ready")
            line = raw.decode(errors="replace").strip()
            if line.startswith("mockpx4 ready"):
                return line

    async def _drain_stdout(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        with contextlib.suppress(Exception):
            while await self._proc.stdout.readline():
                pass

    async def stop(self, grace_s: float = 5.0) -> int | None:
        """End the process (SIGINT, then SIGKILL after `grace_s`); returns its exit code."""
        relay, self._relay = self._relay, None
        if relay is not None and relay.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                relay.terminate()
            try:
                await asyncio.wait_for(relay.wait(), grace_s)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    relay.kill()
                await relay.wait()
        proc = self._proc
        if proc is not None and proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGINT)
            try:
                await asyncio.wait_for(proc.wait(), grace_s)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                await proc.wait()
        if self._stdout_task is not None:
            self._stdout_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._stdout_task
            self._stdout_task = None
        if getattr(self, "_log_file", None) is not None:
            self._log_file.close()
            self._log_file = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        return None if proc is None else proc.returncode

    async def __aenter__(self) -> SimEndpoints:
        return await self.start()

    async def __aexit__(self, *exc) -> None:
        await self.stop()


PARAM_ERROR = re.compile(r"^mockpx4: error: \[params\] ([A-Za-z0-9_]{1,16}): (.{1,300})$", re.M)
"""The line mockpx4 ends with when it refuses a ``[params]`` value (`tools.mockpx4.config`)."""


def param_error(log_tail: str) -> ConfigError | None:
    """The ConfigError naming ``sim.params.<NAME>`` for the parameter mockpx4 refused at start
    (the last such line of its log), or None when it stopped for another reason."""
    found = PARAM_ERROR.findall(log_tail)
    if not found:
        return None
    name, why = found[-1]
    return ConfigError(f"sim.params.{name}", f"{why} (refused by the simulated PX4)")


def _tail(path: Path, n: int = 20) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""

"""PX4 SITL (SIH physics) as the GCS's vehicle: `SitlProcess`, with the interface of
`gcs.simproc.SimProcess` (an async context manager; `start()` -> `SimEndpoints`; `stop()`).

With a build (``sitl.px4_build_dir``, else the environment variable KILC_PX4_SITL: a folder
holding ``bin/px4`` and ``etc/``) it starts PX4 itself, headless, on the first instance i whose
ports are free (or ``sitl.instance``)::

    PX4_SIM_MODEL=<sitl.model> BUILD/bin/px4 BUILD/etc -w WORKDIR -s etc/init.d-posix/rcS -i i -d

in WORKDIR = ``sitl.work_dir`` (kept: PX4's saved parameters survive from run to run) or, when
empty, a new temporary folder (PX4's default parameters every start, removed at `stop()`).
PX4's output goes to WORKDIR/px4.log (or ``log_path``). PX4 runs at ``nice`` 5: on a loaded
computer the GCS's own loop keeps priority. Without a build it attaches to a SITL the user runs
(``make px4_sitl sihsim_quadx``), instance ``sitl.instance`` (0 when -1).

Then it starts the bridge (`gcs.sitl.bridge`: the MAVLink relay, mocap from SIH's ground truth,
the fault switch) and returns where the GCS reaches them. A PX4 that dies or never becomes
ready is a `SimError` carrying the tail of its log. `restart()` stops PX4 and starts it again in
the same WORKDIR (its saved parameters), as a lab power-cycles a vehicle: PX4 SITL denies
MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (`src/modules/commander/Commander.cpp`, no board reset on
POSIX). `stop()` ends the bridge, then PX4 (``bin/px4-shutdown --instance i``, then SIGINT,
then SIGKILL).
"""

from __future__ import annotations

import asyncio
import os
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from gcs.simproc import SimEndpoints, SimError, free_tcp_port, free_udp_port
from gcs.sitl.ports import build_dir_of, check_attach, first_free_instance, instance_free
from gcs.sitl.procs import end_process, log_tail, read_lines

__all__ = ["SitlProcess"]


class SitlProcess:
    """PX4 SITL and its bridge as child processes. ``sitl`` is the ``[sitl]`` table as a plain
    dict; ``mocap_key`` the key the poses go to; ``frame`` the mocap frame they are published
    in ("ned" or "enu", `gcs.sitl.truth`)."""

    def __init__(
        self,
        sitl: Mapping[str, Any] | None = None,
        *,
        mocap_key: str = "mocap/vehicle/pose",
        frame: str = "ned",
        log_path: str | Path | None = None,
        ready_timeout_s: float = 60.0,
        python: str = sys.executable,
        nice: int = 5,
    ):
        self.sitl = dict(sitl or {})
        self.mocap_key = mocap_key
        self.frame = frame
        self.log_path = Path(log_path) if log_path else None
        self.ready_timeout_s = ready_timeout_s
        self.python = python
        self.nice = nice
        self.build = build_dir_of(self.sitl)  # None: attach to a running SITL
        self.instance = -1
        self.workdir: Path | None = None
        self.endpoints: SimEndpoints | None = None
        self.ready_line = ""
        self.start_s = float("nan")  # PX4's start to the bridge's first pose [s]
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._px4: asyncio.subprocess.Process | None = None
        self._bridge: asyncio.subprocess.Process | None = None
        self._lines: asyncio.Queue[str] = asyncio.Queue()
        self._reader: asyncio.Task | None = None
        self._bridge_log = None

    @property
    def owned(self) -> bool:
        """True when this object started PX4 (a build was given)."""
        return self.build is not None

    @property
    def px4_log(self) -> Path | None:
        if self.log_path is not None:
            return self.log_path
        return None if self.workdir is None else self.workdir / "px4.log"

    async def start(self) -> SimEndpoints:
        """Start (or attach to) PX4 and the bridge; SimError / ConfigError when it cannot."""
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        want = int(self.sitl.get("instance", -1))
        if self.owned:
            self.instance = want if want >= 0 else first_free_instance()
            if not instance_free(self.instance):
                raise SimError(f"PX4 SITL instance {self.instance}: its UDP ports are taken "
                               "(another PX4 runs there); set sitl.instance = -1")  # fmt: skip
            work = str(self.sitl.get("work_dir", "") or "")
            if work:
                self.workdir = Path(work).expanduser()
                self.workdir.mkdir(parents=True, exist_ok=True)
            else:
                self._tmp = tempfile.TemporaryDirectory(prefix="gcs-sitl-")
                self.workdir = Path(self._tmp.name)
            await self._start_px4()
            if not bool(self.sitl.get("gps", False)):
                await self._no_gps()
        else:
            self.instance = max(want, 0)
            check_attach(self.instance)
            self._tmp = tempfile.TemporaryDirectory(prefix="gcs-sitl-")  # the bridge's log
        try:
            line = await self._start_bridge()
        except BaseException:
            await self.stop()
            raise
        self.start_s = loop.time() - t0
        self.ready_line = line
        fields = dict(part.split("=", 1) for part in line.split()[2:] if "=" in part)
        key = fields["key"]
        control = key.rsplit("/", 1)[0] + "/control" if "/" in key else "control"
        self.endpoints = SimEndpoints(
            mavlink_url=fields["mavlink"], zenoh_endpoint=fields["zenoh"], mocap_key=key,
            control_key=control, mocap_format="compact", mocap_frame=self.frame,
        )  # fmt: skip
        return self.endpoints

    async def _start_px4(self) -> None:
        assert self.build is not None and self.workdir is not None
        # PX4 SITL's MAVLink FTP root is "." and it joins paths without a slash: the component
        # metadata (events) it advertises at etc/extras/ is read from ".etc/extras/"
        # (`src/modules/mavlink/mavlink_ftp.cpp`); without it MAVSDK decodes no event
        dot_etc = self.workdir / ".etc"
        if not dot_etc.exists():
            dot_etc.symlink_to(self.build / "etc", target_is_directory=True)
        log = self.px4_log
        assert log is not None
        log.parent.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, PX4_SIM_MODEL=str(self.sitl.get("model", "sihsim_quadx")))
        nice = self.nice
        with open(log, "ab") as out:
            self._px4 = await asyncio.create_subprocess_exec(
                str(self.build / "bin" / "px4"), str(self.build / "etc"),
                "-w", str(self.workdir), "-s", "etc/init.d-posix/rcS",
                "-i", str(self.instance), "-d",
                cwd=self.workdir, env=env, stdin=asyncio.subprocess.DEVNULL, stdout=out,
                stderr=asyncio.subprocess.STDOUT, start_new_session=True,
                preexec_fn=(lambda: os.nice(nice)) if nice else None,
            )  # fmt: skip

    async def _no_gps(self) -> None:
        """SIH's GNSS receiver off (SENS_EN_GPSSIM 0, saved) and stopped now: a lab has none
        (`ROMFS/px4fmu_common/init.d-posix/px4-rc.simulator` starts it when the parameter is
        1, the SIH airframe's default)."""
        assert self.build is not None
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.ready_timeout_s
        for cmd in (["px4-param", "set", "SENS_EN_GPSSIM", "0"], ["px4-sensor_gps_sim", "stop"]):
            while True:  # the client fails until PX4's server is up
                proc = await asyncio.create_subprocess_exec(
                    str(self.build / "bin" / cmd[0]), "--instance", str(self.instance),
                    *cmd[1:], cwd=self.workdir, stdin=asyncio.subprocess.DEVNULL,
                    stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
                )  # fmt: skip
                if await proc.wait() == 0 or cmd[0] == "px4-sensor_gps_sim":
                    break
                if loop.time() > deadline or (self._px4 and self._px4.returncode is not None):
                    raise SimError(f"PX4 SITL did not take `{' '.join(cmd)}`{self._tail()}")
                await asyncio.sleep(0.2)

    async def _start_bridge(self) -> str:
        """Start the bridge and wait for its ``sitl ready`` line (PX4 heard, a pose out)."""
        s = self.sitl
        args = [
            self.python, "-m", "gcs.sitl.bridge", "--instance", str(self.instance),
            "--gcs-port", str(free_udp_port()), "--zenoh-listen",
            f"tcp/127.0.0.1:{free_tcp_port()}", "--key", self.mocap_key, "--frame", self.frame,
            "--noise-m", str(float(s.get("mocap_noise_m", 0.0))),
            "--noise-deg", str(float(s.get("mocap_noise_deg", 0.0))),
            "--delay-s", str(float(s.get("mocap_delay_s", 0.0))),
            "--dropout", str(float(s.get("mocap_dropout", 0.0))),
            "--seed", str(int(s.get("seed", 0))), "--exit-with-parent",
        ]  # fmt: skip
        where = self.px4_log.parent if self.px4_log is not None else Path(self._tmp.name)
        self._bridge_log = open(where / f"sitl-bridge-{self.instance}.log", "ab")  # noqa: SIM115
        self._bridge = await asyncio.create_subprocess_exec(
            *args, stdout=asyncio.subprocess.PIPE, stderr=self._bridge_log,
            stdin=asyncio.subprocess.DEVNULL, env=dict(os.environ, PYTHONUNBUFFERED="1"),
            start_new_session=True,
        )  # fmt: skip
        self._reader = asyncio.create_task(read_lines(self._bridge, self._lines))
        line = await self._wait_line("sitl ready", self.ready_timeout_s)
        return line

    async def _wait_line(self, prefix: str, timeout_s: float) -> str:
        """The next bridge line starting ``prefix``; SimError when PX4 or the bridge ends or
        the time runs out (with the tail of PX4's log)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            for proc, what in ((self._px4, "PX4"), (self._bridge, "the SITL bridge")):
                if proc is not None and proc.returncode is not None:
                    raise SimError(f"{what} exited with code {proc.returncode} before it was "
                                   f"ready{self._tail()}")  # fmt: skip
            left = deadline - loop.time()
            if left <= 0:
                heard = "" if self.owned else (
                    f" (is PX4 SITL instance {self.instance} running? `make px4_sitl "
                    "sihsim_quadx`, or set sitl.px4_build_dir)"
                )  # fmt: skip
                raise SimError(f"PX4 SITL instance {self.instance} sent no ground truth "
                               f"within {timeout_s:g} s{heard}{self._tail()}")  # fmt: skip
            try:
                line = await asyncio.wait_for(self._lines.get(), min(left, 0.5))
            except TimeoutError:
                continue
            if line.startswith(prefix):
                return line

    def _tail(self) -> str:
        logs = [p for p in (self.px4_log,) if p is not None]
        if self._bridge_log is not None:
            self._bridge_log.flush()
            logs.append(Path(self._bridge_log.name))
        text = "\n".join(f"--- {p}:\n{log_tail(p)}" for p in logs if p.exists())
        return f":\n{text}" if text else ""

    async def restart(self, timeout_s: float | None = None) -> None:
        """Stop PX4 and start it again in the same working directory (its saved parameters),
        as an operator power-cycles a vehicle; returns when the bridge hears it again."""
        if not self.owned:
            raise SimError("PX4 SITL runs outside the GCS (no sitl.px4_build_dir): restart it "
                           "yourself")  # fmt: skip
        await self._stop_px4()
        await self._wait_line("sitl px4 silent", 10.0)  # the bridge saw it go (a few s)
        while not self._lines.empty():
            self._lines.get_nowait()
        await self._start_px4()
        await self._wait_line("sitl px4 back", timeout_s or self.ready_timeout_s)

    async def _stop_px4(self, grace_s: float = 10.0) -> None:
        proc, self._px4 = self._px4, None
        if proc is None or proc.returncode is not None:
            return
        assert self.build is not None
        shutdown = self.build / "bin" / "px4-shutdown"
        if shutdown.exists():
            try:
                cmd = await asyncio.create_subprocess_exec(
                    str(shutdown), "--instance", str(self.instance), cwd=self.workdir,
                    stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.DEVNULL,
                    stderr=asyncio.subprocess.DEVNULL,
                )  # fmt: skip
                await asyncio.wait_for(cmd.wait(), 5.0)
            except (OSError, TimeoutError):
                pass
        await end_process(proc, grace_s, asked=shutdown.exists())

    async def stop(self) -> None:
        """End the bridge, then PX4 (when started here); remove a temporary work dir."""
        bridge, self._bridge = self._bridge, None
        if bridge is not None:
            await end_process(bridge, 5.0)
        if self._reader is not None:
            self._reader.cancel()
            self._reader = None
        if self._bridge_log is not None:
            self._bridge_log.close()
            self._bridge_log = None
        if self.owned:
            await self._stop_px4()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    async def __aenter__(self) -> SimEndpoints:
        return await self.start()

    async def __aexit__(self, *exc) -> None:
        await self.stop()

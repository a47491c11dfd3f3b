"""What goes wrong on the MAVLink link, against the simulated PX4 over real UDP (each case a
short run of `gcs px4 ...` as a subprocess): a reboot PX4 refuses (SITL has no board reset),
values that do not stick after a power cycle, echoes forged by a party in the middle and
writes it drops, and a second autopilot on the link. Every run ends in one line and a
documented exit code, and the parameter values really on the vehicle are read afterwards,
straight from the mock."""

from __future__ import annotations

import asyncio
import contextlib
import os
import re
import signal
import socket
import threading
import time

import pytest
import tomli_w
from fly_helpers import REPO, SHORT, gcs_cmd, run_gcs_async, table_row

from gcs.link.lock import SenderLock
from gcs.px4 import params as px4params
from gcs.simproc import SimProcess, free_udp_port

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

HOLD, POSCTL = 4 << 16 | 3 << 24, 3 << 16  # PX4 custom modes (px4_custom_mode.h)
INT32, REAL32 = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32


@contextlib.asynccontextmanager
async def mock(tmp_path, *faults: str, profile: str = "fresh", params: dict | None = None):
    """A `mockpx4` (PX4's defaults unless `profile`) with `--fault`s; yields (the URL it sends
    to, a function writing a GCS config for a URL)."""
    sim = {"profile": profile, **({"params": params} if params else {})}
    async with SimProcess(sim, faults=faults, log_path=tmp_path / "mock.log") as ep:

        def config(url: str = ep.mavlink_url) -> str:
            doc: dict = {
                "vehicle": {"url": url},
                "mocap": {"endpoints": [ep.zenoh_endpoint], "key": ep.mocap_key},
                "session": {"root": str(tmp_path / "sessions")},
            }
            for key, value in SHORT.items():
                table, name = key.split(".")
                doc.setdefault(table, {})[name] = value
            path = tmp_path / f"gcs-{url.rsplit(':', 1)[1]}.toml"
            path.write_text(tomli_w.dumps(doc))
            return str(path)

        yield ep.mavlink_url, config


async def px4(*args: str, timeout: float = 150.0) -> tuple[int, str, str]:
    rc, out, err = await run_gcs_async("px4", *args, timeout=timeout)
    assert "Traceback" not in out + err, (out, err)
    return rc, out, err


async def on_vehicle(url: str, *names: str) -> dict[str, float | int]:
    """The values of `names` on the vehicle at `url` (fresh reads, straight to the mock)."""
    from gcs.link.vehicle import Vehicle

    vehicle = Vehicle(url)
    try:
        await vehicle.connect(15.0)
        return {name: await vehicle.get_param(name, px4params.kind_of(name)) for name in names}
    finally:
        await vehicle.close()


async def check_shows(config: str, *names: str) -> dict[str, str]:
    """The values `gcs px4 check` shows (its table's value column)."""
    _, out, _ = await px4("check", "--config", config)
    return {name: table_row(out, name)[1] for name in names}


def error_line(err: str) -> str:
    """The one `error: ...` line on standard error."""
    lines = [x for x in err.splitlines() if x.startswith("error: ")]
    assert len(lines) == 1, err
    return lines[0]


# -- 1. a refused reboot (PX4 SITL: COMMAND_DENIED) ----------------------------------------------


@pytest.mark.integration
@pytest.mark.timeout(300)
async def test_a_refused_reboot_waits_for_the_power_cycle_then_reads_every_value_back(tmp_path):
    backup = tmp_path / "backup.json"
    async with mock(tmp_path, "deny_reboot:restart_after=1") as (url, config):
        cfg = config()
        rc, out, err = await px4("setup", "--config", cfg, "--apply", "--yes", "--backup",
                                 str(backup), "--wait", "30")  # fmt: skip
        assert rc == 0, (out, err)
        assert "the autopilot refused to reboot (COMMAND_DENIED): the values are written" in out
        assert "power-cycle the vehicle (in SITL: restart PX4)" in out
        assert "Waiting up to 30 s for the autopilot to go silent and come back" in out
        assert re.search(
            r"the autopilot is back\nevery value read back after the restart \(\d+\)", out
        )
        assert out.splitlines()[-1] == f"done; undo with: gcs px4 restore {backup}"
        values = await on_vehicle(url, "EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_MAG_TYPE")
        assert values == {"EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3, "EKF2_MAG_TYPE": 5}
        # restore: refused the same way, power-cycled, the old values back
        rc, out, err = await px4("restore", str(backup), "--config", cfg, "--wait", "30")
        assert rc == 0 and out.splitlines()[-1] == "restored", (out, err)
        assert "the autopilot refused to reboot (COMMAND_DENIED)" in out
        values = await on_vehicle(url, "EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_MAG_TYPE")
        assert values == {"EKF2_EV_CTRL": 0, "EKF2_HGT_REF": 1, "EKF2_MAG_TYPE": 0}
    log = (tmp_path / "mock.log").read_text()
    assert log.count("reboot denied (fault deny_reboot") == 2 and "rebooted (2)" in log


@pytest.mark.integration
@pytest.mark.timeout(240)
async def test_a_refused_reboot_without_a_power_cycle_ends_0_and_ctrl_c_ends_130(tmp_path):
    backup = tmp_path / "backup.json"
    hint = "power-cycle the vehicle, then run `gcs px4 check`"
    async with mock(tmp_path, "deny_reboot") as (url, config):
        cfg = config()
        rc, out, err = await px4("setup", "--config", cfg, "--apply", "--yes", "--backup",
                                 str(backup), "--wait", "3")  # fmt: skip
        assert rc == 0, (out, err)
        assert f"the autopilot did not restart within 3 s: {hint}" in out
        # written and saved, waiting for the power cycle that never came
        values = await on_vehicle(url, "EKF2_EV_CTRL", "EKF2_HGT_REF")
        assert values == {"EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3}
        # restore, and Ctrl-C while it waits for the power cycle
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        proc = await asyncio.create_subprocess_exec(
            *gcs_cmd("px4", "restore", str(backup), "--config", cfg, "--wait", "60"), cwd=REPO,
            env=env, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        assert proc.stdout is not None and proc.stderr is not None
        seen = []
        async with asyncio.timeout(90):
            while not any("Ctrl-C ends the wait" in x for x in seen):
                line = (await proc.stdout.readline()).decode()
                assert line, seen
                seen.append(line)
            t0 = time.monotonic()
            proc.send_signal(signal.SIGINT)
            rest, err = await proc.communicate()
        out = "".join(seen) + rest.decode()
        assert proc.returncode == 130 and time.monotonic() - t0 < 10, (out, err)
        assert f"interrupted: the values are written; {hint}" in out
        assert "Traceback" not in out + err.decode()
        values = await on_vehicle(url, "EKF2_EV_CTRL", "EKF2_HGT_REF")
        assert values == {"EKF2_EV_CTRL": 0, "EKF2_HGT_REF": 1}


# -- 2. read back after the settle and after the restart ------------------------------------------


@pytest.mark.integration
@pytest.mark.timeout(180)
async def test_values_lost_at_the_power_cycle_are_named_and_exit_1(tmp_path):
    async with mock(tmp_path, "deny_reboot:restart_after=1", "param_save_fail") as (url, config):
        cfg = config()
        rc, out, err = await px4("setup", "--config", cfg, "--apply", "--yes", "--backup",
                                 str(tmp_path / "b.json"), "--wait", "30")  # fmt: skip
        assert rc == 1, (out, err)
        assert "the autopilot is back" in out and "done" not in out
        line, lost = error_line(err), "did not stick after the restart: wrote"
        assert f"EKF2_EV_CTRL {lost} 11, the autopilot reports 0" in line
        assert f"EKF2_HGT_REF {lost} 3, the autopilot reports 1" in line
        values = await on_vehicle(url, "EKF2_EV_CTRL", "EKF2_HGT_REF")
        assert values == {"EKF2_EV_CTRL": 0, "EKF2_HGT_REF": 1}


class ParamForger:
    """A party in the middle between the GCS and the mock (on the mock's side of the loopback):
    a PARAM_SET of a name in `forge` is dropped and answered with a forged PARAM_VALUE echoing
    the new value; one in `drop` is dropped unanswered; everything else passes. `set_types`
    are the MAV_PARAM_TYPEs of every PARAM_SET the GCS sent."""

    def __init__(self, mock_port: int, gcs_port: int, forge=(), drop=()) -> None:
        self.mock_port, self.gcs = mock_port, ("127.0.0.1", gcs_port)
        self.forge, self.drop = set(forge), set(drop)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mock_addr = None
        self.set_types: dict[str, int] = {}
        self.transport = None

    async def start(self) -> None:
        relay = self

        class Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr) -> None:
                relay.on(data, addr)

        self.transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
            Proto, local_addr=("127.0.0.1", self.mock_port)
        )

    def on(self, data: bytes, addr) -> None:
        if addr != self.gcs:
            self.mock_addr = addr
            self.transport.sendto(data, self.gcs)
            return
        passed = []
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() == "PARAM_SET":
                self.set_types[msg.param_id] = msg.param_type
                if msg.param_id in self.forge:
                    echo = self.enc.param_value_encode(
                        msg.param_id.encode(), msg.param_value, msg.param_type, 1, 0
                    )
                    self.transport.sendto(echo.pack(self.enc), self.gcs)
                    continue
                if msg.param_id in self.drop:
                    continue
            passed.append(msg.get_msgbuf())
        if passed and self.mock_addr is not None:
            self.transport.sendto(b"".join(passed), self.mock_addr)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


@pytest.mark.integration
@pytest.mark.timeout(180)
async def test_forged_echoes_and_dropped_writes_are_not_written_and_nothing_reboots(tmp_path):
    async with mock(tmp_path, params={"COM_OF_LOSS_T": 2.0}) as (url, config):
        gcs_port = free_udp_port()
        relay = ParamForger(int(url.rsplit(":", 1)[1]), gcs_port, forge={"EKF2_EV_CTRL"},
                            drop={"EKF2_GPS_CTRL"})  # fmt: skip
        await relay.start()
        relayed = config(f"udpin://127.0.0.1:{gcs_port}")
        try:
            rc, out, err = await px4("setup", "--config", relayed, "--apply", "--yes", "--backup",
                                     str(tmp_path / "b.json"))  # fmt: skip
        finally:
            relay.close()
        assert rc == 1, (out, err)
        assert "rebooting" not in out and "EKF2_GPS_CTRL = 0: no echo from the autopilot" in out
        line = error_line(err)
        assert "EKF2_EV_CTRL not written: wrote 11, the autopilot reports 0" in line
        unechoed = "not written: the autopilot did not echo the write and reports"
        assert f"EKF2_GPS_CTRL {unechoed} 7" in line
        # every write went out with PX4's own type (a mismatched one PX4 drops unechoed)
        assert {"COM_OF_LOSS_T", "EKF2_EV_CTRL", "EKF2_HGT_REF"} <= set(relay.set_types)
        for name, ptype in relay.set_types.items():
            assert ptype == (INT32 if px4params.kind_of(name) is int else REAL32), name
        # straight to the vehicle: the forged and the dropped writes never happened
        values = await check_shows(config(), "EKF2_EV_CTRL", "EKF2_GPS_CTRL", "EKF2_HGT_REF")
        assert values == {"EKF2_EV_CTRL": "0", "EKF2_GPS_CTRL": "7", "EKF2_HGT_REF": "3"}
        assert await on_vehicle(url, "COM_OF_LOSS_T") == {"COM_OF_LOSS_T": 1.0}  # REAL32, written


# -- 3. a second autopilot on the link ------------------------------------------------------------


def heartbeat(sysid: int, custom_mode: int) -> bytes:
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    msg = enc.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom_mode,
        mavlink.MAV_STATE_STANDBY,
    )  # fmt: skip
    return msg.pack(enc)


@contextlib.contextmanager
def second_autopilot(port: int, sysid: int = 2, hz: float = 5.0):
    """Another autopilot (a second SITL instance) sending HEARTBEATs in Position mode to the
    GCS's port from its own socket; yields its address."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            sock.sendto(heartbeat(sysid, POSCTL), ("127.0.0.1", port))
            stop.wait(1.0 / hz)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield sock.getsockname()
    finally:
        stop.set()
        thread.join(2.0)
        sock.close()


@pytest.mark.integration
@pytest.mark.timeout(120)
async def test_a_second_autopilot_heard_while_connecting_is_refused_in_one_line(tmp_path):
    async with mock(tmp_path, profile="lab") as (url, config):
        port = int(url.rsplit(":", 1)[1])
        with second_autopilot(port) as other:
            rc, out, err = await px4("check", "--config", config())
    assert rc == 1, (out, err)
    line = error_line(err)
    assert line.startswith(f"error: more than one autopilot on {url}: the GCS locked onto system")
    assert f"127.0.0.1:{other[1]}" in line and "system 1 at" in line and "system 2 at" in line
    assert "one autopilot per link: stop the other one or give it its own port" in line


@pytest.mark.integration
@pytest.mark.timeout(120)
async def test_a_second_autopilot_heard_later_is_ignored_and_reported(tmp_path):
    from gcs.link.vehicle import Vehicle

    async with mock(tmp_path, profile="lab") as (url, _):
        vehicle = Vehicle(url)
        events: list = []
        vehicle.add_listener(lambda kind, value: events.append((kind, value)))
        try:
            await vehicle.connect(15.0)
            await vehicle.wait_for(lambda s: s.flight_mode == "HOLD", 5.0, "the mock's mode")
            with second_autopilot(int(url.rsplit(":", 1)[1])) as other:
                await asyncio.sleep(1.5)
                alt = await vehicle.get_param("MIS_TAKEOFF_ALT")  # the mock still answers
                st, heard = vehicle.status, vehicle.sender_lock.others_heard()
        finally:
            await vehicle.close()
    assert alt > 0 and st.connected and st.flight_mode == "HOLD"  # never the other's Position
    assert heard == [(2, f"127.0.0.1:{other[1]}")]
    why = "is a second autopilot, system 2: ignored (the GCS talks to system 1)"
    assert [v for k, v in events if k == "impostor"] == [f"127.0.0.1:{other[1]} {why}"]


def test_the_lock_drops_a_second_system_behind_the_autopilots_own_address() -> None:
    """A router (mavlink-router) carrying two vehicles: the first autopilot is locked, the
    frames of the second system id are dropped, it is reported once."""
    seen: list[tuple[str, int]] = []
    port = free_udp_port()
    lock = SenderLock(f"udpin://127.0.0.1:{port}", on_other=lambda who, s: seen.append((who, s)))
    inner = lock.start()
    router, mavsdk = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        for s in (router, mavsdk):
            s.bind(("127.0.0.1", 0))
            s.settimeout(1.0)
        name = f"127.0.0.1:{router.getsockname()[1]}"
        mavsdk.sendto(b"\xfd", ("127.0.0.1", int(inner.rsplit(":", 1)[1])))  # MAVSDK: udpout
        time.sleep(0.1)
        router.sendto(heartbeat(1, HOLD), ("127.0.0.1", port))
        assert mavsdk.recvfrom(2048)[0] == heartbeat(1, HOLD)
        router.sendto(heartbeat(2, POSCTL) + heartbeat(1, HOLD), ("127.0.0.1", port))
        assert mavsdk.recvfrom(2048)[0] == heartbeat(1, HOLD)  # system 2's frame dropped
        router.sendto(heartbeat(2, POSCTL), ("127.0.0.1", port))
        mavsdk.settimeout(0.3)
        with pytest.raises(TimeoutError):
            mavsdk.recvfrom(2048)
    finally:
        lock.close()
        router.close()
        mavsdk.close()
    assert seen == [(name, 2)] and lock.others_heard() == [(2, name)]
    assert lock.stats.sysid == 1 and lock.stats.others == 2
    assert lock.recent_modes(5) == [HOLD, HOLD]

"""Raw MAVLink through MAVSDK's MavlinkDirect and Shell plugins, for what MAVSDK has no call
for: REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, the EKF origin, the MAVLink shell.
:class:`MessagesMixin` is a part of `gcs.link.vehicle.Vehicle`."""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
from typing import Any

from mavsdk.asyncio import MavsdkError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.shell import ShellAsync

from gcs.link.status import VehicleError

_PROMPT = re.compile(r"(?:nsh|pxh)> $")  # the shell's prompt at the end of its output (NuttX, SITL)


def _command_long(command: int, *params: float, target: tuple[int, int] = (1, 1)) -> MavlinkMessage:
    """A COMMAND_LONG to the autopilot `target` (system, component); params 1.. (the rest 0)."""
    sysid, compid = target
    fields = {"target_system": sysid, "target_component": compid, "command": command,
              "confirmation": 0}  # fmt: skip
    fields.update(
        {f"param{i}": float(v) for i, v in enumerate((*params, 0, 0, 0, 0, 0, 0, 0)[:7], 1)}
    )
    return MavlinkMessage(
        message_name="COMMAND_LONG", target_system_id=sysid, target_component_id=compid,
        fields_json=json.dumps(fields),
    )  # fmt: skip


class MessagesMixin:
    """Requests, message rates, the EKF origin and the shell (plugins `_direct`, `_shell`)."""

    _direct: MavlinkDirectAsync | None
    _shell: ShellAsync | None
    sender_lock: Any

    @property
    def target(self) -> tuple[int, int]:
        """(system id, component id) of the autopilot: the sender lock's, else PX4's (1, 1)."""
        st = getattr(self.sender_lock, "stats", None)
        if st is None or st.sysid is None:
            return 1, 1
        return st.sysid, st.compid

    async def request_message(
        self, msg_id: int, name: str, timeout_s: float = 2.0
    ) -> dict[str, Any] | None:
        """MAV_CMD_REQUEST_MESSAGE (512) for `msg_id`; the fields of the `name` message that
        answers within `timeout_s`, or None (refused or never sent, e.g. GPS_GLOBAL_ORIGIN
        while the autopilot has no origin)."""
        assert self._direct is not None
        got: asyncio.Future = asyncio.get_running_loop().create_future()

        async def listen() -> None:
            async for msg in self._direct.subscribe_message(name):
                if not got.done():
                    got.set_result(json.loads(msg.fields_json))
                return

        task = asyncio.create_task(listen())
        try:
            await asyncio.sleep(0.05)  # subscribed before the request goes out
            cmd = _command_long(512, float(msg_id), target=self.target)
            with contextlib.suppress(MavsdkError, TimeoutError):
                await asyncio.wait_for(self._direct.send_command(cmd), timeout_s)
            try:
                return await asyncio.wait_for(asyncio.shield(got), timeout_s)
            except TimeoutError:
                return None
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    async def set_message_rate(self, msg_id: int, rate_hz: float, timeout_s: float = 2.0) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511) for `msg_id` at `rate_hz` [Hz]; False when it
        was not sent (the autopilot's answer is not awaited: PX4 acks it)."""
        assert self._direct is not None
        cmd = _command_long(511, float(msg_id), 1e6 / rate_hz, target=self.target)
        try:
            await asyncio.wait_for(self._direct.send_message(cmd), timeout_s)
        except (MavsdkError, TimeoutError):
            return False
        return True

    async def shell(self, command: str, timeout_s: float = 6.0) -> str | None:
        """Run one command in the autopilot's MAVLink shell (SERIAL_CONTROL, device 10) and
        return what the shell printed (greeting, echo, output, screen codes) until its prompt
        is back after the echoed command; what it printed so far when that takes longer than
        `timeout_s` [s]; None when no shell answers."""
        assert self._shell is not None
        out: list[str] = []
        done = asyncio.Event()

        async def listen() -> None:
            async for msg in self._shell.subscribe_receive():
                out.append(str(getattr(msg, "data", msg)))
                text = "".join(out)
                echo = text.find(command)
                if echo >= 0 and _PROMPT.search(text, echo + len(command)):
                    done.set()

        task = asyncio.create_task(listen())
        try:
            await asyncio.sleep(0.05)  # subscribed before sending: PX4 replies only then
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._shell.send(command + "\n", 10), timeout_s)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(done.wait(), timeout_s)
            return "".join(out) or None
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    # -- the EKF origin -----------------------------------------------------------------------
    async def origin(self, timeout_s: float = 2.0) -> tuple[float, float, float] | None:
        """The EKF origin (lat, lon [deg], alt [m AMSL]) from GPS_GLOBAL_ORIGIN; None if unset."""
        f = await self.request_message(49, "GPS_GLOBAL_ORIGIN", timeout_s)
        if not f:
            return None
        return (f["latitude"] * 1e-7, f["longitude"] * 1e-7, f["altitude"] * 1e-3)

    async def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """SET_GPS_GLOBAL_ORIGIN (message 48, which PX4's mavlink_receiver.cpp hands to EKF2):
        the global position of the local origin, so the modes that need a global position
        (Hold, RTL) work without GPS. PX4 does not acknowledge it: read `origin()` after."""
        assert self._direct is not None
        sysid, compid = self.target
        fields = {
            "target_system": sysid, "latitude": round(lat_deg * 1e7),
            "longitude": round(lon_deg * 1e7), "altitude": round(alt_m * 1e3), "time_usec": 0,
        }  # fmt: skip
        msg = MavlinkMessage(
            message_name="SET_GPS_GLOBAL_ORIGIN", target_system_id=sysid,
            target_component_id=compid, fields_json=json.dumps(fields),
        )  # fmt: skip
        try:
            await self._direct.send_message(msg)
        except MavsdkError as exc:
            raise VehicleError(f"setting the EKF origin failed: {exc}") from exc

"""The ground steps of a flight: arm and take off, land and end disarmed. Functions of a
`gcs.engine.flight.flight.Flight` (its vehicle, clock, phase and events); a step that fails
returns a COMMAND `Abort` with the autopilot's reason (take-off) or lands in the end whatever
PX4 refuses on the way (landing), and never decides anything else."""

from __future__ import annotations

import contextlib
import math

import numpy as np

from gcs.engine.errors import CampaignError
from gcs.engine.flight.readiness import ARM_MODES, wait_armable
from gcs.engine.safety import takeover
from gcs.engine.safety.policy import Abort, Cause
from gcs.link.vehicle import VehicleError

__all__ = ["ARM_MODES", "PILOT_MODES", "land", "take_off", "until"]

PILOT_MODES = ("POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "ACRO", "RATTITUDE")
"""Flight modes (MAVSDK names) only a pilot selects: the GCS never commands them."""
LAND_ACT_S = 3.0
"""PX4 reports LAND within this long of a Land command it acts on [s] (1 Hz heartbeat)."""
LAND_TRIES = 3
"""Land commands before the vehicle is put in Hold between further ones."""
LAND_RETRY_S = 5.0
"""Time between further Land commands after LAND_TRIES [s]."""
LAND_DOWN_S = 60.0
"""Longest descent in Land before the GCS looks again [s]."""
AUTO_DISARM_S = 12.0
"""Longest wait on the ground for PX4's own disarm before the GCS disarms [s]
(COM_DISARM_LAND, 2 s by default; PX4 SITL takes about 10 s)."""
DESCENT_MPS = 0.2
"""Sinking faster than this [m/s] is a landing under way (PX4's MPC_LAND_SPEED is 0.7)."""
LAND_STALL_S = 2.0
"""In the air, neither in Land nor descending, this long: the landing stopped [s]."""
DISARM_WAIT_S = 30.0
"""Longest time the GCS commands disarm while PX4 refuses it [s]."""


async def take_off(flight) -> Abort | None:
    """Arm (from a mode PX4 arms in), take off and wait until PX4's take-off ends; a COMMAND
    abort with the autopilot's reason when it refuses or does not act. The climb to the hover
    point is the offboard `goto` that follows: PX4 ends its Takeoff within NAV_MC_ALT_RAD
    (0.8 m by default) of the target and then holds where the vehicle is
    (`src/modules/navigator/takeoff.cpp`, `mission_block.cpp` is_mission_item_reached)."""
    vehicle = flight.vehicle
    alt = flight.cfg.vehicle.takeoff_altitude
    flight.set_phase("takeoff")
    if not flight.global_position():
        return await _arm_in_offboard(flight)
    try:
        if vehicle.status.flight_mode not in ARM_MODES:
            # PX4 arms only in a mode fit for it (a landing left Land or Offboard as the
            # intended mode); a mode change is always accepted while disarmed
            await vehicle.hold()
            await vehicle.wait_for(lambda s: s.flight_mode == "HOLD", 3.0, "HOLD")
        await vehicle.set_takeoff_altitude(alt)
        await vehicle.arm()
        await vehicle.takeoff()
        await vehicle.wait_for(lambda s: s.in_air, 15.0, "the vehicle to lift off")
        await _wait_takeoff_end(flight, 0.85 * alt, 30.0)
    except VehicleError as exc:
        return Abort(Cause.COMMAND, str(exc))
    return None


async def _arm_in_offboard(flight) -> Abort | None:
    """Without a global position PX4 arms neither in Hold nor takes off to one (release/1.14
    without GPS never has one: "No valid global position estimate"), so the vehicle is armed
    in Offboard, the way a mocap lab flies PX4: the point where it stands is streamed, PX4
    switched to Offboard, its readiness there waited for, then armed; the offboard `goto`
    that follows is the take-off (PX4's position controller spools up and climbs,
    `mc_pos_control/Takeoff`). The first setpoint is the lowest the geofence's margin allows
    above where it stands: PX4 lifts off to it once armed."""
    here = flight.current_pos()  # on the floor: outside the fence's margin, never streamed
    lowest = float(flight.plan.geofence.max[2]) - flight.cfg.geofence.margin - 0.01
    at = np.array([here[0], here[1], min(float(here[2]), lowest)])
    flight.events.emit("takeoff", "PX4 has no global position (no EKF origin): arming in "
                       f"Offboard at {-at[2]:.2f} m up (the lowest setpoint inside the "
                       "geofence's margin), the climb is the offboard goto")  # fmt: skip
    if (abort := await flight.enter_offboard(at)) is not None:
        return abort
    if (why := await wait_armable(flight, modes=("OFFBOARD",))) is not None:
        await flight.stop_stream()
        return Abort(Cause.COMMAND, why)
    try:
        await flight.vehicle.arm()
    except VehicleError as exc:
        await flight.stop_stream()
        return Abort(Cause.COMMAND, str(exc))
    return None


TAKEOFF_STALL_S = 2.5
"""In the air and no higher by TAKEOFF_CLIMB_M for this long: PX4's take-off has ended [s]."""
TAKEOFF_CLIMB_M = 0.03
"""A climb smaller than this is no climb [m]."""


async def _wait_takeoff_end(flight, alt: float, timeout_s: float) -> None:
    """Until the vehicle is `alt` [m] up by mocap, or PX4's take-off ended short of it: PX4
    reported Takeoff and then another mode in the air (its Hold, `navigator/takeoff.cpp`), or
    the vehicle stopped climbing for TAKEOFF_STALL_S in the air (without a global position
    PX4 release/1.14 cannot switch to Hold and stays in Takeoff where it ended). VehicleError
    after `timeout_s` [s] or a disarm."""
    clock = flight.clock
    deadline = clock.now() + timeout_s
    seen_takeoff, top, t_top = False, -math.inf, clock.now()
    while clock.now() < deadline:
        st = flight.vehicle.status
        pos = flight.mocap_pos()
        up = None if pos is None else float(-pos[2])
        if up is not None and up >= alt:
            return
        if up is not None and up > top + TAKEOFF_CLIMB_M:
            top, t_top = up, clock.now()
        if st.flight_mode == "TAKEOFF":
            seen_takeoff = True
        ended = seen_takeoff and st.in_air and st.flight_mode != "TAKEOFF"
        stalled = st.in_air and up is not None and clock.now() - t_top > TAKEOFF_STALL_S
        if ended or stalled:
            at = "" if up is None else f" at {up:.2f} m"
            flight.events.emit("takeoff", f"PX4's take-off ended{at} ({st.flight_mode}): "
                               "the climb goes on in offboard")  # fmt: skip
            return
        if not st.armed:
            raise VehicleError("the vehicle disarmed during take-off")
        await clock.sleep(0.05)
    raise VehicleError(f"take-off did not reach {alt:.2f} m within {timeout_s:.0f} s")


async def until(flight, predicate, timeout_s: float, poll_s: float = 0.05) -> bool:
    """Wait up to `timeout_s` [s] on the clock for `predicate(status)`; whether it held."""
    deadline = flight.clock.now() + timeout_s
    while not predicate(flight.vehicle.status):
        if flight.clock.now() > deadline:
            return False
        await flight.clock.sleep(poll_s)
    return True


def _pilot_has_it(flight) -> bool:
    """A pilot flies the vehicle: the autopilot's own heartbeats (the sender lock keeps them)
    report a mode only a pilot selects, several in a row over more than a heartbeat period
    (`takeover.pilot_flies`: heartbeats forged between the autopilot's never make such a
    run); without a lock (`tcpin://`), the reported mode alone."""
    lock = flight.vehicle.sender_lock
    if lock is not None:
        believed = takeover.pilot_flies(lock.recent_beats())
    else:
        believed = flight.vehicle.status.flight_mode in PILOT_MODES
    if believed:
        flight.pilot_control = True
        flight.set_phase("pilot", f"the pilot flies it ({flight.vehicle.status.flight_mode})")
        return True
    return False


async def land(flight, why: str) -> None:
    """Stop streaming, land and end disarmed; never give up while the link is up and no
    pilot has the vehicle. Land is commanded again when PX4 refuses it or does not act on
    it (neither LAND reported nor a descent within LAND_ACT_S), every step reported; after
    LAND_TRIES the vehicle is put in Hold between further Land commands, LAND_RETRY_S apart,
    until it is down or a pilot takes it; a lost link is waited for (`safety.link_wait_s`).
    Two witnesses again: a descending vehicle is landing whatever the heartbeats say, and a
    pilot is believed only after a Land PX4 did not act on, from the heartbeats' run
    (`_pilot_has_it`), while the vehicle does not descend. Down means disarmed: PX4
    disarms itself after touch-down, or the GCS does once PX4 has reported the ground for
    AUTO_DISARM_S. CampaignError only when the link does not return (PX4's failsafe acts)
    or PX4 will not disarm on the ground."""
    await flight.stop_stream()
    flight.offboard_confirmed = False
    vehicle = flight.vehicle
    st = vehicle.status
    if not st.armed and st.on_ground:
        flight.set_phase("landed")
        return
    flight.set_phase("land", f"landing ({why})")
    tries = 0
    while vehicle.status.armed:
        if not vehicle.status.connected:  # PX4's failsafe acts; command again once back
            flight.warn("link", "link lost while landing: waiting for the vehicle")
            wait_s = flight.cfg.safety.link_wait_s
            if not await until(flight, lambda s: s.connected, wait_s):
                raise CampaignError(f"vehicle lost while landing: no telemetry for "
                                    f"{wait_s:g} s; PX4's failsafe acts")  # fmt: skip
            continue
        if tries and not _descending(vehicle.status) and _pilot_has_it(flight):
            return  # Land commanded and not acted on, and a pilot flies: never fight them
        if flight.terminated():  # motors off: no Land can act
            raise CampaignError("PX4 is in flight termination or lockdown: not landing")
        tries += 1
        try:
            await vehicle.land()
        except VehicleError as exc:
            flight.warn("vehicle", f"landing, try {tries}: {exc}")
        else:
            if await until(flight, _acting, LAND_ACT_S):
                if await until(flight, _down(flight), LAND_DOWN_S):
                    st = vehicle.status
                    if st.armed and st.on_ground:
                        await _disarm(flight)  # on the ground, PX4 did not disarm
                    continue  # disarmed, or the landing stopped (a pilot, a failsafe): look again
                flight.warn("vehicle", f"landing: not down within {LAND_DOWN_S:g} s")
            else:
                flight.warn("vehicle", f"landing, try {tries}: PX4 did not act on Land "
                            f"(mode {vehicle.status.flight_mode})")  # fmt: skip
        if tries == LAND_TRIES and flight.global_position():  # Hold needs one
            with contextlib.suppress(VehicleError):
                await vehicle.hold()
            flight.warn("failsafe", f"Land failed {tries} times: holding; Land again every "
                        f"{LAND_RETRY_S:g} s until it is down or a pilot takes it")  # fmt: skip
        if tries >= LAND_TRIES:
            await flight.clock.sleep(LAND_RETRY_S)
    flight.set_phase("landed", "landed and disarmed")


def _acting(s) -> bool:
    """PX4 acts on Land: it reports LAND, the vehicle sinks, or it is disarmed already."""
    return s.flight_mode == "LAND" or _descending(s) or not s.armed


def _descending(s) -> bool:
    """PX4 reports the vehicle sinking faster than DESCENT_MPS (LOCAL_POSITION_NED vz)."""
    vz = float(s.velocity[2])
    return math.isfinite(vz) and vz > DESCENT_MPS


def _down(flight):
    """A predicate on the status: disarmed; on the ground for AUTO_DISARM_S (time for PX4's
    own disarm); or in the air neither in Land nor descending for LAND_STALL_S (the landing
    stopped)."""
    ground: list[float] = []
    stalled: list[float] = []

    def down(s) -> bool:
        now = flight.clock.now()
        if not s.armed:
            return True
        if s.on_ground:
            stalled.clear()
            ground[:] = ground or [now]
            return now - ground[0] >= AUTO_DISARM_S
        ground.clear()
        if s.flight_mode == "LAND" or _descending(s):
            stalled.clear()
            return False
        stalled[:] = stalled or [now]
        return now - stalled[0] >= LAND_STALL_S

    return down


async def _disarm(flight) -> None:
    """Disarm on the ground, again while PX4 refuses ("not landed" until its land detector
    agrees), for up to DISARM_WAIT_S; CampaignError if it still refuses."""
    vehicle = flight.vehicle
    deadline = flight.clock.now() + DISARM_WAIT_S
    while vehicle.status.armed:
        try:
            await vehicle.disarm()
        except VehicleError as exc:
            if flight.clock.now() > deadline:
                flight.warn("vehicle", f"landed, still armed: {exc}")
                raise CampaignError(f"landed but not disarmed: {exc}") from exc
            flight.warn("vehicle", f"disarm: {exc}: trying again")
        await until(flight, lambda s: not s.armed, 2.0)

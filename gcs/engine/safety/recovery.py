"""Reaction: one recovery coroutine per `Action` of the policy table (`gcs.engine.safety.policy`),
each making the vehicle safe after an abort. They act through a `gcs.engine.flight.Flight` (or
anything with its methods) and its clock, so every path runs in milliseconds against a fake
flight and a fake clock.

PX4's own failsafes act meanwhile (`failsafe/failsafe.cpp`): nothing here commands against
them, and nothing commands a vehicle a pilot has taken.
"""

from __future__ import annotations

import contextlib
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np

from gcs.engine.errors import CampaignError
from gcs.engine.safety.policy import RULES, Action, Cause, Decision

__all__ = ["LINK_FRESH_S", "LINK_SETTLE_S", "RECOVERIES", "recover"]

LINK_SETTLE_S = 1.5
"""After the link returns, the GCS waits this long before it commands again [s] (PX4's
heartbeat comes at 1 Hz: its mode is known by then)."""
LINK_FRESH_S = 0.5
"""Telemetry younger than this counts as a working link [s]."""
MOCAP_POLL_S = 0.05
"""How often a Hold looks for mocap again [s]."""


async def recover(flight: Any, decision: Decision) -> None:
    """Make the vehicle safe after `decision.abort` as its action says."""
    await RECOVERIES[decision.action](flight, decision)


async def _stop(flight: Any, decision: Decision) -> None:
    """Nothing: the operator's own command (hold, land, kill) or the stop acts."""


async def _return(flight: Any, decision: Decision) -> None:
    """Back to the start point and hover there; if that fails, land (unless the link or a pilot
    is the reason it failed: then nothing is commanded)."""
    if not (flight.streaming and flight.offboard_confirmed):
        return
    flight.hold_here()
    abort = await flight.goto(np.asarray(flight.start, dtype=float))
    if abort is None:
        flight.set_phase("hover", "back at the start point")
        return
    flight.warn("abort", f"could not return to the start point: {abort.detail}")
    if RULES[abort.cause].action not in (Action.WAIT_LINK, Action.HAND_OVER):
        with contextlib.suppress(CampaignError):
            await flight.land(abort.detail)


async def _wait_link(flight: Any, decision: Decision) -> None:
    """Stop streaming (setpoints into a dead link only confuse PX4's offboard-loss failsafe when
    it returns) and command nothing until telemetry flows again (`safety.link_wait_s`); then,
    if the trial is to be flown again and PX4 still holds in the air, hover; otherwise end on
    the ground."""
    await flight.stop_stream()
    flight.release()  # MAVSDK's own re-sending too
    flight.offboard_confirmed = False
    flight.set_phase("link-lost", "link lost: PX4's failsafe acts; waiting for the link")
    clock = flight.clock
    wait_s = flight.cfg.safety.link_wait_s
    deadline = clock.now() + wait_s
    while not flight.link_fresh(LINK_FRESH_S):
        if clock.now() > deadline:
            flight.warn("link", f"the link did not return within {wait_s:g} s")
            return
        await clock.sleep(0.05)
    await clock.sleep(LINK_SETTLE_S)  # still commanding nothing: what did PX4's failsafe choose
    await flight.refresh_mode()
    st = flight.vehicle.status
    flight.events.emit(
        "link", f"MAVLink link restored: telemetry flowing (mode {st.flight_mode})",
        mode=st.flight_mode,
    )  # fmt: skip
    holding = st.flight_mode in ("HOLD", "OFFBOARD")  # PX4's Hold, or it never acted
    if decision.retry and st.armed and st.in_air and holding and flight.mocap_pos() is not None:
        flight.set_phase("hold", f"recovered in {st.flight_mode}: flying the trial again")
        return
    try:  # whatever else PX4 chose (its Land: never overridden), end on the ground
        await flight.land("link was lost")
    except CampaignError as exc:
        flight.warn("failsafe", f"landing after the link loss failed: {exc}")


async def _land(flight: Any, decision: Decision) -> None:
    """Land and disarm (a failed landing is reported; PX4's own failsafe stays in charge)."""
    await flight.stop_stream()
    flight.offboard_confirmed = False
    try:
        await flight.land(decision.abort.detail)
    except CampaignError as exc:
        flight.warn("failsafe", f"landing failed: {exc}")
    if decision.abort.cause is Cause.MODE_UNCONFIRMED:
        flight.mode_doubt = None  # handled: landed


async def _hold_then_land(flight: Any, decision: Decision) -> None:
    """`safety.mocap_loss = "hold"`: PX4 Hold (a refusal is shown, never swallowed: then land)
    and wait `safety.mocap_recover_s` for mocap; land if it does not come back."""
    await flight.stop_stream()
    flight.offboard_confirmed = False
    if not flight.global_position():
        flight.warn("failsafe", "mocap lost and PX4 has no global position (its Hold needs one, "
                    "`commander/ModeUtil/mode_requirements.cpp`): landing")  # fmt: skip
        await _land(flight, decision)
        return
    try:
        await flight.hold()
    except CampaignError as exc:
        flight.warn("failsafe", f"mocap lost and {exc}: landing")
        await _land(flight, decision)
        return
    flight.set_phase("hold", "mocap lost: holding")
    clock = flight.clock
    deadline = clock.now() + flight.cfg.safety.mocap_recover_s
    while clock.now() < deadline:
        if flight.mocap_pos() is not None:
            flight.events.emit("mocap", "mocap recovered")
            return
        await clock.sleep(MOCAP_POLL_S)
    flight.warn("failsafe", "mocap did not recover: landing")
    await _land(flight, decision)


async def _hand_over(flight: Any, decision: Decision) -> None:
    """The vehicle left offboard: stop streaming, command nothing, never fight the pilot."""
    await flight.stop_stream()
    flight.release()
    flight.pilot_control = True
    flight.set_phase("pilot", "the vehicle left offboard: not commanding it")


async def _terminated(flight: Any, decision: Decision) -> None:
    """PX4 cut the motors (Termination, lockdown): stop streaming, command nothing, say so."""
    await flight.stop_stream()
    flight.release()
    flight.offboard_confirmed = False
    flight.set_phase("terminated", f"PX4 flight termination: {decision.abort.detail}")
    flight.events.emit("failsafe", f"PX4 flight termination: {decision.abort.detail}; the "
                       "GCS commands nothing more", level="error")  # fmt: skip


RECOVERIES: dict[Action, Callable[[Any, Decision], Awaitable[None]]] = {
    Action.STOP: _stop,
    Action.RETURN: _return,
    Action.WAIT_LINK: _wait_link,
    Action.HOLD_THEN_LAND: _hold_then_land,
    Action.LAND: _land,
    Action.HAND_OVER: _hand_over,
    Action.TERMINATED: _terminated,
}
if RECOVERIES.keys() != set(Action):  # checked at import: every action has its recovery
    raise AssertionError(f"RECOVERIES lacks {sorted(set(Action) - RECOVERIES.keys())}")

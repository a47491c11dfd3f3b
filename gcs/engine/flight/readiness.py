"""PX4's own readiness to arm: the SYS_STATUS prearm bit and the health-and-arming-check report
of its events protocol (`gcs.link.events`), for the mode the vehicle is in (PX4 judges the
current mode, `src/modules/commander/HealthAndArmingChecks/`)."""

from __future__ import annotations

__all__ = ["ARMABLE_WAIT_S", "ARM_MODES", "not_ready", "wait_armable"]

ARM_MODES = ("HOLD", "POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "TAKEOFF")
"""Flight modes (MAVSDK names) PX4 arms in; from any other the GCS switches to Hold first
(or, without a global position, arms in Offboard)."""

ARMABLE_WAIT_S = 30.0
"""Longest wait for PX4's own readiness once every check of the GCS passed [s]. PX4 settles
for a while after a boot or an origin change ("horizontal position unstable", the heading
check, the ground station's first heartbeat, an accelerometer bias learnt without vision);
the wait ends as soon as PX4 reports armable, and PX4's own problems are shown as they
change."""


def not_ready(vehicle, since: float) -> str:
    """PX4's reasons for not being armable in its current mode: its health report's problems,
    else its STATUSTEXTs since `since` (monotonic s)."""
    readiness = getattr(vehicle, "readiness", None)
    texts = readiness.reasons() if readiness is not None and not readiness.ready else []
    return "; ".join(dict.fromkeys(texts)) or vehicle.refusal_reason(since)


async def wait_armable(
    flight, wait_s: float = ARMABLE_WAIT_S, modes: tuple[str, ...] = ARM_MODES
) -> str | None:
    """Wait up to `wait_s` [s] for PX4's "armable" in the current mode (the prearm bit, and the
    report's can-arm when PX4 sends one); None then, else the refusal to show. Only `modes`,
    those the GCS is about to arm in, are judged: Offboard or Land left as the intended mode
    by a landing says nothing of Hold, which the take-off switches to first (then arm's own
    refusal carries PX4's reasons). Each new set of PX4's reasons is shown once."""
    vehicle, clock = flight.vehicle, flight.clock
    deadline, shown = clock.now() + wait_s, ""
    while clock.now() < deadline:
        if vehicle.status.flight_mode not in modes:
            return None
        readiness = getattr(vehicle, "readiness", None)
        report_ok = readiness is None or readiness.ready
        if vehicle.status.health.get("is_armable", False) and report_ok:
            return None
        why = not_ready(vehicle, clock.now() - 2.0)
        if why and why != shown:
            flight.events.emit("preflight", f"waiting for PX4 to be ready: {why}")
            shown = why
        await clock.sleep(0.2)
    reasons = not_ready(vehicle, clock.now() - wait_s)
    return "refusing to arm: the autopilot reports not armable" + (
        f" after {wait_s:g} s (autopilot: {reasons})" if reasons else ""
    )

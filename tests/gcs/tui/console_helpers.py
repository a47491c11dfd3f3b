"""Helpers for the console tests: waiting on a running app, reading what a panel shows."""

from __future__ import annotations

import time
from collections.abc import Callable

# A short figure-eight (about 8 s per trial) so a console flight stays well under a minute.
SHORT = {
    "trajectory.scale": 0.8,
    "trajectory.omega": 1.2,
    "trajectory.spline_time": 1.5,
    "vehicle.takeoff_altitude": 1.5,
    "gate.timeout": 20.0,
    "learner.w_du": 0.1,
    "learner.first_equality": True,
    "geofence.max_step": 0.25,
    # a shared, loaded test machine stalls the mock's mocap now and then for 0.25-0.65 s
    # (seen with the other test worker flying); these tests are about the keyboard and the
    # panels, the mocap checks have tests of their own (tests/gcs/mocap/)
    "mocap.max_age_s": 1.0,
    "mocap.stamp_window_s": 1.0,
}


def shown(widget) -> str:
    """The plain text a Static-based panel shows now."""
    return str(widget.content)


def diagnosis(app) -> str:
    """The console's status line and the campaign's last events (for failure messages)."""
    from gcs.tui.widgets import CommandStatus

    lines = [f"status: {shown(app.query_one(CommandStatus))!r}"]
    c = getattr(app, "campaign", None)
    if c is not None:
        lines += [f"  {e.kind}: {e.message}" for e in c.events.history[-15:]]
    return "\n".join(lines)


async def wait_until(pilot, predicate: Callable[[], bool], timeout: float, what: str) -> float:
    """Let the app run until `predicate()` holds; returns the wait [s]; fails after `timeout`."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(
                f"timed out after {timeout:.0f} s waiting for {what}\n" + diagnosis(pilot.app)
            )
        await pilot.pause(0.05)
    return time.monotonic() - t0

"""What the views show, worked out from the engine's values: the campaign's snapshot, which
commands can run now, and the mocap stream as the GCS sees it."""

from __future__ import annotations

import math

import numpy as np

from gcs.engine.state import CampaignState, MocapStatus
from gcs.link.status import VehicleStatus

__all__ = ["REFUSED", "available_commands", "campaign_state", "mocap_status", "plot_data"]

REFUSED = ("bad", "rejected", "duplicate", "late")
"""Mocap counters of refused samples shown to the operator (gcs.mocap.client.MocapStats)."""


def available_commands(status, busy: str | None, trials_left: bool) -> dict[str, str | None]:
    """Each command -> None if it can run now, else the reason it cannot, for the vehicle's
    `status` (`gcs.link.status.VehicleStatus`, None before connecting), the command running
    (`busy`) and whether trials are left."""
    connected = status is not None and status.connected
    flying = status is not None and status.armed and not status.on_ground
    out: dict[str, str | None] = {}
    out["takeoff"] = (
        "not connected" if not connected else "already flying" if flying
        else f"busy: {busy}" if busy else None
    )  # fmt: skip
    trial_block = (
        "not connected" if not connected else f"busy: {busy}" if busy
        else "all trials flown" if not trials_left else None
    )  # fmt: skip
    out["trial"] = trial_block
    out["auto"] = trial_block
    out["pause"] = None if busy else "nothing running"
    out["hold"] = None if flying else "not flying"
    out["land"] = None if flying else "not flying"
    out["kill"] = None if status is not None and status.armed else "not armed"
    out["edit"] = None if not busy else f"busy: {busy}"
    return out


def mocap_status(mocap, max_age_s: float, now: float) -> MocapStatus:
    """The console's view of `mocap` (`gcs.mocap.client.MocapClient`, None before connecting)
    at `now` [s, monotonic], fresh while the newest sample is at most `max_age_s` old."""
    if mocap is None:
        return MocapStatus()
    latest = mocap.latest
    age = mocap.age_s(now) if latest is not None else math.inf
    pos = tuple(float(x) for x in latest.pos) if latest is not None else None
    return MocapStatus(
        receiving=latest is not None and age <= max_age_s,
        rate_hz=float(mocap.rate_hz),
        age_s=float(age),
        pos=pos,
        refused={k: v for k, v in mocap.stats.as_dict().items() if k in REFUSED},
        alarm=mocap.alarm,
    )


def campaign_state(c) -> CampaignState:
    """The snapshot of campaign `c` (`gcs.engine.campaign.Campaign`) every view renders."""
    f = c.flight
    return CampaignState(
        phase=f.phase,
        phase_since=f.phase_since,
        j=c.next_j,
        n_trials=c.n_trials,
        completed=len(c.results),
        vehicle=c.vehicle.status if c.vehicle is not None else VehicleStatus(),
        mocap=c._mocap_status(),
        gate=c._gate_view,
        results=tuple(c.results),
        paused=c.paused,
        busy=c.busy,
        pilot_control=f.pilot_control,
        session_dir=str(c.session.path) if c.session is not None else None,
        last_warning=f.last_warning,
        commands=c.available_commands(),
    )


def plot_data(c) -> dict[str, np.ndarray]:
    """Arrays for a live N-E plot of campaign `c`: `desired` (N, 3) desired path at t_y,
    `input` (N, 3) the setpoints of the current U_j at t_u, `actual` (K, 3) this trial's mocap
    path so far, `previous` (K', 3) the last trial's path. NED metres."""
    rec = c._recording
    if rec is not None:
        samples = rec.samples()
        c._current_path = np.array([s.pos for s in samples], float).reshape(-1, 3)
    return {
        "desired": np.asarray(c.grid.y_desired_full),
        "input": c.grid.full_setpoints(c.U),
        "actual": c._current_path,
        "previous": c._previous_path,
    }

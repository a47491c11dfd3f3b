"""The campaign's observable state: small frozen snapshots that every view renders.

A snapshot is built on demand (`Campaign.state`) from the engine's current values; views never
mutate it and never reach into the engine for anything else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from gcs.link.vehicle import VehicleStatus

__all__ = ["PHASES", "CampaignState", "GateView", "MocapStatus", "TrialResult"]

PHASES = (
    "idle",  # built, not connected
    "connecting",
    "ready",  # connected, on the ground
    "takeoff",
    "hover",  # in offboard at the hover point, between trials
    "gate",  # waiting at the initial-state gate
    "trial",  # streaming U_j
    "return",  # back at the hover point, recording the last outputs
    "learn",  # resampling and updating the learner
    "hold",  # PX4 Hold (after an abort or on request)
    "land",
    "landed",
    "link-lost",
    "pilot",  # the vehicle left offboard: a pilot has control
    "killed",
    "done",
    "error",
)


@dataclass(frozen=True)
class MocapStatus:
    """Mocap as the GCS sees it: `rate_hz` over a sliding window, `age_s` of the newest sample,
    `pos` its NED position [m] (None before the first sample), `receiving` age within limits."""

    receiving: bool = False
    rate_hz: float = 0.0
    age_s: float = math.inf
    pos: tuple[float, float, float] | None = None
    refused: dict[str, int] = field(default_factory=dict)  # bad/rejected/duplicate/late counts
    alarm: str | None = None  # gcs.mocap.checks: why the stream is not trusted


@dataclass(frozen=True)
class GateView:
    """The initial-state gate of the current trial: state "WAIT" | "PASS" | "TIMEOUT", distance
    [m] and speed [m/s] against their thresholds, dwell left and time waited [s]."""

    state: str
    distance: float
    speed: float
    radius: float
    speed_limit: float
    dwell_left: float
    elapsed: float


@dataclass(frozen=True)
class TrialResult:
    """One flown (or attempted) trial.

    `e_pos` is eq. 3.2 over the whole trajectory on the learning axes [m], `e_pos_window` the
    same over the main shape only (the figure-eight without its splines); `ratio` is
    e_pos_j / e_pos_0 and `change` (e_pos_j - e_pos_{j-1}) / e_pos_{j-1} as fractions, against
    the last trial that flew ("ok"); None where undefined (aborted trials, j = 0).
    `update_ms` is the learner update time [ms] (NaN when it did not run); `flown_again`: an
    aborted attempt whose trial was flown again (a row of `summary.json["final"]` only).
    """

    j: int
    status: str
    e_pos: float | None = None
    e_pos_window: float | None = None
    ratio: float | None = None
    ratio_window: float | None = None
    change: float | None = None
    change_window: float | None = None
    update_ms: float = math.nan
    gate_wait_s: float = math.nan
    n_mocap: int = 0
    n_setpoints: int = 0
    max_deviation: float = math.nan
    learner_note: str = ""
    flown_again: bool = False

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def summary_row(self) -> dict[str, Any]:
        """The row of `summary.json` / `summary.csv` (issue 4's schema exactly)."""
        um = self.update_ms
        return {
            "j": self.j,
            "e_pos": self.e_pos,
            "ratio": self.ratio,
            "change": self.change,
            "update_ms": None if um is None or not math.isfinite(um) else float(um),
            "status": self.status,
        }


@dataclass(frozen=True)
class CampaignState:
    """Everything a view shows. `j` is the index of the current (or next) trial, `completed` the
    number of trials recorded, `phase_since` the monotonic time the phase began [s],
    `commands` maps each command name to None (available) or the reason it is not."""

    phase: str
    phase_since: float
    j: int
    n_trials: int
    completed: int
    vehicle: VehicleStatus
    mocap: MocapStatus
    gate: GateView | None
    results: tuple[TrialResult, ...]
    paused: bool
    busy: str | None
    pilot_control: bool
    session_dir: str | None
    last_warning: str = ""
    commands: dict[str, str | None] = field(default_factory=dict)

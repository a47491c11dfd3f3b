"""Fixed, deterministic console states (no flight) for the snapshot and screen tests: the
engine's `CampaignState` at two moments of a campaign, synthetic N-E paths (seeded) and
events with fixed times."""

from __future__ import annotations

import numpy as np

from gcs.engine.events import Event
from gcs.engine.state import CampaignState, GateView, MocapStatus, TrialResult
from gcs.link.vehicle import VehicleStatus
from gcs.tui.widgets import ConsoleView

HEALTH_OK = {
    "is_gyrometer_calibration_ok": True,
    "is_accelerometer_calibration_ok": True,
    "is_magnetometer_calibration_ok": True,
    "is_local_position_ok": True,
    "is_global_position_ok": False,
    "is_home_position_ok": True,
    "is_armable": True,
}


def figure_eight(n: int = 240, scale: float = 1.0, altitude: float = 1.5) -> np.ndarray:
    """A figure-eight (n, 3) NED [m] (eq. 3.1 shape), for plotting only."""
    s = np.linspace(0.0, 2 * np.pi, n)
    return np.stack([scale * np.sin(s), scale * np.sin(s) * np.cos(s), np.full(n, -altitude)], 1)


def lagged(path: np.ndarray, lag: int, gain: float, seed: int) -> np.ndarray:
    """`path` delayed by `lag` samples and shrunk by `gain`, with seeded 5 mm noise."""
    rng = np.random.default_rng(seed)
    out = np.roll(path, lag, axis=0) * np.array([gain, gain, 1.0])
    out[:lag] = path[0]
    return out + rng.normal(0.0, 0.005, out.shape) * np.array([1, 1, 0])


def _events(specs) -> list[Event]:
    return [
        Event(t=100.0 + t, wall=1.7e9 + t, kind=kind, message=msg, level=level, j=j)
        for t, kind, msg, level, j in specs
    ]


def streaming_view() -> tuple[ConsoleView, list[Event]]:
    """Trial 1 of 3 streaming, one trial done: gate passed, plots half drawn."""
    desired = figure_eight()
    results = (
        TrialResult(j=0, status="ok", e_pos=0.1432, ratio=1.0, change=None, update_ms=412.0),
    )
    state = CampaignState(
        phase="trial",
        phase_since=200.0,
        j=1,
        n_trials=3,
        completed=1,
        vehicle=VehicleStatus(
            connected=True,
            armed=True,
            flight_mode="OFFBOARD",
            landed_state="IN_AIR",
            position=(0.31, 0.12, -1.5),
            velocity=(0.6, 0.3, 0.0),
            t_position=204.0,
            battery_percent=87.0,
            battery_voltage=15.9,
            health_all_ok=True,
            health=HEALTH_OK,
        ),
        mocap=MocapStatus(receiving=True, rate_hz=120.0, age_s=0.006, pos=(0.312, 0.118, -1.502)),
        gate=GateView("PASS", 0.012, 0.018, 0.05, 0.05, 0.0, 2.4),
        results=results,
        paused=False,
        busy="trial",
        pilot_control=False,
        session_dir="sessions/20260101-120000",
        commands={
            "takeoff": "already flying",
            "trial": "busy: trial",
            "auto": "busy: trial",
            "pause": None,
            "hold": None,
            "land": None,
            "kill": None,
            "edit": "busy: trial",
        },
    )
    plot = {
        "desired": desired,
        "input": desired * np.array([1.05, 1.05, 1.0]),
        "actual": lagged(desired, 10, 0.93, seed=2)[:130],
        "previous": lagged(desired, 14, 0.85, seed=1),
    }
    events = _events(
        [
            (0.0, "link", "autopilot connected on udpin://0.0.0.0:14540", "info", None),
            (0.5, "preflight", "preflight checks passed", "info", None),
            (1.0, "phase", "takeoff", "info", None),
            (9.0, "phase", "hovering at the start point", "info", None),
            (12.0, "gate", "trial 0: gate passed after 2.1 s", "info", 0),
            (
                24.0,
                "trial_result",
                "j=0   e_pos=0.1432 m  ratio=100.0 %  change=- %  update=412 ms  ok",
                "info",
                0,
            ),
            (25.0, "mocap", "mocap rate dipped to 88 Hz for 0.3 s", "warning", None),
            (27.5, "gate", "trial 1: gate passed after 2.4 s", "info", 1),
            (27.6, "phase", "trial 1: streaming U_1", "info", 1),
        ]
    )
    return ConsoleView(state, plot, now=204.2), events


def finished_view() -> tuple[ConsoleView, list[Event]]:
    """A finished 3-trial campaign on the ground: table full, curve falling, commands off."""
    desired = figure_eight()
    results = (
        TrialResult(j=0, status="ok", e_pos=0.1432, ratio=1.0, change=None, update_ms=412.0),
        TrialResult(j=1, status="ok", e_pos=0.0161, ratio=0.1124, change=-0.8876,
                    update_ms=388.0),
        TrialResult(j=2, status="ok", e_pos=0.0069, ratio=0.0482, change=-0.5714,
                    update_ms=395.0),
    )  # fmt: skip
    state = CampaignState(
        phase="landed",
        phase_since=300.0,
        j=3,
        n_trials=3,
        completed=3,
        vehicle=VehicleStatus(
            connected=True,
            armed=False,
            flight_mode="LAND",
            landed_state="ON_GROUND",
            position=(0.0, 0.0, 0.0),
            velocity=(0.0, 0.0, 0.0),
            t_position=304.0,
            battery_percent=71.0,
            battery_voltage=15.2,
            health_all_ok=True,
            health=HEALTH_OK,
        ),
        mocap=MocapStatus(receiving=True, rate_hz=120.0, age_s=0.004, pos=(0.002, -0.001, 0.0)),
        gate=GateView("PASS", 0.008, 0.011, 0.05, 0.05, 0.0, 1.9),
        results=results,
        paused=False,
        busy=None,
        pilot_control=False,
        session_dir="sessions/20260101-120000",
        commands={
            "takeoff": None,
            "trial": "all trials flown",
            "auto": "all trials flown",
            "pause": "nothing running",
            "hold": "not flying",
            "land": "not flying",
            "kill": "not armed",
            "edit": None,
        },
    )
    plot = {
        "desired": desired,
        "input": desired * np.array([1.12, 1.12, 1.0]),
        "actual": np.zeros((0, 3)),
        "previous": lagged(desired, 2, 0.99, seed=3),
    }
    events = _events(
        [
            (0.0, "link", "autopilot connected on udpin://0.0.0.0:14540", "info", None),
            (
                24.0,
                "trial_result",
                "j=0   e_pos=0.1432 m  ratio=100.0 %  change=- %  update=412 ms  ok",
                "info",
                0,
            ),
            (
                40.0,
                "trial_result",
                "j=1   e_pos=0.0161 m  ratio=11.2 %  change=-88.8 %  update=388 ms  ok",
                "info",
                1,
            ),
            (
                55.0,
                "trial_result",
                "j=2   e_pos=0.0069 m  ratio=4.8 %  change=-57.1 %  update=395 ms  ok",
                "info",
                2,
            ),
            (56.0, "failsafe", "example: a failsafe line is red", "error", None),
            (60.0, "phase", "landed and disarmed", "info", None),
        ]
    )
    return ConsoleView(state, plot, now=312.5), events

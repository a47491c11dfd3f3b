"""A fake flight and a fake clock for the policy and recovery tests: they record what the
recoveries command and let simulated time pass in microseconds of real time."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

import numpy as np

from gcs.engine.errors import CampaignError
from mission.config import load_config


class FakeClock:
    """Monotonic time that moves only when something sleeps on it."""

    def __init__(self, t: float = 1000.0):
        self.t = t
        self.hooks: list = []  # callables(now) run after every sleep (the world moving on)

    def now(self) -> float:
        return self.t

    async def sleep(self, seconds: float) -> None:
        self.t += max(float(seconds), 1e-6)
        for hook in list(self.hooks):
            hook(self.t)
        await asyncio.sleep(0)


@dataclass
class FakeStatus:
    connected: bool = True
    armed: bool = True
    in_air: bool = True
    on_ground: bool = False
    flight_mode: str = "OFFBOARD"
    t_position: float = float("nan")
    t_target: float = float("nan")


@dataclass
class FakeVehicle:
    status: FakeStatus = field(default_factory=FakeStatus)
    sender_lock: object = None


class FakeEvents:
    def __init__(self):
        self.emitted: list[tuple[str, str]] = []

    def emit(self, kind: str, message: str, **data) -> None:
        self.emitted.append((kind, message))


class FakeFlight:
    """What the recoveries use of `gcs.engine.flight.Flight`, each command logged in `calls`.

    `goto_abort` is what a goto returns; `land_error`/`hold_error` make those commands fail
    as PX4's refusal would; `mocap_back_at` [s] is when mocap comes back (None: never);
    `link_back_at` [s] is when telemetry flows again (None: never)."""

    def __init__(self, clock: FakeClock, **overrides):
        self.clock = clock
        self.cfg = load_config(None, overrides)
        self.vehicle = FakeVehicle()
        self.events = FakeEvents()
        self.start = np.array([0.0, 0.0, -1.5])
        self.calls: list[str] = []
        self.phase = "trial"
        self.streaming = True
        self.offboard_confirmed = True
        self.pilot_control = False
        self.mode_doubt = None
        self.goto_abort = None
        self.land_error: str | None = None
        self.hold_error: str | None = None
        self.mocap_back_at: float | None = 0.0  # fresh mocap from the start
        self.link_back_at: float | None = 0.0
        self.has_global_position = True  # PX4's Hold can run
        self.warnings: list[str] = []

    # what the recoveries read
    def mocap_pos(self):
        back = self.mocap_back_at
        return None if back is None or self.clock.now() < back else np.zeros(3)

    def global_position(self) -> bool:
        return self.has_global_position

    def link_fresh(self, max_age_s: float) -> bool:
        back = self.link_back_at
        return back is not None and self.clock.now() >= back

    # what they command
    def set_phase(self, phase: str, message: str = "") -> None:
        self.phase = phase

    def warn(self, kind: str, message: str, **data) -> None:
        self.warnings.append(message)

    def hold_here(self) -> None:
        self.calls.append("hold_here")

    async def goto(self, target):
        self.calls.append("goto")
        return self.goto_abort

    async def stop_stream(self) -> None:
        self.calls.append("stop_stream")
        self.streaming = False

    def release(self) -> None:
        self.calls.append("release")

    async def refresh_mode(self) -> None:
        self.calls.append("refresh_mode")

    async def hold(self) -> None:
        self.calls.append("hold")
        if self.hold_error:
            raise CampaignError(self.hold_error)
        self.phase = "hold"

    async def land(self, why: str) -> None:
        self.calls.append("land")
        if self.land_error:
            raise CampaignError(self.land_error)
        st = self.vehicle.status
        st.armed, st.in_air, st.on_ground = False, False, True
        self.phase = "landed"

    def recovered(self) -> bool:
        st = self.vehicle.status
        return (
            st.connected and self.link_fresh(0.5) and st.armed and st.in_air
            and not self.pilot_control and self.mocap_pos() is not None
            and self.phase not in ("landed", "killed", "pilot", "terminated")
        )  # fmt: skip

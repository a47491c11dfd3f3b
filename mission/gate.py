"""The initial-state gate: a trial starts only once the vehicle rests at the start point.

A pure state machine fed with (t, pos, vel) samples: PASS once the position has stayed within
`radius` of the target and the speed below `speed` continuously for `dwell` s; TIMEOUT if that
has not happened `timeout` s after `reset`. Both end states latch until the next `reset`.
This enforces the identical initial state of every trial (Arimoto's postulate P3 of the
reference), whose violation spoiled the reference's slow flights (section 4.3).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

GateState = Literal["WAIT", "PASS", "TIMEOUT"]


@dataclass(frozen=True)
class GateStatus:
    """One gate decision: state, distance [m] from the target, speed [m/s], dwell_left [s] still
    needed inside (the full dwell when outside, 0 on PASS), elapsed [s] since reset, inside:
    whether this sample satisfied radius and speed."""

    state: GateState
    distance: float
    speed: float
    dwell_left: float
    elapsed: float
    inside: bool = False


class InitialStateGate:
    """radius [m], speed [m/s], dwell [s] >= 0, timeout [s] > dwell."""

    def __init__(
        self, radius: float = 0.05, speed: float = 0.05, dwell: float = 1.0, timeout: float = 30.0
    ) -> None:
        for name, value, lo_ok in (
            ("radius", radius, False),
            ("speed", speed, False),
            ("dwell", dwell, True),
            ("timeout", timeout, False),
        ):
            if not (np.isfinite(value) and (value >= 0 if lo_ok else value > 0)):
                raise ValueError(f"{name}: must be {'>=' if lo_ok else '>'} 0, got {value!r}")
        if timeout <= dwell:
            raise ValueError(f"timeout: must exceed dwell ({dwell} s), got {timeout!r}")
        self.radius = float(radius)
        self.speed = float(speed)
        self.dwell = float(dwell)
        self.timeout = float(timeout)
        self._target: np.ndarray | None = None
        self._t0 = 0.0
        self._t_last: float | None = None
        self._inside_since: float | None = None
        self._final: GateStatus | None = None

    @classmethod
    def from_config(cls, gcfg) -> InitialStateGate:
        """From a `GateConfig`."""
        return cls(gcfg.radius, gcfg.speed, gcfg.dwell, gcfg.timeout)

    @property
    def target(self) -> np.ndarray | None:
        """(3,) NED target [m], None before the first reset."""
        return None if self._target is None else self._target.copy()

    def reset(self, t: float, target: Sequence[float]) -> None:
        """Start waiting at time t [s] for the NED point `target` (3,) [m]."""
        tgt = np.asarray(target, dtype=float)
        if tgt.shape != (3,) or not np.all(np.isfinite(tgt)):
            raise ValueError(f"target: expected 3 finite numbers (NED, m), got {target!r}")
        if not np.isfinite(t):
            raise ValueError(f"t: must be finite, got {t!r}")
        self._target = tgt
        self._t0 = float(t)
        self._t_last = None
        self._inside_since = None
        self._final = None

    def update(self, t: float, pos_ned: Sequence[float], vel_ned: Sequence[float]) -> GateStatus:
        """Feed one sample: time t [s] (not decreasing), NED position (3,) [m] and velocity (3,)
        [m/s]. Returns the gate's status after it."""
        if self._target is None:
            raise ValueError("update: call reset(t, target) first")
        if self._final is not None:
            return self._final
        p = np.asarray(pos_ned, dtype=float)
        v = np.asarray(vel_ned, dtype=float)
        if p.shape != (3,) or v.shape != (3,):
            raise ValueError(f"pos_ned/vel_ned: expected shape (3,), got {p.shape}, {v.shape}")
        if not np.isfinite(t):
            raise ValueError(f"t: must be finite, got {t!r}")
        if self._t_last is not None and t < self._t_last:
            raise ValueError(f"t: went backwards ({t} < {self._t_last})")
        self._t_last = float(t)
        elapsed = float(t) - self._t0
        distance = float(np.linalg.norm(p - self._target))
        speed = float(np.linalg.norm(v))
        ok = bool(np.isfinite(distance) and np.isfinite(speed))
        ok = ok and distance <= self.radius and speed <= self.speed
        if ok:
            if self._inside_since is None:
                self._inside_since = float(t)
            dwell_left = max(0.0, self.dwell - (float(t) - self._inside_since))
        else:
            self._inside_since = None
            dwell_left = self.dwell
        if ok and dwell_left <= 1e-12:
            state: GateState = "PASS"
            dwell_left = 0.0
        elif elapsed >= self.timeout:
            state = "TIMEOUT"
        else:
            state = "WAIT"
        status = GateStatus(state, distance, speed, dwell_left, elapsed, ok)
        if state != "WAIT":
            self._final = status
        return status

"""Plausibility of mocap samples: what a pose must satisfy before the GCS uses or forwards it.

One :class:`Plausibility` per mocap client judges every decoded sample, in arrival order, on
the client's ingest path (so every mocap source gets the same checks). A sample is

- ``bad``: a component is not finite or the position is outside ``bounds`` (NED, m);
- ``late``: its source stamp ``t_source`` [s, the source's clock] lags the receive time ``t``
  [s, GCS monotonic] by more than ``stamp_window_s`` beyond the smallest lag seen so far (the
  clock offset plus the network's best latency): a replay, a stalled source, or a stamp from
  another epoch (1970, 2038) in a running stream. A stamp *ahead* of the offset by more than
  the window is refused the same way (a source clock that jumped). Late samples raise no
  alarm: a stalled computer delivers them too, and the mocap age check acts on staleness;
- ``duplicate``: its ``t_source`` (or rmw_zenoh sequence number) does not increase;
- ``rejected``: it comes from a publisher other than the pinned one, or it jumps: the position
  moved more than ``max_jump * max(1, dt / jump_dt)`` [m] from the last accepted sample, ``dt``
  [s] apart (source stamps when both have one, else receive times).

Only accepted samples reach listeners, recorders and the vehicle. An *alarm* (latched, the
first reason kept) is raised by ``burst`` or more jumps or re-stamped poses (a stamp that does
not increase on a pose that moved) within ``burst_window_s``, and by a second publisher on the
key (identified by Zenoh source info or
the rmw_zenoh GID; publishers that send neither cannot be told apart, see the README's
"Security" section). The campaign aborts the trial on an alarm (cause "mocap implausible").

Not thread-safe: the mocap client calls :meth:`Plausibility.judge` under its own lock.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ACCEPTED", "Limits", "Plausibility", "Verdict", "outside_box"]

ACCEPTED = "ok"
VERDICTS = ("ok", "bad", "late", "duplicate", "rejected")
OFFSET_CREEP = 1e-3
"""Fraction of (lag - reference lag) by which the reference follows an accepted sample's lag:
the source clock may drift slowly against the GCS clock without ever being called late."""


@dataclass(frozen=True)
class Limits:
    """What a sample must satisfy (see the module docstring).

    ``bounds_min``/``bounds_max`` (3,) NED [m]; ``max_jump`` [m] per ``jump_dt`` [s];
    ``stamp_window_s`` [s]; ``burst`` implausible samples within ``burst_window_s`` [s] raise
    the alarm; ``publisher`` the pinned publisher id ("" accepts any, but a second one raises
    the alarm).
    """

    bounds_min: tuple[float, float, float] = (-1e3, -1e3, -1e3)
    bounds_max: tuple[float, float, float] = (1e3, 1e3, 1e3)
    max_jump: float = 0.15
    jump_dt: float = 1.0 / 30.0
    stamp_window_s: float = 0.5
    burst: int = 5
    burst_window_s: float = 1.0
    publisher: str = ""

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.bounds_min, float), np.asarray(self.bounds_max, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo) & np.isfinite(hi)):
            raise ValueError("bounds: expected two finite (3,) corners (NED, m)")
        if np.any(hi <= lo):
            raise ValueError(f"bounds: max {hi} must exceed min {lo} on every axis")
        for name in ("max_jump", "jump_dt", "stamp_window_s", "burst_window_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        if self.burst < 1:
            raise ValueError(f"burst: must be >= 1, got {self.burst!r}")

    @classmethod
    def from_config(cls, cfg) -> Limits:
        """From a `mission.config.Config`: bounds the geofence grown by mocap.bounds_margin,
        jumps per sample at safety.min_mocap_rate, the window, the pinned publisher."""
        m, gf = cfg.mocap, cfg.geofence
        grow = m.bounds_margin
        return cls(
            bounds_min=tuple(float(v) - grow for v in gf.min),
            bounds_max=tuple(float(v) + grow for v in gf.max),
            max_jump=m.max_jump,
            jump_dt=1.0 / cfg.safety.min_mocap_rate,
            stamp_window_s=m.stamp_window_s,
            publisher=m.publisher,
        )


@dataclass(frozen=True, slots=True)
class Verdict:
    """``kind`` one of :data:`VERDICTS`; ``why`` for the operator ("" when accepted)."""

    kind: str
    why: str = ""

    @property
    def ok(self) -> bool:
        return self.kind == ACCEPTED


_OK = Verdict(ACCEPTED)


def outside_box(pos, lo, hi) -> str | None:
    """Which axis of ``pos`` (3,) NED [m] lies outside the box ``lo``..``hi``, or None."""
    for i, axis in enumerate("ned"):
        v = float(pos[i])
        if not lo[i] <= v <= hi[i]:
            return f"{axis} = {v:.3g} m outside [{lo[i]:g}, {hi[i]:g}]"
    return None


class Plausibility:
    """Judges samples one by one against :class:`Limits`, keeping the state it needs: the
    last accepted sample, the reference lag of the source clock, the publishers seen and the
    recent implausible samples."""

    def __init__(self, limits: Limits | None = None) -> None:
        self.limits = limits or Limits()
        self.alarm: str | None = None
        self.publishers: set[str] = set()
        self._last_t: float | None = None
        self._last_ts: float | None = None
        self._last_pos: np.ndarray | None = None
        self._lag: float | None = None
        self._last_seq: dict[str, int] = {}
        self._recent: collections.deque[float] = collections.deque()

    def judge(
        self,
        t: float,
        pos,
        q,
        t_source: float | None = None,
        publisher: str | None = None,
        seq: int | None = None,
    ) -> Verdict:
        """The verdict on one sample received at ``t`` [s, GCS monotonic]: ``pos`` (3,) NED [m],
        ``q`` (4,) w x y z, ``t_source`` [s] or None, ``publisher`` an id or None, ``seq`` the
        publisher's sequence number or None. Accepted samples update the state."""
        lim = self.limits
        p = np.asarray(pos, float)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(np.asarray(q, float)))):
            return Verdict("bad", "pose has non-finite values")
        if t_source is not None and not math.isfinite(t_source):
            return Verdict("bad", "source stamp is not finite")
        where = outside_box(p, lim.bounds_min, lim.bounds_max)
        if where is not None:
            return Verdict("bad", f"position {where} (the geofence plus mocap.bounds_margin)")
        if publisher is not None:
            self.publishers.add(publisher)
        if lim.publisher:
            if publisher != lim.publisher:
                return Verdict("rejected", f"publisher {publisher} is not mocap.publisher")
        elif len(self.publishers) > 1:
            self._raise(f"more than one publisher on the key: {', '.join(sorted(self.publishers))}")
        # a repeated pose is harmless (refused, counted); the same stamp on another pose is not
        moved = self._last_pos is not None and bool(np.any(p != self._last_pos))
        if seq is not None and publisher is not None:
            last = self._last_seq.get(publisher)
            if last is not None and seq <= last:
                why = f"sequence number {seq} after {last}"
                return self._implausible(t, "duplicate", why, burst=moved)
        if t_source is not None:
            if self._last_ts is not None and t_source <= self._last_ts:
                why = f"source stamp {t_source:.6f} s not after {self._last_ts:.6f} s"
                return self._implausible(t, "duplicate", why, burst=moved)
            lag = t - t_source
            if self._lag is not None and abs(lag - self._lag) > lim.stamp_window_s:
                return self._implausible(
                    t, "late", f"source stamp off by {lag - self._lag:+.3g} s "
                    f"(mocap.stamp_window_s {lim.stamp_window_s:g} s)", burst=False,
                )  # fmt: skip
        if self._last_pos is not None:
            if t_source is not None and self._last_ts is not None:
                dt = t_source - self._last_ts
            else:
                dt = t - self._last_t
            bound = lim.max_jump * max(1.0, dt / lim.jump_dt)
            step = float(np.linalg.norm(p - self._last_pos))
            if step > bound:
                return self._implausible(
                    t, "rejected", f"jump of {step:.3f} m in {dt * 1e3:.0f} ms "
                    f"(mocap.max_jump {lim.max_jump:g} m per {lim.jump_dt * 1e3:.0f} ms)",
                )  # fmt: skip
        # accepted
        self._last_t, self._last_pos = t, p
        if t_source is not None:
            self._last_ts = t_source
            lag = t - t_source
            if self._lag is None or lag < self._lag:
                self._lag = lag
            else:
                self._lag += OFFSET_CREEP * (lag - self._lag)
        if seq is not None and publisher is not None:
            self._last_seq[publisher] = seq
        return _OK

    def _implausible(self, t: float, kind: str, why: str, burst: bool = True) -> Verdict:
        if not burst:
            return Verdict(kind, why)
        lim = self.limits
        recent = self._recent
        recent.append(t)
        while recent and recent[0] < t - lim.burst_window_s:
            recent.popleft()
        if len(recent) >= lim.burst:
            self._raise(f"{len(recent)} implausible samples within {lim.burst_window_s:g} s "
                        f"(last: {kind}, {why})")  # fmt: skip
        return Verdict(kind, why)

    def _raise(self, why: str) -> None:
        if self.alarm is None:
            self.alarm = why


def stream_alarm(mocap) -> str | None:
    """Why the stream is not trusted (its latched alarm, `Plausibility`), or None."""
    alarm = getattr(mocap, "alarm", None)
    return f"mocap implausible: {alarm}" if alarm else None


def outside_fence(mocap, cfg) -> str | None:
    """Where the newest measured position is outside `geofence.min`/`max`, or None."""
    latest = mocap.latest
    if latest is not None:
        gf = cfg.geofence
        where = outside_box(latest.pos, gf.min, gf.max)
        if where is not None:
            return f"outside the geofence: measured {where} (geofence.min / geofence.max)"
    return None

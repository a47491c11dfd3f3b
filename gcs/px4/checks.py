"""Is the vehicle ready to fly on mocap? The check of `gcs px4 check` and of every arming.

It reads the parameters of `gcs.px4.params.PARAMS`, makes sure the EKF has an origin (setting
`vehicle.origin` when it has none: PX4 allows Hold and RTL only with a global position,
`src/modules/commander/ModeUtil/mode_requirements.cpp`), and looks at the live state: the mocap
rate at the vehicle (PX4's `uorb top` in its MAVLink shell), the latency from capture to the
autopilot (to set EKF2_EV_DELAY with `mocap.timestamp = "arrival"`), PX4's local position
against mocap and its attitude against mocap's. The EKF origin is made sure of first: the
parameter rows advise against a Hold failsafe action without it. The result is one table:
item, value, required, why, status.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import re
import statistics
import time
from dataclasses import dataclass, field

from gcs.px4 import params as px4params
from gcs.px4.gaps import estimate_gaps

__all__ = [
    "CheckReport",
    "Row",
    "measure_latency_ms",
    "parse_uorb_top",
    "run_check",
    "vehicle_mocap_rate",
]


@dataclass(frozen=True)
class Row:
    """One line of the readiness table; `status` "ok", "wrong" (not ready), "advice" (a
    warning) or "unreadable" (not ready)."""

    item: str
    value: str
    required: str
    why: str
    status: str


@dataclass
class CheckReport:
    rows: list[Row] = field(default_factory=list)
    values: dict[str, float | int | None] = field(default_factory=dict)
    latency_ms: float | None = None
    vehicle_rate_hz: float | None = None
    origin: tuple[float, float, float] | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def ready(self) -> bool:
        return all(r.status in ("ok", "advice") for r in self.rows)

    @property
    def problems(self) -> list[Row]:
        return [r for r in self.rows if r.status not in ("ok", "advice")]

    def table(self) -> str:
        """The table as text, one row per item."""
        head = ("item", "value", "required", "status", "why")
        lines = [(r.item, r.value, r.required, r.status, r.why) for r in self.rows]
        widths = [max(len(str(x[i])) for x in [head, *lines]) for i in range(4)]
        out = []
        for row in [head, *lines]:
            cells = [str(row[i]).ljust(widths[i]) for i in range(4)]
            out.append("  ".join(cells) + "  " + str(row[4]))
        out.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * 3)
        return "\n".join(out + self.notes)

    def summary(self) -> str:
        """The problems in one line, e.g. for an error message."""
        return "; ".join(f"{r.item} = {r.value} (required {r.required})" for r in self.problems)


def _fmt(v) -> str:
    if v is None:
        return "?"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


async def read_params(vehicle, names=None) -> dict[str, float | int | None]:
    """The values of `names` (default: the whole table), None where unreadable."""
    out: dict[str, float | int | None] = {}
    for name in names or px4params.all_names():
        try:
            out[name] = await vehicle.get_param(name, px4params.kind_of(name))
        except Exception:
            out[name] = None
    return out


UORB_TOP = "uorb top -1 vehicle_visual_odometry"
_SCREEN_CODES = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")  # ESC[2J, ESC[K, ... of `uorb top`


def parse_uorb_top(text: str) -> dict[str, float]:
    """Topic -> RATE [Hz] of its first instance, from the output of PX4's `uorb top`
    (uORBDeviceMaster.cpp showTop: a header `TOPIC NAME INST #SUB RATE #Q SIZE`, then one row
    per topic instance; every line starts with the screen code ESC[K)."""
    rates: dict[str, float] = {}
    cols: list[str] | None = None
    for line in _SCREEN_CODES.sub("", text).splitlines():
        fields = line.split()
        if line.startswith("TOPIC NAME"):
            cols = fields[2:]
        elif cols is not None and "RATE" in cols and len(fields) == len(cols) + 1:
            with contextlib.suppress(ValueError):
                rates.setdefault(fields[0], float(fields[1 + cols.index("RATE")]))
    return rates


async def vehicle_mocap_rate(vehicle) -> float | None:
    """Vision samples per second arriving at the autopilot [Hz] (the RATE of
    vehicle_visual_odometry in PX4's `uorb top -1`, sampled over 2 s), None when the
    autopilot's shell does not say."""
    text = await vehicle.shell(UORB_TOP)
    return parse_uorb_top(text).get("vehicle_visual_odometry") if text else None


async def measure_latency_ms(vehicle, mocap, forward_rate_hz: float, n: int = 5) -> float | None:
    """Capture -> autopilot latency of a forwarded pose [ms], the value for EKF2_EV_DELAY:
    the mocap pipeline (source stamp to GCS receive, when the source's clock is this
    computer's), half the forwarding period (a pose waits for its slot), and half the round
    trip of a parameter read (PARAM_REQUEST_READ -> PARAM_VALUE) for the link."""
    rtts, ages = [], []
    offset = time.time() - time.monotonic()
    for _ in range(n):
        t0 = time.monotonic()
        try:
            await vehicle.get_param("COM_OF_LOSS_T", float)
        except Exception:
            continue
        rtts.append(time.monotonic() - t0)
        s = mocap.latest if mocap is not None else None
        if s is not None and s.t_source is not None:
            ages.append(s.t + offset - s.t_source)
    if not rtts:
        return None
    link = statistics.median(rtts) / 2.0
    ages = [a for a in ages if 0.0 <= a < 0.5]  # else the source's clock is another one
    pipeline = statistics.median(ages) if ages else 0.0
    return 1e3 * (pipeline + link + 0.5 / forward_rate_hz)


async def ensure_origin(vehicle, origin_cfg, set_it: bool = True):
    """The EKF origin; set from `origin_cfg` (lat, lon, alt) when the autopilot has none."""
    origin = await vehicle.origin()
    if origin is None and set_it:
        await vehicle.set_origin(*origin_cfg)
        for _ in range(10):
            origin = await vehicle.origin(timeout_s=1.0)
            if origin is not None:
                break
            await asyncio.sleep(0.2)
    return origin


async def run_check(vehicle, mocap, cfg, *, set_origin: bool = True, params: bool = True,
                    measure: bool = True) -> CheckReport:  # fmt: skip
    """The readiness check. `set_origin`: set `vehicle.origin` when the EKF has none;
    `params`: check the parameter table; `measure`: measure the rate at the vehicle and the
    latency (a few seconds)."""
    rep = CheckReport()
    sf = cfg.safety
    latency = None
    if measure:
        rate = await vehicle_mocap_rate(vehicle)
        rep.vehicle_rate_hz = rate
        latency = await measure_latency_ms(vehicle, mocap, cfg.mocap.forward_rate)
        rep.latency_ms = latency
    try:
        rep.origin = await ensure_origin(vehicle, cfg.vehicle.origin, set_origin)
    except Exception as exc:
        rep.notes.append(f"setting the EKF origin failed: {exc}")
    o = rep.origin
    if params:
        rep.values = await read_params(vehicle)
        rows = px4params.evaluate(rep.values, latency, timestamp=cfg.mocap.timestamp,
                                  global_position=o is not None)  # fmt: skip
        for r in rows:
            rep.rows.append(Row(r.name, _fmt(r.value), r.required, r.why, r.status))
    global_ok = bool(vehicle.status.health.get("is_global_position_ok", False))
    rep.rows.append(
        Row("EKF origin", "none" if o is None else f"{o[0]:.6f}, {o[1]:.6f}, {o[2]:.1f} m",
            "set", "Hold and RTL need a global position (set from vehicle.origin); without "
            "one the GCS lands instead of Hold", "ok" if o is not None or global_ok else "advice")
    )  # fmt: skip
    # live state
    ms_rate = float(mocap.rate_hz) if mocap is not None else 0.0
    rep.rows.append(
        Row("mocap rate at the GCS", f"{ms_rate:.0f} Hz", f">= {sf.min_mocap_rate:g} Hz",
            "mocap must reach the GCS", "ok" if ms_rate >= sf.min_mocap_rate else "wrong")
    )  # fmt: skip
    sent = vehicle.forward_rate()
    if measure:
        v = rep.vehicle_rate_hz
        lo = min(sf.min_mocap_rate, 0.9 * cfg.mocap.forward_rate)
        rep.rows.append(
            Row("mocap rate at the vehicle",
                f"{v:.0f} Hz" if v is not None else f"not reported (sent {sent:.0f} Hz)",
                f">= {lo:g} Hz", "EKF2 needs 30-50 Hz of vision",
                "ok" if (v if v is not None else sent) >= lo else "wrong")
        )  # fmt: skip
        rep.rows.append(
            Row("latency capture -> PX4", "?" if latency is None else f"{latency:.0f} ms",
                "= EKF2_EV_DELAY" if cfg.mocap.timestamp == "arrival" else "(capture time sent)",
                "measured for EKF2_EV_DELAY", "advice" if latency is None
                else "ok")
        )  # fmt: skip
    st = vehicle.status
    gap, att = estimate_gaps(mocap.latest if mocap is not None else None, st, time.monotonic())
    rep.rows.append(
        Row("position gap mocap - PX4", "?" if math.isnan(gap) else f"{gap:.2f} m",
            f"<= {sf.max_estimate_gap:g} m", "PX4 must fly where mocap says it is",
            "ok" if math.isfinite(gap) and gap <= sf.max_estimate_gap else "wrong")
    )  # fmt: skip
    rep.rows.append(
        Row("attitude gap mocap - PX4", "?" if math.isnan(att) else f"{att:.0f} deg",
            f"<= {sf.max_attitude_gap:g} deg",
            "a rigid body with a wrong forward axis flies a rotated frame",
            "ok" if math.isfinite(att) and att <= sf.max_attitude_gap else "wrong")
    )  # fmt: skip
    local_ok = bool(st.health.get("is_local_position_ok", False))
    rep.rows.append(
        Row("PX4 local position", "valid" if local_ok else "invalid", "valid",
            "EKF2 fuses the forwarded mocap", "ok" if local_ok else "wrong")
    )  # fmt: skip
    return rep

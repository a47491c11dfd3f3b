"""Before arming: link, mocap rate and age, PX4's local position, then PX4's readiness check
(`gcs.px4.checks`: the parameters unless `safety.px4_checks` is off, the EKF origin, set when
missing, the position and attitude gaps) and PX4's own "armable"."""

from __future__ import annotations

import contextlib

from gcs.engine.errors import PreflightError
from gcs.engine.flight.readiness import wait_armable

__all__ = ["LIVE_ITEMS", "preflight", "preflight_problems"]

LIVE_ITEMS = ("position gap mocap - PX4", "attitude gap mocap - PX4", "PX4 local position",
              "mocap rate at the GCS")  # fmt: skip
"""Rows of the readiness check that may settle by waiting."""


def preflight_problems(cfg, vehicle, mocap_status) -> list[str]:
    """What stops arming now, for people: link, mocap trust, rate and age, PX4's position."""
    problems = []
    st = vehicle.status
    sf, mc = cfg.safety, cfg.mocap
    if not st.connected:
        problems.append("no MAVLink link")
    ms = mocap_status
    if ms.alarm:  # latched (gcs.mocap.checks): never arm on an untrusted stream
        problems.append(f"mocap implausible: {ms.alarm}")
    if ms.pos is None:
        problems.append(f"no mocap received on {mc.key!r} from {list(mc.endpoints)}")
    else:
        if ms.rate_hz < sf.min_mocap_rate:
            problems.append(
                f"mocap rate {ms.rate_hz:.0f} Hz below safety.min_mocap_rate "
                f"{sf.min_mocap_rate:g} Hz"
            )
        if ms.age_s > mc.max_age_s:
            problems.append(f"mocap is {ms.age_s:.2f} s old (mocap.max_age_s {mc.max_age_s})")
    if not st.health.get("is_local_position_ok", False):
        problems.append(
            "autopilot has no local position (is mocap forwarded / EKF2 vision on? "
            "`gcs px4 check` shows the parameters)"
        )
    return problems


async def preflight(flight, mocap_status, wait_s: float = 10.0) -> None:
    """Wait up to `wait_s` for `preflight_problems` to clear, then run the readiness check and
    wait for PX4's "armable". `mocap_status()` gives the console's MocapStatus. Raises
    PreflightError with every problem (the check's table when it fails)."""
    from gcs.px4.checks import run_check

    cfg, vehicle, mocap, clock = flight.cfg, flight.vehicle, flight.mocap, flight.clock
    deadline = clock.now() + wait_s
    while problems := preflight_problems(cfg, vehicle, mocap_status()):
        if clock.now() > deadline:
            msg = "refusing to arm: " + "; ".join(problems)
            table = ""
            if vehicle.status.connected:  # the readiness table says why
                with contextlib.suppress(Exception):
                    rep = await run_check(
                        vehicle, mocap, cfg, params=cfg.safety.px4_checks, measure=False
                    )
                    table = rep.table()
                    if rep.problems:
                        msg += "; " + rep.summary()
            flight.warn("preflight", msg, table=table)
            raise PreflightError(msg + (f"\n{table}" if table else ""))
        await clock.sleep(0.2)
    rep = await run_check(vehicle, mocap, cfg, params=cfg.safety.px4_checks, measure=False)
    for _ in range(3):  # the gaps settle within a second or two of fused mocap
        if rep.ready or not any(r.item in LIVE_ITEMS for r in rep.problems):
            break
        await clock.sleep(1.0)
        live = await run_check(vehicle, mocap, cfg, set_origin=False, params=False, measure=False)
        rep.rows = [r for r in rep.rows if r.item not in LIVE_ITEMS] + [
            r for r in live.rows if r.item in LIVE_ITEMS
        ]
    if not rep.ready:
        flight.warn("preflight", f"refusing to arm: {rep.summary()}", table=rep.table())
        raise PreflightError(f"refusing to arm: {rep.summary()}\n{rep.table()}")
    for row in rep.rows:
        if row.status == "advice":
            flight.warn("preflight", f"{row.item} = {row.value}: advised {row.required}")
    if flight.global_position() and (why := await wait_armable(flight)) is not None:
        flight.warn("preflight", why)  # without one the take-off arms in Offboard and waits
        raise PreflightError(why)
    flight.events.emit("preflight", "preflight checks passed", table=rep.table())

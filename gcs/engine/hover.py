"""The hover before the first trial, measured at the start point, and the gate fitted to it
(`mission.hover`): the flight's watch stops it like any step."""

from __future__ import annotations

import numpy as np

from gcs.engine.errors import CampaignError
from mission.hover import GateFit, HoverNoise, fit_gate

__all__ = ["POLL_S", "fit_to_hover", "measure_hover"]

POLL_S = 0.02
"""Sampling period of the hover [s]."""


async def measure_hover(flight, duration_s: float) -> HoverNoise | None:
    """`duration_s` [s] of the vehicle holding `flight.start`: mocap position and PX4's
    velocity every POLL_S. None when the watch stopped it (the abort stays pending for the
    caller) or too few samples came."""
    clock = flight.clock
    t_end = clock.now() + duration_s
    t, pos, vel = [], [], []
    while clock.now() < t_end:
        if flight.problem() is not None:
            return None
        p = flight.mocap_pos()
        if p is not None:
            t.append(clock.now())
            pos.append(p)
            vel.append(np.asarray(flight.vehicle.status.velocity, dtype=float))
        await clock.sleep(POLL_S)
    try:
        return HoverNoise.measure(t, pos, vel, flight.start)
    except ValueError as exc:
        flight.warn("gate", f"hover not measured: {exc}; the gate is used as configured")
        return None


async def fit_to_hover(flight, cfg) -> GateFit:
    """The gate to fly with: `cfg.gate` and `cfg.safety.max_deviation` fitted to
    `gate.fit_s` s of hover (as configured when 0). Said as an event; CampaignError when the
    vehicle cannot hold even `gate.max_radius`."""
    if cfg.gate.fit_s <= 0:
        return fit_gate(cfg.gate, cfg.safety, None)
    flight.set_phase("hover", f"measuring the hover at the start point ({cfg.gate.fit_s:g} s)")
    noise = await measure_hover(flight, cfg.gate.fit_s)
    fit = fit_gate(cfg.gate, cfg.safety, noise)
    data = {"radius": fit.radius, "speed": fit.speed, "max_deviation": fit.max_deviation}
    if fit.refusal:
        flight.warn("gate", fit.message(), **data)
        raise CampaignError(fit.message())
    if fit.widened:
        flight.warn("gate", fit.message(), **data)
    else:
        flight.events.emit("gate", fit.message(), **data)
    return fit

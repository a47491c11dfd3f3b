"""The faults the SITL bridge can inject, commanded on the control key as JSON.

The same commands as the simulated vehicle's control key take, for the faults that lie
outside a real autopilot (its surroundings): ``{"fault": "mocap_dropout", "duration": 2.0}``
(no poses), ``"mavlink_outage"`` (the relay drops every datagram, both ways),
``"setpoint_loss"`` (the relay drops the GCS's offboard setpoints,
`gcs.sitl.mavframes.SETPOINT_IDS`); ``duration`` [s] > 0, default forever, from now.
``{"fault": "clear"}`` ends every fault, ``{"fault": "clear", "name": NAME}`` one.
"""

from __future__ import annotations

import json
import math
import threading

__all__ = ["FAULTS", "BridgeFaults"]

FAULTS = ("mocap_dropout", "mavlink_outage", "setpoint_loss")


class BridgeFaults:
    """Active faults by name, each until a time [s, the caller's monotonic clock];
    thread-safe (commands arrive on Zenoh's thread, queries come from the bridge's loop)."""

    def __init__(self) -> None:
        self._until: dict[str, float] = {}
        self._lock = threading.Lock()

    def command(self, payload: bytes | str, now: float) -> str:
        """Apply one JSON command at ``now`` [s]; returns what it did (for the log). Raises
        ValueError for a command it does not take."""
        try:
            obj = json.loads(payload)
        except (ValueError, UnicodeDecodeError) as exc:
            raise ValueError(f"control: not JSON: {exc}") from None
        if not isinstance(obj, dict) or not isinstance(obj.get("fault"), str):
            raise ValueError('control: expected an object like {"fault": "mocap_dropout"}')
        name = obj.pop("fault")
        if name == "clear":
            target = obj.pop("name", None)
            if obj or (target is not None and target not in FAULTS):
                raise ValueError(f'control: "clear" takes only "name" (one of {FAULTS})')
            with self._lock:
                if target is None:
                    self._until.clear()
                else:
                    self._until.pop(target, None)
            return f"cleared {target or 'every fault'}"
        if name not in FAULTS:
            raise ValueError(f"control: fault {name!r} is not injected by the SITL bridge "
                             f"(it injects {', '.join(FAULTS)})")  # fmt: skip
        duration = obj.pop("duration", math.inf)
        if obj:
            raise ValueError(f"control: {name!r} takes only 'duration', got {sorted(obj)}")
        if (
            isinstance(duration, bool)
            or not isinstance(duration, int | float)
            or not (duration > 0)
        ):
            raise ValueError(f"control: 'duration' of {name!r} must be a number > 0 s")
        with self._lock:
            self._until[name] = now + float(duration)
        return f"{name} for {duration:g} s"

    def active(self, name: str, now: float) -> bool:
        """True while fault ``name`` is in force at ``now`` [s]."""
        with self._lock:
            return now < self._until.get(name, -math.inf)

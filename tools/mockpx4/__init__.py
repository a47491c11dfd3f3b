"""Mock PX4 autopilot: MAVLink 2 over UDP, mocap over Zenoh, physics from ``tools.sim``.

It behaves as PX4 does in a GPS-free mocap lab (``--px4``: release/1.14, or main of 2026,
the default; both also measured as PX4 SITL runs them), derived from PX4's source (each
module names the files it follows): ``requirements`` (mode requirements and arming checks),
``failsafe`` (the failsafe framework), ``estimator`` (EKF2's use of external vision),
``landdetector``, ``commander`` (modes, commands, navigator), ``px4params`` (parameters,
profiles ``fresh``/``lab``, reboot_required), ``reboot`` (the reboot command and a fresh
boot), ``messages`` (telemetry streams), ``shell`` (the MAVLink shell, nsh) and ``uorb`` (the
topics it publishes, ``uorb top``).

Run it as ``python -m tools.mockpx4`` (see ``cli``); embed with ``MockVehicle(Options(...))``.
"""

from .faults import Clear, Fault, FaultError, parse_control, parse_fault
from .modes import FlightMode

__all__ = ["Clear", "Fault", "FaultError", "FlightMode", "parse_control", "parse_fault"]

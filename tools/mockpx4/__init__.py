"""Mock PX4 autopilot: MAVLink 2 over UDP, mocap over Zenoh, physics from ``tools.sim``.

Run it as ``mockpx4`` or ``python -m tools.mockpx4`` (see ``cli``); embed with
``MockVehicle(Options(...))``.
"""

from .faults import Clear, Fault, FaultError, parse_control, parse_fault
from .modes import FlightMode

__all__ = ["Clear", "Fault", "FaultError", "FlightMode", "parse_control", "parse_fault"]

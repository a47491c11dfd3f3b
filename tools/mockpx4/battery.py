"""The battery drain model behind SYS_STATUS and BATTERY_STATUS."""

from __future__ import annotations


class Battery:
    """A battery that drains with the thrust drawn; state of charge 0..1.

    Current [A] = ``idle_current`` disarmed, else ``hover_current * (thrust/hover)^1.5`` where
    the thrust ratio is the specific force over g. Voltage per cell is linear in the charge
    (4.2 V full, 3.5 V empty) minus the internal resistance drop.
    """

    def __init__(
        self,
        capacity_mah: float = 1300.0,
        cells: int = 3,
        hover_current: float = 8.0,
        idle_current: float = 0.3,
        resistance: float = 0.02,
    ) -> None:
        self.capacity_mah = capacity_mah
        self.cells = cells
        self.hover_current = hover_current
        self.idle_current = idle_current
        self.resistance = resistance
        self.consumed_mah = 0.0
        self.current = idle_current
        self.override: float | None = None  # fault battery_low: reported charge

    @property
    def remaining(self) -> float:
        """State of charge 0..1 (the fault override if set)."""
        soc = max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)
        return min(soc, self.override) if self.override is not None else soc

    @property
    def voltage(self) -> float:
        """Pack voltage [V]."""
        return self.cells * (3.5 + 0.7 * self.remaining) - self.resistance * self.current

    def step(self, dt: float, armed: bool, thrust_ratio: float) -> None:
        """Drain for ``dt`` [s]."""
        if armed:
            self.current = self.hover_current * max(thrust_ratio, 0.0) ** 1.5 + self.idle_current
        else:
            self.current = self.idle_current
        self.consumed_mah += self.current * dt / 3.6

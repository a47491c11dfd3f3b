"""The engine's one clock: monotonic seconds and a sleep on them, passed in so that every
time-based policy (the link wait, the mocap recovery, the mode-doubt landing) runs in
milliseconds against a fake clock in the tests."""

from __future__ import annotations

import asyncio
import time
from typing import Protocol

__all__ = ["MONOTONIC", "Clock"]


class Clock(Protocol):
    def now(self) -> float:
        """Monotonic time [s], the clock every mocap sample and telemetry stamp carries."""
        ...

    async def sleep(self, seconds: float) -> None: ...


class _Monotonic:
    """`time.monotonic` and `asyncio.sleep`."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(seconds)


MONOTONIC: Clock = _Monotonic()
"""The real clock."""

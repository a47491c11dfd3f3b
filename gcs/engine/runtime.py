"""Process-wide interpreter settings for a process that flies.

Two interpreter stalls matter while setpoints stream and mocap is forwarded: the GIL switch
interval (a thread woken by the network waits up to 5 ms by default behind a thread holding
the interpreter) and the cyclic garbage collector, whose full passes scan the whole heap
(MAVSDK, Zenoh, numpy, rosbags, the recorded trials) holding the GIL: about 65 ms for
`gcs fly --sim` after two trials on an idle computer, several times that on a busy one. PX4
may take such a stall for a lost offboard link or a lost position.
"""

from __future__ import annotations

import contextlib
import gc
import sys
from collections.abc import Iterator

__all__ = ["flight_runtime"]

SWITCH_INTERVAL_S = 0.0005
"""GIL switch interval while flying [s] (Python's default is 0.005)."""


@contextlib.contextmanager
def flight_runtime(switch_interval_s: float = SWITCH_INTERVAL_S) -> Iterator[None]:
    """Inside: the heap alive on entry is frozen (`gc.freeze`, never scanned again), only the
    young generations are collected automatically (well under a millisecond each) and the
    switch interval is `switch_interval_s`. Everything is restored on exit. For the whole
    lifetime of a flying process (`gcs fly`, the benchmarks); cyclic garbage made meanwhile
    waits for the exit (reference counting frees the rest as usual)."""
    old_interval = sys.getswitchinterval()
    old_threshold = gc.get_threshold()
    gc.collect()
    gc.freeze()
    gc.set_threshold(old_threshold[0] or 700, old_threshold[1] or 10, 1_000_000)
    sys.setswitchinterval(min(old_interval, switch_interval_s))
    try:
        yield
    finally:
        sys.setswitchinterval(old_interval)
        gc.set_threshold(*old_threshold)
        gc.unfreeze()
        gc.collect()

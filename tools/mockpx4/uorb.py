"""The uORB topics the mock really publishes, counted, and PX4's ``uorb top`` over them.

``uorb top`` follows PX4's ``platforms/common/uORB/uORBDeviceMaster.cpp`` ``showTop``: the rate
of a topic is the messages published over the sampling interval, ``roundf(n / dt)`` [Hz]; ``-1``
samples once for 2 s, without it the table is redrawn about every 1.4 s until a key arrives;
``-a`` or any filter (a substring of the topic name; ``-1`` itself counts as one) lists the
matching topics even when idle, otherwise only topics publishing and subscribed. The screen
codes (``ESC[2J`` first, ``ESC[K`` before each line, ``ESC[H``/``ESC[0J`` when redrawn) and the
column formats are PX4's. A topic's SIZE is ``sizeof`` of PX4's struct (``msg/versioned/*.msg``:
fields sorted by size, padded to 8 bytes); #Q is 1 (no ORB_QUEUE_LENGTH in those messages);
#SUB counts the parts of the mock that read the topic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ONCE_S = 2.0  # `uorb top -1` samples this long [s]
REDRAW_S = 1.4  # interactive `uorb top`: 7 polls of 200 ms [s]
CLEAR_LINE = "\033[K"
START = "\033[2J\n"  # clear screen, printed when the command starts


@dataclass
class Topic:
    """One uORB topic instance; ``count`` is the number of messages published so far."""

    name: str
    size: int  # bytes
    subscribers: tuple[str, ...]
    instance: int = 0
    queue: int = 1
    count: int = 0


#: The topics the mock publishes: (name, SIZE [bytes], subscribers in the mock).
TOPICS: tuple[tuple[str, int, tuple[str, ...]], ...] = (
    ("vehicle_visual_odometry", 112, ("ekf2",)),  # ODOMETRY VISION/VIO, VISION_POSITION_ESTIMATE
    ("vehicle_mocap_odometry", 112, ()),  # ODOMETRY estimator MOCAP: EKF2 does not read it
    ("vehicle_local_position", 192, ("commander", "mavlink", "logger")),  # each EKF2 update
    ("vehicle_attitude", 56, ("mavlink", "logger")),  # each EKF2 update
)


class Topics:
    """The mock's uORB topics, in advertising order; ``publish(name)`` counts one message."""

    def __init__(self) -> None:
        self.nodes = {name: Topic(name, size, subs) for name, size, subs in TOPICS}

    def publish(self, name: str) -> None:
        self.nodes[name].count += 1


@dataclass
class TopSampler:
    """One run of ``uorb top ARGS`` started at ``t0`` [s, monotonic] (after ``START`` was
    printed): ``due(now)`` says when a table is ready, ``table(now)`` renders it and starts
    the next interval."""

    topics: Topics
    args: list[str]
    t0: float

    def __post_init__(self) -> None:
        self.once = "-1" in self.args
        show_all = "-a" in self.args
        filters = list(self.args)
        self.active_only = len(filters) == 1 if (self.once and filters) else not filters
        if show_all or self.active_only:
            filters = []
        nodes = self.topics.nodes.values()
        self.nodes = [n for n in nodes if not filters or any(f in n.name for f in filters)]
        self.last = {n.name: n.count for n in self.nodes}

    @property
    def period(self) -> float:
        return ONCE_S if self.once else REDRAW_S

    def due(self, now: float) -> bool:
        return now - self.t0 >= self.period

    def table(self, now: float) -> str:
        """The output of one sampling interval (ends with a newline)."""
        dt = now - self.t0
        rates = {}
        for n in self.nodes:
            rates[n.name] = math.floor((n.count - self.last[n.name]) / dt + 0.5)  # roundf, n >= 0
            self.last[n.name] = n.count
        self.t0 = now
        width = max((len(n.name) for n in self.nodes), default=0)
        total = sum(rates.values())
        kbps = sum(rates[n.name] * n.size for n in self.nodes) / 1000.0
        out = [] if self.once else ["\033[H"]  # (the screen was cleared at the start)
        out.append(
            f"{CLEAR_LINE}update: 1s, topics: {len(self.topics.nodes)}, "
            f"total publications: {total}, {kbps:.1f} kB/s\n"
        )
        out.append(f"{CLEAR_LINE}{'TOPIC NAME':<{max(width - 2, 0)}} INST #SUB RATE #Q SIZE\n")
        for n in self.nodes:
            if not self.active_only or (rates[n.name] > 0 and n.subscribers):
                out.append(
                    f"{CLEAR_LINE}{n.name:<{width}} {n.instance:2d} {len(n.subscribers):4d} "
                    f"{rates[n.name]:4d} {n.queue:2d} {n.size:4d} \n"
                )
        if not self.once:
            out.append("\033[0J")
        return "".join(out)


def status(topics: Topics) -> str:
    """``uorb status``: one line per topic (``DeviceMaster::printStatistics`` and
    ``DeviceNode::print_statistics``; the path is ``node_mkpath``'s ``/obj/<name><instance>``)."""
    width = max(len(n) for n in topics.nodes)
    out = [f"{'TOPIC NAME':<{width - 2}} INST #SUB #Q SIZE PATH\n"]
    for n in topics.nodes.values():
        out.append(
            f"{n.name:<{width}} {n.instance:2d} {len(n.subscribers):4d} {n.queue:2d} "
            f"{n.size:4d} /obj/{n.name}{n.instance}\n"
        )
    return "".join(out)

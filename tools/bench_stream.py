"""Streaming benchmark: offboard setpoint interval jitter at the mock's receive side.

One trial of `gcs fly --sim` (default figure-eight unless `--set` says otherwise) with a
transparent UDP relay in the MAVLink path, on the mock's side of the loopback: the relay, a
process of its own (so it never waits for the GCS's interpreter), owns the port mockpx4 sends
to, forwards every datagram both ways, and timestamps each SET_POSITION_TARGET_LOCAL_NED from
the GCS as it arrives (`time.monotonic()`, the system-wide monotonic clock, parsed with
pymavlink), i.e. when the mock would receive it. Jitter = |interval - 1/stream_rate| over the
trial's stream. Baselines in the same run: the same intervals at the GCS's send side (the
pump's own send times), and the machine's floor: an idle asyncio loop in a process of its own
sleeping to the same deadlines during the trials (what any Python streamer gets from the OS at
the current load). Target: p99 <= 5 ms at 50 Hz.

    python tools/bench_stream.py [--trials 1] [--set KEY=VALUE ...]

Measured (2 trials of the default figure-eight, 2 CPUs at load average ~2): mock receive p50
0.45-0.51 ms, p99 3.3-3.5 ms (GCS send p99 1.8-2.2 ms, idle-loop floor p99 1.6-2.6 ms). At load
average ~9 the idle loop alone has p99 ~6 ms, and the mock receive side ~7-9 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import multiprocessing as mp
import os
import socket
import time

import numpy as np

from gcs.engine.campaign import Campaign
from gcs.engine.runtime import flight_runtime
from gcs.runner import parse_overrides
from gcs.simproc import SimProcess, free_udp_port
from mission.config import config_to_dict, load_config
from mission.plan import build_plan


@contextlib.asynccontextmanager
async def relayed_campaign(overrides: dict, n_trials: int):
    """A Campaign of `n_trials` on a mockpx4 whose MAVLink passes the timing relay
    (`relay_main`, started): yields (campaign, relay Helper, cfg); the caller stops the relay."""
    cfg0 = load_config(None, overrides)
    async with SimProcess(config_to_dict(cfg0)["sim"]) as ep:
        mock_port = int(ep.mavlink_url.rsplit(":", 1)[1])
        gcs_port = free_udp_port()
        relay = Helper(relay_main, mock_port, gcs_port)
        relay.start()
        cfg = load_config(None, {
            **overrides, "vehicle.url": f"udpin://127.0.0.1:{gcs_port}",
            "mocap.endpoints": [ep.zenoh_endpoint], "mocap.key": ep.mocap_key,
        })  # fmt: skip
        yield Campaign(build_plan(cfg), n_trials=n_trials), relay, cfg


def trial_windows(campaign) -> list[list[float]]:
    """[start, end] [s, the campaign's clock] of each trial's stream, filled as it flies (from
    the trial_start event to the return phase)."""
    windows: list[list[float]] = []

    def on_event(ev) -> None:
        if ev.kind == "trial_start":
            windows.append([ev.t])
        elif ev.kind == "phase" and ev.data.get("phase") == "return" and windows:
            windows[-1].append(ev.t)

    campaign.events.add_listener(on_event)
    return windows


def relay_main(port: int, gcs_port: int, ready, stop, out) -> None:
    """UDP relay on `port` (runs in its own process): datagrams from the mock go to the GCS at
    `gcs_port`, datagrams from the GCS go back to the mock; the arrival times of the GCS's
    setpoints are sent through the pipe `out` once `stop` is set."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.1)
    gcs = ("127.0.0.1", gcs_port)
    mock = None
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    times: list[float] = []
    ready.set()
    while not stop.is_set():
        try:
            data, addr = sock.recvfrom(65535)
        except TimeoutError:
            continue
        now = time.monotonic()
        if addr == gcs:
            if mock is not None:
                sock.sendto(data, mock)
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                    times.append(now)
        else:
            mock = addr
            sock.sendto(data, gcs)
    sock.close()
    out.send(times)
    out.close()


def floor_main(period: float, ready, stop, out) -> None:
    """The machine's floor (runs in its own process): an otherwise idle asyncio loop sleeping to
    absolute deadlines `period` s apart until `stop` is set; its wake-up times go to `out`."""

    async def ticks() -> list[float]:
        loop = asyncio.get_running_loop()
        nxt, times = loop.time(), []
        ready.set()
        while not stop.is_set():
            delay = nxt - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            times.append(time.monotonic())
            nxt += period
        return times

    out.send(asyncio.run(ticks()))
    out.close()


class Helper:
    """A helper process running `target(*args, ready, stop, pipe)`: `start()`, then `stop()`
    returns what it sent back."""

    def __init__(self, target, *args):
        ctx = mp.get_context("spawn")
        self.ready, self.stopping = ctx.Event(), ctx.Event()
        self.rx, tx = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(
            target=target, args=(*args, self.ready, self.stopping, tx), daemon=True
        )

    def start(self) -> None:
        self.proc.start()
        if not self.ready.wait(20.0):
            raise RuntimeError("a helper process did not start")

    def stop(self) -> list[float]:
        self.stopping.set()
        times = self.rx.recv() if self.rx.poll(10.0) else []
        self.proc.join(5.0)
        return times


def jitter_stats(intervals: list[np.ndarray], period: float) -> dict[str, float]:
    """Interval statistics over trials (a list of interval arrays [s]); jitter in ms."""
    dt = np.concatenate([np.asarray(d, dtype=float) for d in intervals])
    jit = np.abs(dt - period) * 1e3
    return {
        "n": float(dt.size),
        "mean_interval_ms": float(dt.mean() * 1e3),
        "p50_ms": float(np.percentile(jit, 50)),
        "p99_ms": float(np.percentile(jit, 99)),
        "max_ms": float(jit.max()),
    }


async def run(overrides: dict, trials: int) -> tuple[dict, dict, dict, float]:
    async with relayed_campaign(overrides, trials) as (c, relay, cfg):
        windows = trial_windows(c)
        progs = []
        orig = c._run_program

        async def spy(prog):
            progs.append(prog)
            return await orig(prog)

        c._run_program = spy
        recv_t: list[float] = []
        floor_t: list[float] = []
        # started before anything flies: starting blocks (the pump must not stall mid-flight)
        floor = Helper(floor_main, 1.0 / cfg.trajectory.stream_rate)
        floor.start()
        try:
            await c.connect()
            await c.takeoff()
            for _ in range(trials):
                await c.run_trial()
        finally:
            await c.shutdown()
            floor_t = floor.stop()
            recv_t = relay.stop()
    period = 1.0 / cfg.trajectory.stream_rate
    recv_all = np.asarray(recv_t)
    recv_d, sent_d = [], []
    for w, prog in zip(windows, [p for p in progs if p.record], strict=False):
        if len(w) < 2:
            continue
        recv = recv_all[(recv_all >= w[0]) & (recv_all <= w[1])]
        recv_d.append(np.diff(recv))
        sent_d.append(np.diff(np.asarray(prog.sent_t)))
    floor_all = np.asarray(floor_t)
    floor_d = [
        np.diff(floor_all[(floor_all >= w[0]) & (floor_all <= w[1])]) for w in windows if len(w) > 1
    ]
    return (
        jitter_stats(recv_d, period),
        jitter_stats(sent_d, period),
        jitter_stats(floor_d, period),
        period,
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=1)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    args = p.parse_args()
    with flight_runtime():  # as `gcs fly` runs
        recv, sent, floor, period = asyncio.run(run(parse_overrides(args.overrides), args.trials))
    load = os.getloadavg()[0]
    print(f"stream rate {1 / period:g} Hz (period {period * 1e3:.1f} ms), {args.trials} trial(s), "
          f"load average {load:.1f} on {os.cpu_count()} CPUs")  # fmt: skip
    print(f"{'side':<30}{'n':>6}{'mean [ms]':>11}{'p50 [ms]':>10}{'p99 [ms]':>10}{'max [ms]':>10}")
    for name, s in (
        ("idle asyncio loop (floor)", floor),
        ("GCS send", sent),
        ("mock receive", recv),
    ):
        print(
            f"{name:<30}{s['n']:>6.0f}{s['mean_interval_ms']:>11.2f}{s['p50_ms']:>10.2f}"
            f"{s['p99_ms']:>10.2f}{s['max_ms']:>10.2f}"
        )
    for name, base in (("GCS send", sent), ("floor", floor)):
        ratio = recv["p99_ms"] / base["p99_ms"] if base["p99_ms"] > 0 else float("nan")
        print(f"p99 mock receive / {name}: {ratio:.2f}")
    verdict = "meets" if recv["p99_ms"] <= 5.0 else "misses"
    print(f"target p99 <= 5 ms at the mock's receive side: {verdict}")


if __name__ == "__main__":
    main()

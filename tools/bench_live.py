"""Live-view benchmark: offboard setpoint jitter at the mock's receive side, headless and with the
Foxglove live view (`gcs.live.server`) streaming to a viewer, in the same run.

One `gcs fly --sim` campaign with the transparent UDP relay of `tools/bench_stream.py` in the
MAVLink path (jitter = |interval - 1/stream_rate| of SET_POSITION_TARGET_LOCAL_NED as the mock
would receive them, over each trial's stream). The first `--trials` trials fly headless (no
live view); then the live view is started while hovering and a viewer process connects (a
Foxglove WebSocket client subscribing to every topic and reading one message every 0.1 s,
as a panel rendering at 10 Hz would), and the next `--trials` trials fly watched. Printed:
the p99 of both, their difference (criterion: within 0.5 ms), the messages the viewer got.

    python tools/bench_live.py [--trials 1] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import asyncio
import os

import numpy as np

from gcs.engine.runtime import flight_runtime
from gcs.live.server import start_live
from gcs.px4.gaps import estimate_gaps
from gcs.runner import parse_overrides
from gcs.simproc import free_tcp_port
from tools.bench_stream import Helper, jitter_stats, relayed_campaign, trial_windows

CRITERION_MS = 0.5


def viewer_main(port: int, read_s: float, ready, stop, out) -> None:
    """A Foxglove viewer (its own process): subscribes to every advertised channel of
    ws://127.0.0.1:`port` and reads one message every `read_s` s until `stop`; sends the
    count of binary messages it read through `out`."""
    import json

    import aiohttp

    async def view() -> int:
        n = 0
        async with aiohttp.ClientSession() as http:
            for _ in range(200):
                try:
                    ws = await http.ws_connect(
                        f"ws://127.0.0.1:{port}", max_msg_size=0,
                        protocols=("foxglove.websocket.v1", "foxglove.sdk.v1"),
                    )  # fmt: skip
                    break
                except aiohttp.ClientError:
                    await asyncio.sleep(0.1)
            ready.set()
            while not stop.is_set():
                try:
                    msg = await asyncio.wait_for(ws.receive(), 0.5)
                except TimeoutError:
                    continue
                if msg.type == aiohttp.WSMsgType.TEXT:
                    doc = json.loads(msg.data)
                    if doc.get("op") == "advertise":
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in doc["channels"]]
                        await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif msg.type == aiohttp.WSMsgType.BINARY:
                    n += 1
                else:
                    break
                await asyncio.sleep(read_s)
            await ws.close()
        return n

    out.send([float(asyncio.run(view()))])
    out.close()


async def run(overrides: dict, trials: int) -> tuple[dict, dict, float, int]:
    async with relayed_campaign(overrides, 2 * trials) as (c, relay, cfg):
        windows = trial_windows(c)
        port = free_tcp_port()
        viewer = Helper(viewer_main, port, 0.1)
        live = None
        received = 0
        try:
            await c.connect()
            await c.takeoff()
            for _ in range(trials):
                await c.run_trial()
            live = await asyncio.to_thread(start_live, c, f"127.0.0.1:{port}", estimate_gaps)
            await asyncio.to_thread(viewer.start)
            for _ in range(trials):
                await c.run_trial()
            received = int(viewer.stop()[0])
        finally:
            await c.shutdown()
            if live is not None:
                live.stop()
            recv_t = np.asarray(relay.stop())
    period = 1.0 / cfg.trajectory.stream_rate
    d = [np.diff(recv_t[(recv_t >= w[0]) & (recv_t <= w[1])]) for w in windows if len(w) > 1]
    if len(d) < 2 * trials:
        raise RuntimeError(f"{len(d)} of {2 * trials} trials flew to their end")
    return jitter_stats(d[:trials], period), jitter_stats(d[trials:], period), period, received


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=1, help="trials flown each way (default 1)")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    args = p.parse_args()
    with flight_runtime():  # as `gcs fly` runs
        head, live, period, received = asyncio.run(
            run(parse_overrides(args.overrides), args.trials)
        )
    load = os.getloadavg()[0]
    print(f"stream rate {1 / period:g} Hz, {args.trials} trial(s) each way, load average "
          f"{load:.1f} on {os.cpu_count()} CPUs")  # fmt: skip
    print(f"{'mock receive':<34}{'n':>6}{'p50 [ms]':>10}{'p99 [ms]':>10}{'max [ms]':>10}")
    for name, s in (("headless", head), ("live view, viewer at 10 Hz", live)):
        print(f"{name:<34}{s['n']:>6.0f}{s['p50_ms']:>10.2f}{s['p99_ms']:>10.2f}"
              f"{s['max_ms']:>10.2f}")  # fmt: skip
    diff = live["p99_ms"] - head["p99_ms"]
    print(f"viewer read {received} messages")
    verdict = "meets" if diff <= CRITERION_MS else "misses"
    print(f"p99 difference live - headless: {diff:+.2f} ms ({verdict} <= {CRITERION_MS} ms)")


if __name__ == "__main__":
    main()

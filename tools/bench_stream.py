"""Streaming benchmark: offboard setpoint interval jitter at the mock's receive side.

One trial of `gcs fly --sim` (default figure-eight unless `--set` says otherwise) with a
transparent UDP relay in the MAVLink path, on the mock's side of the loopback: the relay owns
the port mockpx4 sends to, forwards every datagram both ways, and timestamps each
SET_POSITION_TARGET_LOCAL_NED from the GCS as it arrives (`time.monotonic()`, parsed with
pymavlink), i.e. when the mock would receive it. Jitter = |interval - 1/stream_rate| over the
trial's stream. Baseline in the same run: the same intervals at the GCS's send side (the
pump's own send times). Target: p99 <= 5 ms at 50 Hz.

    python tools/bench_stream.py [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import threading
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.campaign import Campaign
from gcs.runner import parse_overrides
from gcs.simproc import SimProcess, free_udp_port
from mission.config import config_to_dict, load_config


class Relay(threading.Thread):
    """UDP relay on `port`: datagrams from the mock go to the GCS at `gcs_port`, datagrams from
    the GCS go back to the mock; setpoints from the GCS are timestamped on arrival."""

    def __init__(self, port: int, gcs_port: int):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.gcs = ("127.0.0.1", gcs_port)
        self.mock = None
        self.setpoint_t: list[float] = []
        self.running = True
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True

    def run(self) -> None:
        while self.running:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            now = time.monotonic()
            if addr == self.gcs:
                if self.mock is not None:
                    self.sock.sendto(data, self.mock)
                for msg in self.parser.parse_buffer(data) or []:
                    if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                        self.setpoint_t.append(now)
            else:
                self.mock = addr
                self.sock.sendto(data, self.gcs)

    def stop(self) -> None:
        self.running = False
        self.join(1.0)
        self.sock.close()


def jitter_stats(t: np.ndarray, period: float) -> dict[str, float]:
    dt = np.diff(np.asarray(t, dtype=float))
    jit = np.abs(dt - period) * 1e3
    return {
        "n": float(dt.size),
        "mean_interval_ms": float(dt.mean() * 1e3),
        "p50_ms": float(np.percentile(jit, 50)),
        "p99_ms": float(np.percentile(jit, 99)),
        "max_ms": float(jit.max()),
    }


async def run(overrides: dict) -> tuple[dict, dict, float]:
    cfg0 = load_config(None, overrides)
    async with SimProcess(config_to_dict(cfg0)["sim"]) as ep:
        mock_port = int(ep.mavlink_url.rsplit(":", 1)[1])
        gcs_port = free_udp_port()
        relay = Relay(mock_port, gcs_port)
        relay.start()
        cfg = load_config(
            None,
            {
                **overrides,
                "vehicle.url": f"udpin://127.0.0.1:{gcs_port}",
                "mocap.endpoints": [ep.zenoh_endpoint],
                "mocap.key": ep.mocap_key,
            },
        )
        c = Campaign(cfg, n_trials=1)
        sent: list[float] = []
        window: list[float] = []

        def on_event(ev) -> None:
            if ev.kind == "trial_start" or (
                ev.kind == "phase" and ev.data.get("phase") == "return"
            ):
                window.append(ev.t)

        c.events.add_listener(on_event)
        try:
            await c.connect()
            await c.takeoff()
            progs = []
            orig = c._run_program

            async def spy(prog):
                progs.append(prog)
                return await orig(prog)

            c._run_program = spy
            await c.run_trial()
            sent = next((list(p.sent_t) for p in progs if p.record), [])
        finally:
            await c.shutdown()
            relay.stop()
    period = 1.0 / cfg.trajectory.stream_rate
    t0, t1 = window[0], window[-1]
    recv = np.asarray([t for t in relay.setpoint_t if t0 <= t <= t1])
    return jitter_stats(recv, period), jitter_stats(np.asarray(sent), period), period


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", dest="overrides", action="append", default=[])
    args = p.parse_args()
    recv, sent, period = asyncio.run(run(parse_overrides(args.overrides)))
    print(f"stream rate {1 / period:g} Hz (period {period * 1e3:.1f} ms), one trial")
    print(f"{'side':<22}{'n':>6}{'mean [ms]':>11}{'p50 [ms]':>10}{'p99 [ms]':>10}{'max [ms]':>10}")
    for name, s in (("GCS send (baseline)", sent), ("mock receive", recv)):
        print(
            f"{name:<22}{s['n']:>6.0f}{s['mean_interval_ms']:>11.2f}{s['p50_ms']:>10.2f}"
            f"{s['p99_ms']:>10.2f}{s['max_ms']:>10.2f}"
        )
    ratio = recv["p99_ms"] / sent["p99_ms"] if sent["p99_ms"] > 0 else float("nan")
    verdict = "meets" if recv["p99_ms"] <= 5.0 else "misses"
    print(f"p99 receive/send ratio {ratio:.2f}; target p99 <= 5 ms: {verdict}")


if __name__ == "__main__":
    main()

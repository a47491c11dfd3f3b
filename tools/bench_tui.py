"""Console benchmark: key-to-screen latency while a trial streams, and the offboard stream's
jitter with the console running against the headless engine (`gcs fly`'s way).

Each flight runs in a fresh interpreter (modes interleaved) and flies one trial of the
embedded simulator (mockpx4 on free loopback ports, real UDP MAVLink and Zenoh). A transparent
UDP relay in a separate process sits on the mock's side of the MAVLink path and timestamps
every SET_POSITION_TARGET_LOCAL_NED as it arrives (`tools.bench_stream.relay_main`, i.e. when
the mock would receive it); jitter = |interval - 1/stream_rate| over the trial's stream.

- headless: the campaign on the main thread's event loop, as `gcs fly` runs it;
- console: the campaign in its engine process (as `gcs tui` runs it: `gcs.tui.link.EngineLink`,
  the console's process then at a lower priority) and the console (`gcs.tui.app.ConsoleApp`,
  120 x 40, Textual's headless driver) in the flight's process. While
  the trial streams, keys arrive every 150 ms (t and n, both refused then: the status line
  says why); key-to-screen latency is the time from the key event to the first screen update
  (serialised to the escape sequences a terminal would receive) that carries the answer.

    python tools/bench_tui.py [--repeats N] [--set KEY=VALUE ...]
    python tools/bench_tui.py --screenshot docs/tui-campaign.svg   # a finished 3-trial campaign

Targets: key-to-screen well under 100 ms; p99 jitter with the console within the headless p99
(ratio about 1) and <= 5 ms.

Measured (`--repeats 2`, 2 CPUs shared with other work, load average ~1.5): p99 headless
2.75 ms, console watching 2.36 ms, console with keys 3.83 ms (max 5.4 ms against the headless
run's 32 ms outlier); key-to-screen median 25 ms, p90 35 ms, max 48 ms. With the engine on a
thread of the console's process (before) at load ~3: p99 6.75 / 15.5 / 11.3 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


# ----------------------------------------------------------------------------- the relay
class RelayProcess:
    """The relay of `tools.bench_stream` (a process of its own, sharing no GIL with the GCS):
    `start()`, then `stop()` returns the setpoint arrival times (monotonic s)."""

    def __init__(self, port: int, gcs_port: int):
        from tools.bench_stream import Helper, relay_main

        self.helper = Helper(relay_main, port, gcs_port)

    def start(self) -> None:
        self.helper.start()

    def stop(self) -> np.ndarray:
        return np.asarray(self.helper.stop(), dtype=float)


def jitter(t: np.ndarray, period: float) -> dict[str, float]:
    dt = np.diff(np.asarray(t, dtype=float))
    jit = np.abs(dt - period) * 1e3
    return {
        "n": float(dt.size),
        "p50": float(np.percentile(jit, 50)),
        "p99": float(np.percentile(jit, 99)),
        "max": float(jit.max()),
    }


# ----------------------------------------------------------------------------- one flight
@contextlib.asynccontextmanager
async def relayed_world(overrides: dict, record: dict):
    """A fresh mockpx4 with the relay in its MAVLink path (both processes of their own);
    yields the overrides that point a GCS at them. On exit the relay's setpoint arrival times
    are in `record["recv"]`."""
    from gcs.simproc import SimProcess, free_udp_port
    from mission.config import config_to_dict, load_config

    cfg0 = load_config(None, overrides)
    record["period"] = 1.0 / cfg0.trajectory.stream_rate
    async with SimProcess(config_to_dict(cfg0)["sim"]) as ep:
        mock_port = int(ep.mavlink_url.rsplit(":", 1)[1])
        gcs_port = free_udp_port()
        relay = RelayProcess(mock_port, gcs_port)
        relay.start()
        try:
            yield {
                **overrides,
                "vehicle.url": f"udpin://127.0.0.1:{gcs_port}",
                "mocap.endpoints": [ep.zenoh_endpoint],
                "mocap.key": ep.mocap_key,
            }
        finally:
            record["recv"] = relay.stop()


@contextlib.asynccontextmanager
async def bench_campaign(overrides: dict, n_trials: int):
    """The campaign both modes fly (no session on disk); shut down on exit. Module level and
    picklable (with `functools.partial`) for the console's engine process."""
    from gcs.engine.campaign import Campaign
    from mission.config import load_config
    from mission.plan import build_plan

    c = Campaign(build_plan(load_config(None, overrides)), n_trials=n_trials)
    try:
        yield c
    finally:
        with contextlib.suppress(Exception):
            await c.shutdown()


def stream_window(history) -> tuple[float, float]:
    """(start, end) monotonic s of the trial's stream: trial_start to the return phase."""
    marks = [
        ev.t
        for ev in history
        if ev.kind == "trial_start" or (ev.kind == "phase" and ev.data.get("phase") == "return")
    ]
    return marks[0], marks[-1]


def trial_stream(record: dict) -> np.ndarray:
    t0, t1 = record["window"]
    recv = record["recv"]
    return recv[(recv >= t0) & (recv <= t1)]


async def headless_run(overrides: dict) -> dict:
    """The campaign on this process's event loop, as `gcs fly` runs it."""
    record: dict = {}
    async with relayed_world(overrides, record) as o, bench_campaign(o, 1) as c:
        await c.connect()
        await c.takeoff()
        result = await c.run_trial()
        record["window"] = stream_window(c.events.history)
    record["status"] = result.status
    return record


class _ScreenWatch:
    """Wraps `app._display`: serialises each screen update to terminal output (the work of
    writing it to a terminal) and notes the first update, after `arm()`, that is emitted
    while the status line holds `marker` (the update that carries the status line's change).
    """

    def __init__(self, app):
        from gcs.tui.widgets import CommandStatus

        self.app = app
        self.status = app.query_one(CommandStatus)
        self.marker: str | None = None
        self.armed_at = 0.0
        self.seen_at: float | None = None
        orig = app._display

        def display(screen, renderable) -> None:
            orig(screen, renderable)
            if renderable is None or self.marker is None or self.seen_at is not None:
                return
            renderable.render_segments(app.console)
            shown = getattr(self.status, "_shown_text", None)
            if shown is not None and self.marker in shown.plain.splitlines()[0]:
                self.seen_at = time.perf_counter()

        app._display = display

    def arm(self, marker: str) -> None:
        self.marker, self.seen_at, self.armed_at = marker, None, time.perf_counter()


def send_key(app, key: str) -> None:
    """Deliver a key press the way a terminal driver does (Pilot.press would also wait for
    the whole process to go idle, which a flying campaign never does)."""
    from textual import events

    event = events.Key(key, key)
    event.set_sender(app)
    app._driver.send_message(event)


async def console_run(overrides: dict, size=(120, 40), keys: bool = True) -> dict:
    """The campaign in its engine process (as `gcs tui` runs it), the console here."""
    from functools import partial

    from gcs.tui.app import ConsoleApp
    from gcs.tui.link import EngineLink, lower_console_priority

    record: dict = {}
    latencies: list[float] = []
    async with relayed_world(overrides, record) as gcs_overrides:
        link = EngineLink(opener=partial(bench_campaign, gcs_overrides, 1))
        await asyncio.to_thread(link.start)
        lower_console_priority()  # as `gcs tui` does
        try:
            app = ConsoleApp(link)
            async with app.run_test(size=size) as pilot:
                watch = _ScreenWatch(app)
                while app.view is None or app.view.state.phase != "ready":
                    await pilot.pause(0.05)
                await pilot.press("t")
                while app.view.state.phase != "hover":
                    await pilot.pause(0.05)
                await pilot.press("n")
                while app.view.state.phase != "trial":
                    await pilot.pause(0.01)
                presses = [
                    ("t", "t take off: already flying"),
                    ("n", "n next trial: busy: trial"),
                ]
                i = 0
                while app.view.state.phase == "trial" and not keys:
                    await pilot.pause(0.05)
                while app.view.state.phase == "trial":
                    key, marker = presses[i % 2]
                    i += 1
                    watch.arm(marker)
                    send_key(app, key)
                    deadline = time.perf_counter() + 1.0
                    while watch.seen_at is None and time.perf_counter() < deadline:
                        await asyncio.sleep(0.001)
                    if watch.seen_at is not None:
                        latencies.append(watch.seen_at - watch.armed_at)
                    await pilot.pause(0.15)
                while len(app.view.state.results) < 1:
                    await pilot.pause(0.05)
                record["status"] = app.view.state.results[0].status
                record["pump_late"] = await link.get("pump_late_ticks")
        finally:
            await asyncio.to_thread(link.stop)
        record["window"] = stream_window(link.campaign.events.history)
    record["latency"] = np.asarray(latencies)
    return record


# ----------------------------------------------------------------------------- screenshot
async def screenshot(path: str, overrides: dict, trials: int = 3) -> None:
    """Fly a `trials`-trial campaign from the console (t, a, then l) and save an SVG of the
    screen once it has landed."""
    import tempfile

    from gcs.runner import FlyOptions
    from gcs.tui.app import ConsoleApp
    from gcs.tui.link import EngineLink

    with tempfile.TemporaryDirectory() as tmp:
        link = EngineLink(FlyOptions(sim=True, trials=trials, out=tmp, overrides=overrides))
        await asyncio.to_thread(link.start)
        try:
            app = ConsoleApp(link)
            async with app.run_test(size=(120, 40)) as pilot:
                while app.view is None or app.view.state.phase != "ready":
                    await pilot.pause(0.1)
                await pilot.press("t")
                while app.view.state.phase != "hover":
                    await pilot.pause(0.1)
                await pilot.press("a")
                while app.view.state.completed < trials or app.view.state.busy:
                    await pilot.pause(0.2)
                await pilot.press("l")
                while app.view.state.phase != "landed":
                    await pilot.pause(0.2)
                await pilot.pause(1.0)
                app.sub_title = "gcs tui --sim --trials 3"
                await pilot.pause(0.2)
                folder, name = str(Path(path).parent), Path(path).name
                Path(folder).mkdir(parents=True, exist_ok=True)
                app.save_screenshot(filename=name, path=folder)
                rows = [(r.j, r.e_pos, r.ratio, r.status) for r in app.view.state.results]
        finally:
            await asyncio.to_thread(link.stop)
    print(f"saved {path}")
    for j, e, ratio, status in rows:
        print(f"  j={j} e_pos={e:.4f} m ratio={ratio * 100:.1f} % {status}")


# ----------------------------------------------------------------------------- main
MODES = ("headless (gcs fly)", "console, watching", "console, keys 6/s")


async def fly_one(mode: str, overrides: dict) -> dict:
    """One flight in `mode`: its jitter statistics, status and key-to-screen latencies [s]."""
    if mode == MODES[0]:
        r = await headless_run(overrides)
    else:
        r = await console_run(overrides, keys=mode == MODES[2])
    return {
        "jitter": jitter(trial_stream(r), r["period"]),
        "period": r["period"],
        "status": r["status"],
        "latency": [float(x) for x in r.get("latency", ())],
    }


def fly_in_child(mode: str, sets: list[str]) -> dict:
    """`fly_one` in a fresh interpreter (the console lowers its own priority for good)."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--one", mode]
    for item in sets:
        cmd += ["--set", item]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=REPO)
    if out.returncode != 0:
        raise RuntimeError(f"{mode}: flight failed\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    from gcs.runner import parse_overrides

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=1, help="flights per mode (default 1)")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--screenshot", metavar="SVG", help="save a finished 3-trial campaign")
    p.add_argument("--one", choices=MODES, help=argparse.SUPPRESS)  # one flight, JSON out
    args = p.parse_args()
    overrides = parse_overrides(args.overrides)
    if args.screenshot:
        asyncio.run(screenshot(args.screenshot, overrides))
        return
    if args.one:
        print(json.dumps(asyncio.run(fly_one(args.one, overrides))))
        return
    load0 = os.getloadavg()[0]
    runs: dict[str, list[dict]] = {name: [] for name in MODES}
    for _ in range(args.repeats):  # interleaved, so the machine's load hits all alike
        for name in MODES:
            runs[name].append(fly_in_child(name, args.overrides))
    period = runs[MODES[0]][0]["period"]
    print(
        f"stream rate {1 / period:g} Hz, {args.repeats} trial(s) per mode (each in a fresh "
        f"process), medians over trials; load average {load0:.2f} -> {os.getloadavg()[0]:.2f}"
    )
    print(f"{'offboard jitter (mock side)':<30}{'n':>6}{'p50 [ms]':>10}{'p99 [ms]':>10}"
          f"{'max [ms]':>10}  status")  # fmt: skip
    stats = {}
    for name, rs in runs.items():
        js = [r["jitter"] for r in rs]
        st = {k: float(np.median([j[k] for j in js])) for k in ("n", "p50", "p99", "max")}
        stats[name] = st
        status = ", ".join(r["status"] for r in rs)
        print(f"{name:<30}{st['n']:>6.0f}{st['p50']:>10.2f}{st['p99']:>10.2f}{st['max']:>10.2f}"
              f"  {status}")  # fmt: skip
    h = stats[MODES[0]]["p99"]
    for name in MODES[1:]:
        c = stats[name]["p99"]
        print(f"p99 jitter ratio {name} / headless: {c / h if h > 0 else float('nan'):.2f}")
    lat = np.asarray([x for r in runs[MODES[2]] for x in r["latency"]]) * 1e3
    if lat.size:
        print(
            f"key-to-screen while streaming: n={lat.size} median {np.median(lat):.1f} ms  "
            f"p90 {np.percentile(lat, 90):.1f} ms  max {lat.max():.1f} ms"
        )
    else:
        print("key-to-screen: no key answered on screen")


if __name__ == "__main__":
    main()

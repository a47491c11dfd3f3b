"""``gcs mocap echo``: print the poses the GCS receives, after the frame change to NED/FRD, so
an operator sees whether mocap reaches the GCS before anything flies.

One line per pose: GCS time [s], NED position [m], quaternion w x y z (NED <- FRD), receive
rate [Hz] and age [ms]; with ``--json`` one object per line ``{"t", "n", "e", "d", "qw", "qx",
"qy", "qz"}``. Exits 0 after ``--count`` poses, 1 with a message naming the source when none
arrives within ``--timeout`` seconds (between two poses too), 2 on a bad configuration.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys

from gcs.options import add_set_argument

EXAMPLES = {
    "zenoh": "gcs mocap echo --set mocap.endpoints='[\"tcp/192.168.1.10:7447\"]' "
    "--set mocap.key=vrpn_mocap/cf1/pose --count 20",
    "ros2": "gcs mocap echo --set mocap.source=ros2 --set mocap.topic=/vrpn_mocap/cf1/pose "
    "--set mocap.domain_id=0 --count 20",
    "motioncapture": "gcs mocap echo --set mocap.source=motioncapture "
    "--set mocap.system=optitrack --set mocap.hostname=192.168.1.20 "
    "--set mocap.rigid_body=cf1 --count 20",
}
"""One command per ``mocap.source`` (shown by ``--help``), the README's configurations as
``--set`` keys."""


def add_mocap_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``gcs mocap echo`` to ``gcs``'s subparsers."""
    p = subparsers.add_parser("mocap", help="motion capture tools")
    sub = p.add_subparsers(dest="mocap_command", required=True)
    e = sub.add_parser(
        "echo",
        help="print the poses the GCS receives (NED/FRD)",
        description=__doc__.split("\n\n")[0],
        epilog="per source (or the same keys in --config FILE):\n"
        + "\n".join(f"  {source}: {cmd}" for source, cmd in EXAMPLES.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    e.add_argument("--config", metavar="FILE", help="TOML configuration file")
    add_set_argument(e, "mocap.source=ros2")
    e.add_argument("--count", type=int, default=0, metavar="N", help="exit after N poses")
    e.add_argument(
        "--timeout", type=float, default=10.0, metavar="S",
        help="exit 1 when no pose arrives within S seconds (default 10)",
    )  # fmt: skip
    e.add_argument("--json", action="store_true", help="one JSON object per line")
    return p


def format_line(sample, rate_hz: float, age_s: float) -> str:
    """The text line of one sample (see the module docstring)."""
    n, e, d = sample.pos
    qw, qx, qy, qz = sample.q
    return (
        f"{sample.t:12.4f}  ned {n:+8.3f} {e:+8.3f} {d:+8.3f}  "
        f"q {qw:+.4f} {qx:+.4f} {qy:+.4f} {qz:+.4f}  {rate_hz:6.1f} Hz  {age_s * 1e3:5.1f} ms"
    )


def format_json(sample) -> str:
    """The ``--json`` line of one sample."""
    n, e, d = (float(v) for v in sample.pos)
    qw, qx, qy, qz = (float(v) for v in sample.q)
    return json.dumps(
        {"t": sample.t, "n": n, "e": e, "d": d, "qw": qw, "qx": qx, "qy": qy, "qz": qz}
    )


async def echo(mc, count: int, timeout_s: float, as_json: bool, out=sys.stdout) -> int:
    """Print poses of the ``[mocap]`` table ``mc`` until ``count`` (0: until interrupted)."""
    from gcs.mocap.client import MocapError
    from gcs.mocap.sources import make_client

    client = make_client(mc)
    queue: asyncio.Queue = asyncio.Queue()
    client.add_listener(queue.put_nowait)
    try:
        await client.start()
    except (MocapError, OSError) as exc:
        print(f"gcs mocap echo: {exc}", file=sys.stderr)
        return 1
    n = 0
    try:
        while count <= 0 or n < count:
            try:
                sample = await asyncio.wait_for(queue.get(), timeout_s)
            except TimeoutError:
                what = client.source.describe() if client.source else repr(client.sub_key)
                st = client.stats
                print(
                    f"gcs mocap echo: no pose from {what} within {timeout_s:g} s "
                    f"({n} shown, {st.received} received, {st.bad} bad"
                    f"{'; last error: ' + client.last_error if client.last_error else ''})",
                    file=sys.stderr,
                )
                return 1
            line = format_json(sample) if as_json else format_line(
                sample, client.rate_hz, client.age_s()
            )  # fmt: skip
            print(line, file=out, flush=True)
            n += 1
    finally:
        await client.stop()
    return 0


def run_mocap(args: argparse.Namespace) -> int:
    """Run ``gcs mocap echo``; returns the exit code (ConfigError propagates: exit 2)."""
    from gcs.runner import FlyOptions, load_effective_config, parse_overrides

    if args.count < 0:
        raise ValueError(f"--count: must be >= 0, got {args.count}")
    if not args.timeout > 0:
        raise ValueError(f"--timeout: must be > 0 s, got {args.timeout}")
    cfg = load_effective_config(
        FlyOptions(config=args.config, overrides=parse_overrides(args.overrides))
    )
    try:
        return asyncio.run(echo(cfg.mocap, args.count, args.timeout, args.json))
    except KeyboardInterrupt:
        return 130

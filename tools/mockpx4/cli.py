"""``mockpx4``: a simulated PX4 quadrotor over MAVLink (UDP) with mocap published over Zenoh."""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import threading

from .config import load_config
from .faults import FAULT_KEYS, FaultError, parse_fault
from .link import parse_hostport
from .px4params import DEFAULT_PX4, PX4_LINES
from .vehicle import MockVehicle, Options


def build_parser() -> argparse.ArgumentParser:
    """The command line of mockpx4."""
    p = argparse.ArgumentParser(
        prog="mockpx4",
        description="Simulated PX4 quadrotor: MAVLink 2 over UDP (like PX4 SITL) and mocap as "
        "ROS 2 PoseStamped (ENU) over Zenoh.",
        epilog="Fault SPEC: NAME[:KEY=VALUE,...], e.g. mocap_dropout:at=5,duration=2; names: "
        "hover_offset(n,e,d) mocap_dropout mavlink_outage wind_gust(n,e,d) deny_offboard "
        "param_echo_off battery_low(level) rc_loss setpoint_loss; keys at, duration in s of "
        "simulated time.",
    )
    p.add_argument(
        "--mavlink-out",
        default="127.0.0.1:14540",
        metavar="HOST:PORT",
        help="where the GCS listens (udpin), default %(default)s",
    )
    p.add_argument(
        "--zenoh-listen",
        default="tcp/127.0.0.1:7447",
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on, default %(default)s",
    )
    p.add_argument(
        "--mocap-key",
        default="mocap/vehicle/pose",
        metavar="KEY",
        help="Zenoh key of the mocap pose, default %(default)s",
    )
    p.add_argument(
        "--mocap-rate",
        type=float,
        default=120.0,
        metavar="HZ",
        help="mocap publication rate, default %(default)s Hz",
    )
    p.add_argument(
        "--profile",
        choices=("fresh", "lab", "sitl"),
        default="fresh",
        help="parameter profile: fresh = PX4's defaults for a quadrotor (nothing set up for "
        "mocap); lab = what `gcs px4 setup` writes for GPS-free mocap flight; sitl = lab on a "
        "vehicle with PX4 SITL's hover noise and estimator lag, reboot denied; default "
        "%(default)s",
    )
    p.add_argument(
        "--px4",
        choices=PX4_LINES,
        default=DEFAULT_PX4,
        help="the PX4 line to follow where they differ: 1.14 (release/1.14) or 1.17 (main); "
        "default %(default)s",
    )
    p.add_argument(
        "--yaw0", type=float, default=0.0, metavar="DEG", help="initial heading, default 0"
    )
    p.add_argument(
        "--mocap-yaw",
        type=float,
        default=0.0,
        metavar="DEG",
        help="the mocap frame's x axis, clockwise from north (mocap poses are reported in it)",
    )
    p.add_argument(
        "--body-yaw",
        type=float,
        default=0.0,
        metavar="DEG",
        help="the mocap rigid body's forward axis misdefined by this angle (clockwise)",
    )
    rc = p.add_mutually_exclusive_group()
    rc.add_argument(
        "--rc", dest="rc", action="store_true", help="an RC link is present (for RC loss tests)"
    )
    rc.add_argument(
        "--no-rc", dest="rc", action="store_false", help="no RC link (the default, indoors)"
    )
    p.set_defaults(rc=False)
    p.add_argument("--seed", type=int, default=0, help="seed of every random source")
    p.add_argument("--config", metavar="FILE", help="TOML: vehicle, wind, noise, params, ...")
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a fault (repeatable): NAME[:KEY=VALUE,...], NAME one of "
        + ", ".join(FAULT_KEYS)
        + " (the grammar: tools/mockpx4/faults.py)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="run under SCHED_FIFO priority 10 when permitted (falls back to normal priority)",
    )
    p.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop when the process that started this one ends (for an embedded simulator)",
    )
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def _watch_parent(stop: threading.Event, period_s: float = 0.5) -> None:
    """Set `stop` once this process is orphaned (its parent ended, even by SIGKILL)."""
    parent = os.getppid()

    def watch() -> None:
        while not stop.wait(period_s):
            if os.getppid() != parent:
                logging.getLogger("mockpx4").info("parent process %d ended: stopping", parent)
                stop.set()

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv: list[str] | None = None) -> int:
    """Run until Ctrl-C or SIGTERM; prints the ``mockpx4 ready ...`` line on stdout."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        stream=sys.stderr,
        level=args.log_level,
        format="%(asctime)s.%(msecs)03d %(name)s %(levelname)s %(message)s",
        datefmt="%H:%M:%S",
    )
    try:
        if not 0.0 < args.mocap_rate <= 1000.0:
            raise ValueError(f"--mocap-rate: expected 0 < HZ <= 1000, got {args.mocap_rate}")
        if not args.mocap_key or any(c in args.mocap_key for c in "*$?#"):
            raise ValueError(f"--mocap-key: not a plain key expression: {args.mocap_key!r}")
        for flag, value in (
            ("--yaw0", args.yaw0),
            ("--mocap-yaw", args.mocap_yaw),
            ("--body-yaw", args.body_yaw),
        ):
            if not math.isfinite(value) or abs(value) > 360.0:
                raise ValueError(f"{flag}: expected degrees in [-360, 360], got {value}")
        cfg = load_config(args.config)
        opts = Options(
            mavlink_out=parse_hostport(args.mavlink_out),
            zenoh_listen=args.zenoh_listen,
            mocap_key=args.mocap_key,
            mocap_rate=args.mocap_rate,
            seed=args.seed,
            sim_config=cfg.sim,
            telemetry=cfg.telemetry,
            faults=[parse_fault(s) for s in args.fault],
            profile=args.profile,
            autopilot_params=cfg.autopilot_params,
            yaw0=args.yaw0,
            mocap_yaw=args.mocap_yaw,
            body_yaw=args.body_yaw,
            rc=args.rc,
            px4=args.px4,
        )
    except (ValueError, FaultError) as exc:
        print(f"mockpx4: error: {exc}", file=sys.stderr)
        return 2
    if args.realtime:
        MockVehicle.set_realtime()
    vehicle = MockVehicle(opts)
    try:
        ready = vehicle.open()
    except Exception as exc:
        print(f"mockpx4: error: cannot open links: {exc}", file=sys.stderr)
        vehicle.close()
        return 1

    def _stop(signum, _frame):
        logging.getLogger("mockpx4").info("signal %d: stopping", signum)
        vehicle.stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if args.exit_with_parent:
        _watch_parent(vehicle.stop)
    print(ready, flush=True)
    try:
        vehicle.run()
    finally:
        vehicle.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

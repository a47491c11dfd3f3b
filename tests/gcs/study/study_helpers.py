"""A tiny `gcs study` case (a 1 m eight at 2 rad/s in N-E, the config's model, 2 floor trials)
and the `gcs study` command line run in this process."""

import argparse

from gcs.study.command import add_study_parser

TINY = """
[trajectory]
scale = 1.0
omega = 2.0
spline_time = 1.0
axes = "ne"
[geofence]
max_step = 1.0
[sim]
turbulence = 0.0
[study]
model = "config"
floor_trials = 2
jobs = 2
"""


def run_study_cli(argv):
    """`gcs study ARGV` in this process; returns its exit code."""
    p = argparse.ArgumentParser(prog="gcs")
    add_study_parser(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(["study", *argv])
    return args.func(args)

"""`parse_uorb_top` on PX4's `uorb top -1` output as the MAVLink shell delivers it (screen
codes, the echoed command, the prompt)."""

from __future__ import annotations

from gcs.px4.checks import parse_uorb_top

PX4_OUTPUT = (
    "uorb top -1 odometry\n\x1b[2J\n"
    "\x1b[Kupdate: 1s, topics: 212, total publications: 80, 9.0 kB/s\n"
    "\x1b[KTOPIC NAME            INST #SUB RATE #Q SIZE\n"
    "\x1b[Kvehicle_odometry         0    6   30  1  112 \n"
    "\x1b[Kvehicle_visual_odometry  0    2   49  1  112 \n"
    "\x1b[Kvehicle_visual_odometry  1    1    7  1  112 \n"
    "nsh> "
)


def test_rates_by_the_header_columns():
    rates = parse_uorb_top(PX4_OUTPUT)
    assert rates == {"vehicle_odometry": 30.0, "vehicle_visual_odometry": 49.0}  # instance 0


def test_no_table_no_rates():
    assert parse_uorb_top("uorb top -1\nnsh: uorb: command not found\nnsh> ") == {}
    assert parse_uorb_top("\x1b[Kvehicle_visual_odometry  0    2   49  1  112 \n") == {}

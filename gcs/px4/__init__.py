"""What the GCS knows about PX4 (v1.15/v1.16) flying indoors on motion capture without GPS.

- `gcs.px4.params`: the parameters a mocap vehicle needs, each with its required value and why
  (PX4's parameter definitions and its "External Position Estimation" guide).
- `gcs.px4.checks`: the readiness check (`gcs px4 check`, and before every arming): parameters,
  EKF origin, mocap rate and latency at the vehicle, position and attitude gaps.
- `gcs.px4.setup`: `gcs px4 setup` / `restore`: back up, write, reboot when needed, restore.
- `gcs.px4.cli`: the `gcs px4` command.
"""


def add_px4_parser(sub) -> None:
    """`gcs px4 ...` (see `gcs.px4.cli`)."""
    from gcs.px4.cli import add_px4_parser as add

    add(sub)


def run_px4(args) -> int:
    from gcs.px4.cli import run_px4 as run

    return run(args)

"""What the GCS knows about PX4 (release/1.14 and main, 2026) flying indoors on motion capture
without GPS.

- `gcs.px4.params`: the parameters a mocap vehicle needs, each with its required value and why
  (PX4's parameter definitions and its "External Position Estimation" guide).
- `gcs.px4.checks`: the readiness check (`gcs px4 check`, and before every arming): parameters,
  EKF origin, mocap rate and latency at the vehicle, position and attitude gaps.
- `gcs.px4.setup`: `gcs px4 setup` / `restore`: back up, write, reboot when needed, restore.
The `gcs px4` command is `gcs.commands.px4`.
"""

"""What to fly: trajectories, the ILC grid, setpoint streams and checks, the initial-state gate,
configuration and model files (a functional core: no I/O beyond parsing text).

Modules: `trajectory` (eq. 3.1 figure-eight, circle, Lissajous, CSV waypoints), `grid` (ILC
grid with the one-step shift, resampling of the measured path), `setpoints` (stream series,
geofence, checks), `gate` (initial-state gate), `config` (TOML configuration), `model_file`
(identified-model files), `plan` (configuration -> trajectory and grid), `learning`
(configuration -> learner model and algorithm).
"""

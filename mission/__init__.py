"""What to fly: trajectories, the initial-state gate, setpoint checks and configuration."""

"""A simulated world (mock PX4, physics, mocap publisher) and benchmarks."""

"""Safety: monitors that name what is wrong (`gcs.engine.safety.monitor`) and one policy table from
cause to action (`gcs.engine.safety.policy`)."""

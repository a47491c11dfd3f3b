"""Safety: monitors that name what is wrong (`gcs.safety.monitor`) and one policy table from
cause to action (`gcs.safety.policy`)."""

"""Flight primitives: the setpoint pump (`gcs.flight.pump`) and offboard entry, goto, take-off
and landing on one vehicle (`gcs.flight.primitives`). No campaign logic."""

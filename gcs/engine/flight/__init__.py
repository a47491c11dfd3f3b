"""Flight primitives: the setpoint pump (`gcs.engine.flight.pump`) and offboard entry, goto, take-off
and landing on one vehicle (`gcs.engine.flight.primitives`). No campaign logic."""

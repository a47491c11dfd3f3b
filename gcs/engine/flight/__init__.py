"""The vehicle being flown: `flight` (phase, steps: offboard entry, goto, take-off, hold, land,
kill), `pump` (the one setpoint stream) and `mode_watch` (an uncommanded mode change, believed
only when two witnesses agree). Steps return an `Abort`; they decide nothing."""

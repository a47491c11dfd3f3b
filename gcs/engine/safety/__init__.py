"""Safety: detection (`monitor`, `takeover`), the one policy table from cause to action
(`policy`: Cause, Action, Abort, RULES, decide) and the reaction to each action (`recovery`)."""

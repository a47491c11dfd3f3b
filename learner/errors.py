"""Error type of the learner."""

from __future__ import annotations


class LearnerError(ValueError):
    """The learner cannot produce a safe next input (infeasible constraints, solver failure).

    ``constraint`` names the offending constraint when one is known (e.g. ``"first"``,
    ``"u_abs"``), else ``None``; ``details`` holds numbers for a log (e.g. the solver ``status``,
    ``iterations`` and KKT residuals of a rejected answer). The caller keeps the previous input.
    """

    def __init__(
        self, message: str, constraint: str | None = None, details: dict | None = None
    ) -> None:
        super().__init__(message)
        self.constraint = constraint
        self.details = dict(details or {})

"""Error type of the learner."""

from __future__ import annotations


class LearnerError(ValueError):
    """The learner cannot produce a safe next input (infeasible constraints, solver failure).

    ``constraint`` names the offending constraint when one is known (e.g. ``"first"``,
    ``"u_abs"``), else ``None``. The caller keeps the previous input.
    """

    def __init__(self, message: str, constraint: str | None = None) -> None:
        super().__init__(message)
        self.constraint = constraint

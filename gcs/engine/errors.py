"""The exceptions of the campaign engine (shared by its modules)."""

from __future__ import annotations

__all__ = ["CampaignError", "PreflightError", "TrialAborted"]


class CampaignError(RuntimeError):
    """A campaign command cannot be carried out; the message says why."""


class PreflightError(CampaignError):
    """Something is off before arming: the message lists every problem found."""


class TrialAborted(Exception):
    """Internal: the running trial stopped early for `reason`."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason

"""The exceptions of the campaign engine (shared by its modules). A flight step that stops
is not an exception: it returns an `Abort` (`gcs.engine.safety.policy`)."""

from __future__ import annotations

__all__ = ["CampaignError", "PreflightError"]


class CampaignError(RuntimeError):
    """A campaign command cannot be carried out; the message says why."""


class PreflightError(CampaignError):
    """Something is off before arming: the message lists every problem found."""

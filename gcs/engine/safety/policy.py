"""One table: what the GCS does about each cause that stops a trial.

Matched to what PX4 itself does (`src/modules/commander/failsafe/failsafe.cpp`): PX4 acts on
its own when setpoints stop (COM_OF_LOSS_T -> COM_OBL_RC_ACT), when the ground station is
silent (COM_DL_LOSS_T -> NAV_DLL_ACT) and when the position estimate is lost (Land or
Descend); the GCS never commands against that and never fights a pilot.

| cause            | action      | re-flown | what happens                                        |
|------------------|-------------|----------|-----------------------------------------------------|
| mocap            | land        | yes      | land at once (`safety.mocap_loss = "hold"`: hold,    |
|                  |             |          | land after `safety.mocap_recover_s`); never a       |
|                  |             |          | refused Hold                                        |
| mocap-implausible| land        | no       | a burst of refused samples or a second publisher    |
|                  |             |          | (`gcs.mocap.checks`): the stream is not trusted     |
| geofence         | land        | no       | the measured position left the geofence             |
| position         | land        | no       | PX4 lost its position while heartbeats still come  |
| estimate         | land        | no       | mocap and PX4's position/attitude disagree          |
| link             | wait-link   | yes      | stop commanding, wait for telemetry, then recover   |
| pilot            | hand-over   | no       | the vehicle left offboard: command nothing          |
| mode-unconfirmed | land        | no       | heartbeats report another mode that PX4's target    |
|                  |             |          | contradicts (`gcs.engine.safety.takeover`): not a pilot    |
| deviation        | return      | yes      | a gust or an unexpected response: back to the start |
| setpoint         | return      | no       | a refused setpoint (a learner output off bounds)    |
| gate             | return      | no       | the vehicle did not settle at the start point       |
| coverage         | return      | yes      | mocap did not cover the trial (a glitch)            |
| interrupted      | stop        | no       | Ctrl-C / stop: the campaign lands and ends          |
| operator         | stop        | no       | hold / land / kill asked by the operator            |
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["POLICY", "Policy", "cause_of", "policy_for"]


@dataclass(frozen=True)
class Policy:
    """`action`: "land", "wait-link", "hand-over", "return" or "stop"; `retry`: the trial is
    flown again (up to `safety.max_retries`) once the vehicle has recovered."""

    action: str
    retry: bool


POLICY: dict[str, Policy] = {
    "mocap": Policy("land", True),
    "mocap-implausible": Policy("land", False),
    "geofence": Policy("land", False),
    "position": Policy("land", False),
    "estimate": Policy("land", False),
    "link": Policy("wait-link", True),
    "pilot": Policy("hand-over", False),
    "mode-unconfirmed": Policy("land", False),
    "deviation": Policy("return", True),
    "setpoint": Policy("return", False),
    "gate": Policy("return", False),
    "coverage": Policy("return", True),
    "interrupted": Policy("stop", False),
    "operator": Policy("stop", False),
}

_PREFIXES = (
    ("mocap lost", "mocap"),
    ("mocap did not cover", "coverage"),
    ("mocap implausible", "mocap-implausible"),
    ("outside the geofence", "geofence"),
    ("position lost", "position"),
    ("estimate gap", "estimate"),
    ("attitude gap", "estimate"),
    ("link lost", "link"),
    ("vehicle left offboard", "pilot"),
    ("mode unconfirmed", "mode-unconfirmed"),
    ("deviation", "deviation"),
    ("setpoint refused", "setpoint"),
    ("setpoint stream stopped", "operator"),
    ("gate timeout", "gate"),
    ("interrupted", "interrupted"),
    ("shutdown", "interrupted"),
)


def cause_of(reason: str) -> str:
    """The cause (a key of POLICY) of an abort reason; "operator" for anything else
    (hold/land/kill requested)."""
    for prefix, cause in _PREFIXES:
        if reason.startswith(prefix):
            return cause
    return "operator"


def policy_for(reason: str) -> Policy:
    return POLICY[cause_of(reason)]

"""The one table of what the GCS does about each cause that stops a flight, kept the way PX4's
commander keeps its failsafes (`src/modules/commander/failsafe/framework.h`): a `Cause` enum,
an `Action` enum ordered by precedence, detection (`gcs.engine.safety.monitor`) apart from
reaction (`decide`, then one recovery per action in `gcs.engine.safety.recovery`).

Matched to what PX4 itself does (`failsafe/failsafe.cpp`): PX4 acts on its own when setpoints
stop (COM_OF_LOSS_T -> COM_OBL_RC_ACT), when the ground station is silent (COM_DL_LOSS_T ->
NAV_DLL_ACT) and when the position estimate is lost (Land or Descend); the GCS never commands
against that and never fights a pilot. The README's Safety table is `safety_table()` (a test
holds them equal).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum, StrEnum

__all__ = [
    "ENDED_PHASES", "RULES", "Abort", "Action", "Cause", "Decision", "Next", "Rule",
    "after_trial", "decide", "may_take_off", "safety_table",
]  # fmt: skip


class Cause(StrEnum):
    """Why a flight step stopped. The value is the short name shown in tables and events."""

    MOCAP = "mocap"  # the newest mocap sample older than mocap.max_age_s
    MOCAP_IMPLAUSIBLE = "mocap-implausible"  # gcs.mocap.checks latched an alarm
    GEOFENCE = "geofence"  # the measured position outside the geofence in the air
    POSITION = "position"  # PX4's LOCAL_POSITION_NED stopped while its attitude still comes
    ESTIMATE = "estimate"  # PX4's position or attitude far from mocap
    LINK = "link"  # no telemetry at all
    PILOT = "pilot"  # the vehicle left offboard (confirmed): someone else flies it
    MODE_UNCONFIRMED = "mode-unconfirmed"  # heartbeats the telemetry contradicts
    DEVIATION = "deviation"  # off the predicted path beyond safety.max_deviation
    SETPOINT = "setpoint"  # a setpoint failed its check (never sent)
    GATE = "gate"  # the initial-state gate timed out
    COVERAGE = "coverage"  # mocap did not cover the trial
    COMMAND = "command"  # an autopilot command refused, timed out or not acted on
    TERMINATED = "terminated"  # PX4 in Termination or lockdown: motors off
    INTERRUPTED = "interrupted"  # Ctrl-C / SIGTERM / shutdown
    OPERATOR = "operator"  # hold, land or kill asked by the operator


class Action(IntEnum):
    """What the GCS does about a cause, ordered by precedence: of two aborts the one with the
    higher action wins (a pilot's takeover over everything, as in PX4's framework)."""

    STOP = 0  # nothing more: the operator's own command (hold, land, kill, stop) acts
    RETURN = 1  # fly back to the start point and hover there
    WAIT_LINK = 2  # stop commanding, wait for telemetry; PX4's failsafe acts meanwhile
    HOLD_THEN_LAND = 3  # PX4 Hold, land unless mocap returns within safety.mocap_recover_s
    LAND = 4  # land and disarm
    HAND_OVER = 5  # command nothing: a pilot has the vehicle
    TERMINATED = 6  # command nothing: PX4 cut the motors (Termination, lockdown)

    @property
    def ends_flight(self) -> bool:
        """After it the campaign does not go on by itself: the operator decides."""
        return self >= Action.WAIT_LINK


@dataclass(frozen=True)
class Abort:
    """A flight step stopped: `cause` decides what happens, `detail` is for people (logs, the
    console, `summary.json`'s status) and is never parsed."""

    cause: Cause
    detail: str

    def __str__(self) -> str:
        return self.detail

    def over(self, earlier: Abort | None) -> Abort:
        """This abort, learned after `earlier` stopped the step: the one whose action has
        precedence, saying what the other was."""
        if earlier is None or earlier == self:
            return self
        if RULES[self.cause].action >= RULES[earlier.cause].action:
            return Abort(self.cause, f"{self.detail}; the trial had stopped: {earlier.detail}")
        return earlier


@dataclass(frozen=True)
class Rule:
    """One row of the table: the `action`, whether the trial is flown again (`retry`, up to
    `safety.max_retries`, once the vehicle has recovered), and the README's words: `when`
    (the cause), `gcs` (what the GCS does), `px4` (what PX4 does meanwhile), `again`."""

    action: Action
    retry: bool
    when: str
    gcs: str
    px4: str = "-"
    again: str = ""


_LAND = "lands"
_BACK = "back to the start point"
RULES: dict[Cause, Rule] = {
    Cause.MOCAP: Rule(
        Action.LAND,
        True,
        "mocap lost (older than `mocap.max_age_s`)",
        'lands at once (`safety.mocap_loss = "hold"`: Hold, land after '
        "`safety.mocap_recover_s`; a refused Hold is shown and it lands)",
        "dead-reckons, and after EKF2_NOAID_TOUT without a position: Land / Descend",
        "only after a Hold that mocap came back in; after a landing the operator decides",
    ),
    Cause.MOCAP_IMPLAUSIBLE: Rule(
        Action.LAND,
        False,
        'mocap implausible: a burst of refused samples or a second publisher (see "Security")',
        _LAND,
    ),
    Cause.GEOFENCE: Rule(
        Action.LAND, False, "the measured position outside `geofence.min`/`max` in the air", _LAND
    ),
    Cause.POSITION: Rule(
        Action.LAND,
        False,
        "PX4's position lost while its attitude still comes",
        _LAND,
        "Land / Descend",
    ),
    Cause.ESTIMATE: Rule(
        Action.LAND,
        False,
        "mocap and PX4 disagree in flight (`safety.max_estimate_gap`, `max_attitude_gap`)",
        _LAND,
    ),
    Cause.LINK: Rule(
        Action.WAIT_LINK,
        True,
        "MAVLink link lost (no telemetry for 1 s)",
        "stops streaming and commands nothing, waits up to `safety.link_wait_s` (30 s) for the "
        "link, then flies the "
        "trial again from PX4's Hold (lands if PX4 chose anything else)",
        "offboard loss after COM_OF_LOSS_T: COM_OBL_RC_ACT (Hold); after COM_DL_LOSS_T: "
        "NAV_DLL_ACT (Land)",
        "yes, while PX4 still holds in the air",
    ),
    Cause.PILOT: Rule(
        Action.HAND_OVER,
        False,
        "the vehicle left offboard (a pilot, a failsafe), confirmed by two witnesses: at least "
        "three consecutive heartbeats of the autopilot over more than 1.2 s report another "
        "mode, and PX4's position target (POSITION_TARGET_LOCAL_NED, asked at 10 Hz) is no "
        "longer a setpoint the GCS sent (without a target: the position beyond "
        "`safety.max_deviation` from them)",
        "never fights: stops streaming, commands nothing (until confirmed it streams on; PX4 "
        "ignores setpoints outside offboard)",
        "the pilot flies",
    ),
    Cause.MODE_UNCONFIRMED: Rule(
        Action.LAND,
        False,
        "heartbeats report another mode while PX4's target is still the GCS's setpoint "
        "(forged or corrupted heartbeats, not a pilot), for 5 s",
        "streams on meanwhile, then lands (`mode unconfirmed: ...`)",
    ),
    Cause.DEVIATION: Rule(
        Action.RETURN,
        True,
        "deviation beyond `safety.max_deviation` from the predicted path (a gust)",
        _BACK,
    ),
    Cause.SETPOINT: Rule(Action.RETURN, False, "a refused setpoint (never sent)", _BACK),
    Cause.GATE: Rule(Action.RETURN, False, "the initial-state gate timed out", _BACK),
    Cause.COVERAGE: Rule(Action.RETURN, True, "mocap did not cover the trial (a glitch)", _BACK),
    Cause.COMMAND: Rule(
        Action.LAND,
        False,
        "an autopilot command refused, timed out or not acted on (arm, take-off, offboard), "
        "with the autopilot's reason",
        "lands: Land again when PX4 refuses it or does not act on it, then Hold between Land "
        "commands until the vehicle is down or a pilot takes it (never exits first); disarms "
        "on the ground",
    ),
    Cause.TERMINATED: Rule(
        Action.TERMINATED,
        False,
        "PX4 in Flight Termination or lockdown (its HEARTBEAT's system_status "
        "FLIGHT_TERMINATION, `streams/HEARTBEAT.hpp`)",
        "reports it, stops streaming and commands nothing more (no Land: the motors are off); "
        "every completed trial is on disk",
        "motors off, armed, until disarmed or rebooted",
    ),
    Cause.INTERRUPTED: Rule(
        Action.STOP,
        False,
        "Ctrl-C or SIGTERM",
        "ends the trial, lands, disarms and ends",
        again="on `--resume`",
    ),
    Cause.OPERATOR: Rule(
        Action.STOP, False, "hold, land or kill asked by the operator", "does as asked"
    ),
}
if RULES.keys() != set(Cause):  # checked at import: every cause has its rule
    raise AssertionError(f"RULES lacks {sorted(set(Cause) - RULES.keys())}")


@dataclass(frozen=True)
class Decision:
    """What to do about `abort`: the recovery `action`, and `retry` (fly the trial again once
    the recovery leaves the vehicle able to: linked, in the air, mocap fresh, no pilot)."""

    abort: Abort
    action: Action
    retry: bool


def decide(abort: Abort, attempts: int, safety, stopping: bool = False) -> Decision:
    """The decision about `abort` after `attempts` flights of the trial (this one included) under
    `safety` (`mission.config.SafetyConfig`: max_retries, mocap_loss); `stopping`: a stop was
    requested, so nothing is flown again. Pure."""
    rule = RULES[abort.cause]
    action = rule.action
    if abort.cause is Cause.MOCAP and safety.mocap_loss == "hold":
        action = Action.HOLD_THEN_LAND
    retry = rule.retry and attempts <= safety.max_retries and not stopping
    return Decision(abort, action, retry)


ENDED_PHASES = ("landed", "land", "hold", "pilot", "link-lost", "killed", "terminated")
"""Phases after which an aborted campaign waits for the operator."""


class Next(Enum):
    """What the campaign does after a trial."""

    TRIAL = "the next trial"
    RETRY = "the same trial again"
    STOP = "stop: the operator decides"


def may_take_off(phase: str, pilot_control: bool, land_between_trials: bool) -> bool:
    """Whether `run` may start another trial (taking off if needed) from `phase`: never with a
    pilot in control, after a kill or a link loss, nor after a failsafe landing (unless every
    trial is a full take-off-to-landing mission)."""
    if pilot_control or phase in ("killed", "link-lost", "terminated"):
        return False
    return phase != "landed" or land_between_trials


def after_trial(result, decision: Decision | None, phase: str, in_air: bool) -> Next:
    """The stop rule of a campaign after trial `result` (`gcs.engine.state.TrialResult`) and
    the decision about its abort (None when it flew): a learned trial goes on; an abort whose
    recovery left the vehicle able to fly it again (`decision.retry`) repeats it; any other
    abort that ended the flight (a failsafe action, a phase the operator must answer, on the
    ground) stops; an abort that came back to hover (a return) goes on to the next trial."""
    if result.ok:
        return Next.TRIAL
    if decision is not None and decision.retry:
        return Next.RETRY
    ended = decision is not None and decision.action.ends_flight
    if ended or phase in ENDED_PHASES or not in_air:
        return Next.STOP
    return Next.TRIAL


def safety_table() -> str:
    """The README's table of causes (Markdown), made from `RULES`."""
    lines = ["| cause | the GCS | PX4 meanwhile | flown again |", "|---|---|---|---|"]
    for rule in RULES.values():
        again = rule.again or ("yes" if rule.retry else "no")
        lines.append(f"| {rule.when} | {rule.gcs} | {rule.px4} | {again} |")
    return "\n".join(lines)

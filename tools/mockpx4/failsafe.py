"""PX4's failsafe state machine: which action the commander takes and which mode it flies.

Follows ``src/modules/commander/failsafe/failsafe.cpp`` (``checkStateAndMode``: manual control
loss with COM_RCL_EXCEPT, GCS connection loss with NAV_DLL_ACT/COM_DLL_EXCEPT, the mode
fallback with COM_OBL_RC_ACT and COM_POSCTL_NAVL; ``fromNavDllOrRclActParam``,
``fromOffboardLossActParam``) and ``failsafe/framework.cpp`` (``checkFailsafe`` adding and
keeping actions, ``getSelectedAction``: the worst action, the COM_FAIL_ACT_T Hold delay, user
takeover by a mode change, the fallback chain Position -> Altitude -> Stabilized -> Hold ->
Return -> Land -> Descend -> Terminate, "already landing: no RTL").

Simplifications: only the failsafes the mock can trigger (manual control, GCS link, offboard
signal, position/altitude loss through the mode fallback); no battery, geofence, wind or
mission failsafes; user takeover by RC sticks is not modelled (the mock has no sticks).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from .modes import FlightMode as M
from .requirements import MANUAL_CONTROL, Flags, requirements


class Action(enum.IntEnum):
    """FailsafeBase::Action, in PX4's order of severity."""

    NONE = 0
    WARN = 1
    FALLBACK_POSCTRL = 2
    FALLBACK_ALTCTRL = 3
    FALLBACK_STAB = 4
    HOLD = 5
    RTL = 6
    LAND = 7
    DESCEND = 8
    DISARM = 9
    TERMINATE = 10


MODE_OF_ACTION = {
    Action.FALLBACK_POSCTRL: M.POSCTL,
    Action.FALLBACK_ALTCTRL: M.ALTCTL,
    Action.FALLBACK_STAB: M.STABILIZED,
    Action.HOLD: M.HOLD,
    Action.RTL: M.RTL,
    Action.LAND: M.LAND,
    Action.DESCEND: M.DESCEND,
    Action.TERMINATE: M.TERMINATION,
}

#: NAV_DLL_ACT / NAV_RCL_ACT value -> action (fromNavDllOrRclActParam).
LINK_LOSS_ACTION = {
    1: Action.HOLD,
    2: Action.RTL,
    3: Action.LAND,
    5: Action.TERMINATE,
    6: Action.DISARM,
}
#: COM_OBL_RC_ACT value -> (action, intended mode) (fromOffboardLossActParam).
OFFBOARD_LOSS_ACTION = {
    0: (Action.FALLBACK_POSCTRL, M.POSCTL),
    1: (Action.FALLBACK_ALTCTRL, M.ALTCTL),
    2: (Action.FALLBACK_STAB, M.STABILIZED),
    3: (Action.RTL, M.RTL),
    4: (Action.LAND, M.LAND),
    5: (Action.HOLD, M.HOLD),
    6: (Action.TERMINATE, M.TERMINATION),
    7: (Action.DISARM, None),
}
_AUTO_MODES = (M.HOLD, M.TAKEOFF, M.LAND, M.RTL, M.DESCEND)

# Causes (events::px4::enums::failsafe_cause_t).
CAUSE_GENERIC = "generic"
CAUSE_RC = "manual control loss"
CAUSE_GCS = "GCS connection loss"


def link_loss_ignored(mode: M, mask: int) -> bool:
    """``Failsafe::isFailsafeIgnored``: COM_RCL_EXCEPT / COM_DLL_EXCEPT bits 0 Mission,
    1 auto modes (Hold, Takeoff, Land, Return, Descend), 2 Offboard."""
    if mode == M.MISSION:
        return bool(mask & 1)
    if mode in _AUTO_MODES:
        return bool(mask & 2)
    if mode == M.OFFBOARD:
        return bool(mask & 4)
    return False


def can_run(mode: M, flags: Flags) -> bool:
    """``FailsafeBase::modeCanRun`` (`failsafe/framework.cpp`, both lines): every requirement
    of ``mode`` met except manual control, which "is handled separately" (the RC-loss
    failsafe): the fallback chain may pick Position mode without an RC link."""
    return all(flags.ok(r) for r in requirements(mode, flags.px4) if r != MANUAL_CONTROL)


def mode_fallback(flags: Flags, mode: M, obl_rc_act: int, posctl_navl: int) -> Action:
    """``Failsafe::checkModeFallback`` (v1.15): the action when the intended mode cannot run."""
    action = Action.NONE
    if mode == M.OFFBOARD and not flags.offboard_signal:
        action, target = OFFBOARD_LOSS_ACTION.get(int(obl_rc_act), OFFBOARD_LOSS_ACTION[0])
        if action == Action.DISARM:
            return action
        mode = target
    if posctl_navl == 0:
        if mode == M.POSCTL and not can_run(M.POSCTL, flags):
            action, mode = Action.FALLBACK_ALTCTRL, M.ALTCTL
        if mode == M.ALTCTL and not can_run(M.ALTCTL, flags):
            action, mode = Action.FALLBACK_STAB, M.STABILIZED
    else:
        if mode == M.POSCTL and not can_run(M.POSCTL, flags):
            action, mode = Action.LAND, M.LAND
            if not can_run(M.LAND, flags):
                action, mode = Action.DESCEND, M.DESCEND
        if mode == M.ALTCTL and not can_run(M.ALTCTL, flags):
            action, mode = Action.DESCEND, M.DESCEND
    if not can_run(mode, flags):
        action = Action.RTL
    return action


def fall_back(action: Action, flags: Flags) -> Action:
    """``getSelectedAction``'s chain: the first mode from ``action`` on that can run."""
    chain = (
        (Action.FALLBACK_POSCTRL, M.POSCTL),
        (Action.FALLBACK_ALTCTRL, M.ALTCTL),
        (Action.FALLBACK_STAB, M.STABILIZED),
        (Action.HOLD, M.HOLD),
        (Action.RTL, M.RTL),
        (Action.LAND, M.LAND),
        (Action.DESCEND, M.DESCEND),
    )
    if action < Action.FALLBACK_POSCTRL or action in (Action.DISARM, Action.TERMINATE):
        return action
    for act, mode in chain:
        if act >= action and can_run(mode, flags):
            return act
    return Action.TERMINATE


@dataclass
class _Entry:
    action: Action
    cause: str
    clear_on_mode_change: bool  # ClearCondition::OnModeChangeOrDisarm (else when it clears)
    failing: bool = True


@dataclass(frozen=True)
class Decision:
    """What the commander flies: ``mode`` (the nav state), the selected ``action``, the
    ``delayed`` action while holding for COM_FAIL_ACT_T, and its ``cause``."""

    mode: M
    action: Action
    delayed: Action
    cause: str


class Failsafe:
    """One instance per boot; ``update`` once per commander tick (see module docstring)."""

    def __init__(self) -> None:
        self._entries: dict[str, _Entry] = {}
        self._delay = 0.0
        self._takeover = False
        self._was_armed = False
        self._rc_lost_at_arming = False
        self.selected = Action.NONE

    def user_mode_changed(self) -> None:
        """The user changed the intended mode: clear what waits for a mode change, and take
        over from a failsafe that is still failing (framework.cpp, takeover by mode switch)."""
        self._drop_cleared(mode_change=True)
        if self.selected > Action.WARN and self._entries:
            self._takeover = True

    def _drop_cleared(self, mode_change: bool) -> None:
        for key in [k for k, e in self._entries.items() if not e.failing]:
            if mode_change or not self._entries[key].clear_on_mode_change:
                del self._entries[key]

    def _check(
        self,
        key: str,
        failing: bool,
        action: Action,
        cause: str,
        mode_change: bool,
        delayed: bool,
        params,
    ) -> None:
        entry = self._entries.get(key)
        if failing and action > Action.NONE:
            if entry is None:
                self._entries[key] = _Entry(action, cause, mode_change)
                if delayed and action != Action.WARN and self._delay == 0.0:
                    self._delay = float(params.get("COM_FAIL_ACT_T", 5.0))
                if action >= Action.HOLD:
                    self._takeover = False
            else:
                entry.failing, entry.action = True, action
        elif entry is not None:
            entry.failing = False

    def update(self, dt: float, armed: bool, user_mode: M, flags: Flags, params) -> Decision:
        """The decision for this tick; ``params`` maps PX4 parameter names to values."""
        if armed and not self._was_armed:
            self._rc_lost_at_arming = not flags.manual_control
        if not armed:
            self._rc_lost_at_arming = not flags.manual_control
            self._entries.clear()
            self._delay = 0.0
            self._takeover = False
        self._was_armed = armed
        if flags.manual_control:
            self._rc_lost_at_arming = False
        p = params
        rc_ignored = (
            link_loss_ignored(user_mode, int(p.get("COM_RCL_EXCEPT", 0))) or self._rc_lost_at_arming
        )
        if int(p.get("COM_RC_IN_MODE", 3)) != 4 and not rc_ignored:
            act = LINK_LOSS_ACTION.get(int(p.get("NAV_RCL_ACT", 2)), Action.NONE)
            self._check(
                "rc", not flags.manual_control, act, CAUSE_RC, act != Action.DISARM, True, p
            )
        else:
            self._check("rc", False, Action.NONE, CAUSE_RC, True, True, p)
        dll_act = int(p.get("NAV_DLL_ACT", 0))
        dll_ignored = (
            user_mode == M.LAND
            or link_loss_ignored(user_mode, int(p.get("COM_DLL_EXCEPT", 0)))
            or not armed
        )
        if dll_act != 0 and not dll_ignored:
            act = LINK_LOSS_ACTION.get(dll_act, Action.NONE)
            self._check("gcs", not flags.gcs_link, act, CAUSE_GCS, act != Action.DISARM, True, p)
        else:
            self._check("gcs", False, Action.NONE, CAUSE_GCS, True, True, p)
        fallback = mode_fallback(
            flags, user_mode, int(p.get("COM_OBL_RC_ACT", 0)), int(p.get("COM_POSCTL_NAVL", 0))
        )
        self._check("mode", fallback != Action.NONE, fallback, CAUSE_GENERIC, False, False, p)
        self._drop_cleared(mode_change=False)
        return self._select(dt, armed, user_mode, flags)

    def _select(self, dt: float, armed: bool, user_mode: M, flags: Flags) -> Decision:
        if not armed:
            self.selected = Action.NONE
            return Decision(user_mode, Action.NONE, Action.NONE, CAUSE_GENERIC)
        action, cause, delayed = Action.NONE, CAUSE_GENERIC, Action.NONE
        for e in self._entries.values():
            if e.action > action:
                action, cause = e.action, e.cause
        if not self._entries:
            self._takeover = False
        # clearDelayIfNeeded: already beyond Hold, Hold not available, or taken over.
        if self.selected > Action.HOLD or not can_run(M.HOLD, flags) or self._takeover:
            self._delay = 0.0
        if (
            self._delay > 0.0
            and not self._takeover
            and action not in (Action.DISARM, Action.TERMINATE)
        ):
            delayed, action = action, Action.HOLD
            self._delay = max(self._delay - dt, 0.0)
        if self._takeover and action in (Action.HOLD, Action.RTL, Action.LAND, Action.DESCEND):
            action, delayed = Action.WARN, Action.NONE
            fb = mode_fallback(flags, user_mode, 0, 0)
            action = max(action, fb)
        action = fall_back(action, flags)
        landing = user_mode == M.LAND and can_run(M.LAND, flags)
        if landing and Action.RTL in (action, delayed):
            action, delayed = Action.WARN, Action.NONE
        self.selected = action
        mode = MODE_OF_ACTION.get(action, user_mode)
        return Decision(mode, action, delayed, cause)

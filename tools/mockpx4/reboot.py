"""The reboot of the mock autopilot: MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN as PX4's commander
answers it (`src/modules/commander/Commander.cpp`), the silence and the fresh boot, PX4's
parameter autosave (``src/lib/parameters/parameters.cpp`` ``param_autosave``: a write is saved
300 ms later, or 2 s after the previous save when that is later, so that a reboot right after
a write loses it), and the faults about them (`faults.py`): ``deny_reboot`` (PX4 on POSIX,
SITL, has no board reset) with an optional power cycle, and ``param_save_fail`` (written
values not saved: lost at the next boot). :class:`RebootMixin` is a part of
`vehicle.MockVehicle`, whose state it uses.
"""

from __future__ import annotations

import logging
import math
import time

from tools.sim.frames import yaw_of

from .commander import ACCEPTED, DENIED

log = logging.getLogger("mockpx4")

REBOOT_SILENCE_S = 3.0  # a rebooting autopilot is silent this long [s]
AUTOSAVE_DELAY_S = 0.3  # parameters.cpp: a write is saved this long after it at the earliest
AUTOSAVE_RATE_S = 2.0  # parameters.cpp: at most one save this often


def autosave_delay(since_last_save: float) -> float:
    """``param_autosave``'s delay [s] of a save scheduled ``since_last_save`` [s] after the
    previous one."""
    if since_last_save < AUTOSAVE_RATE_S and since_last_save + AUTOSAVE_DELAY_S < AUTOSAVE_RATE_S:
        return AUTOSAVE_RATE_S - since_last_save
    return AUTOSAVE_DELAY_S


class RebootMixin:
    """`_reboot_command` answers the command, `_reboot_tick` (each loop pass) carries out a
    reboot or power cycle, `_note_unsaved` keeps what a failing parameter storage loses."""

    def _note_unsaved(self, name: str) -> None:
        """Before `name` is written: under ``param_save_fail`` its saved value is kept, and
        comes back at the next boot."""
        if self.faults.active("param_save_fail", self.t) is not None:
            self._unsaved.setdefault(name, self._store_get(name))
        self._autosave.setdefault(name, self._store_get(name))
        if self._save_at is None:
            now = time.monotonic()
            self._save_at = now + autosave_delay(now - self._last_save)

    def _autosave_tick(self, now: float) -> None:
        """The scheduled autosave: what was written since the last one is saved."""
        if self._save_at is not None and now >= self._save_at:
            self._autosave.clear()
            self._save_at = None
            self._last_save = now

    def _reboot_command(self, action: float) -> tuple[int, str]:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (Commander.cpp): 0 nothing, 1 reboot when
        disarmed; anything else (shutdown, bootloader) DENIED."""
        a = round(action) if math.isfinite(action) else -1
        if a == 0:
            return ACCEPTED, "nothing to do"
        deny = self.faults.active("deny_reboot", self.t)
        if deny is not None:
            # Commander.cpp, case VEHICLE_CMD_PREFLIGHT_REBOOT_SHUTDOWN: the `param1 == 1` branch
            # (px4_reboot_request) is compiled only `#if defined(CONFIG_BOARDCTL_RESET)`, which
            # PX4 on POSIX (SITL) lacks, so the command falls to `else`: DENIED, with no text.
            if deny.values["restart_after"] > 0.0 and self._reboot_at is None:
                self._reboot_at = time.monotonic() + deny.values["restart_after"]  # power cycle
            return DENIED, "reboot denied (fault deny_reboot: no board reset)"
        if a != 1 or self.commander.armed:
            return DENIED, "reboot denied" + (" while armed" if self.commander.armed else "")
        self._reboot_at = time.monotonic() + 0.4  # px4_reboot_request(false, 400 ms)
        return ACCEPTED, "rebooting"

    def _reboot_tick(self, now: float) -> None:
        """Go silent, then come back as a fresh boot: new boot time, simulated time from 0, the
        flight stack restarted, the saved parameters applied (``ParamTable.reboot``; values
        written under ``param_save_fail`` back to what was saved before)."""
        if not self._rebooting:
            self._autosave_tick(now)
        if self._reboot_at is None or now < self._reboot_at:
            return
        if not self._rebooting:
            log.info("t=%.3f rebooting: silent for %.1f s", self.t, REBOOT_SILENCE_S)
            self._rebooting = True
            self._rebooting_until = now + REBOOT_SILENCE_S
            self.link.outage = True
            return
        if now < self._rebooting_until:
            return
        self._reboot_at = None
        self._rebooting = False
        lost = {**self._autosave, **self._unsaved}  # not saved: back to the value saved
        for name in self._autosave:
            log.info("%s was not autosaved before the reboot: lost", name)
        self._autosave.clear()
        self._save_at = None
        for name, value in lost.items():
            if name in self.table:
                self.table.set(name, value, check_range=False)
            else:
                self.sim.set_param(name, value)
        self._unsaved.clear()
        self.table.reboot()
        self._mocap_clock += self.t
        st = self.sim.state
        self.sim.reset(pos_ned=(float(st.pos[0]), float(st.pos[1]), 0.0), yaw=yaw_of(st.q))
        self._new_autopilot()
        self.t0 = now
        self.t_sim_offset = 0.0
        self.t_boot = now
        self.t_gcs_heartbeat = -math.inf
        self.t_rc_lost = -math.inf
        self.reboots += 1
        self.link.outage = False
        log.info("rebooted (%d): saved parameters applied", self.reboots)

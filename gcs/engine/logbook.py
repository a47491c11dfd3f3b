"""The campaign's logbook: the trials recorded so far (`results`), the next trial's index
and the session on disk they are kept in (`gcs.engine.records` writes the files). A trial
counts ("ok" in the table) only once it is on disk; a failed write stops the campaign before
the next trial."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable
from typing import Any

import numpy as np

from gcs.engine import results as rs
from gcs.engine.errors import CampaignError
from gcs.engine.events import EventBus
from gcs.engine.state import TrialResult

log = logging.getLogger(__name__)

__all__ = ["Logbook"]


class Logbook:
    """The trials of one campaign on `grid`, kept in `session` (None: nothing on disk).

    `warn(kind, message)` says a lost write; every stored trial is an event on `events`."""

    def __init__(self, session, grid, events: EventBus, warn: Callable[..., None]):
        self.session = session
        self.grid = grid
        self.events = events
        self.warn = warn
        self.results: list[TrialResult] = []
        self.next_j = 0
        self._event_write_failed = False

    def append_event(self, event) -> None:
        """Event listener: every event into the session's event log (a failed write, e.g. a
        full disk, is said once; the trial write then stops the campaign)."""
        if self.session is None:
            return
        try:
            self.session.append_event(event.to_dict())
        except Exception as exc:
            if not self._event_write_failed:
                self._event_write_failed = True
                log.error("writing events to the session failed: %s", exc)

    def restore(self, learner) -> np.ndarray | None:
        """Continue the recorded campaign, checked against the grid first (SessionError naming
        the file): its completed trials, the learner's state; returns the next input (N, ny)
        or None when nothing was recorded."""
        from gcs.engine.records import check_resume

        session = self.session
        rows = list(session.completed_trials()) if session is not None else []
        if not rows:
            return None
        check_resume(session, self.grid)  # never learn from an inconsistent session
        for row in rows:
            meta = session.trial_info(int(row["j"])).get("meta") or {}
            self.results.append(rs.result_from_row({**meta, **row}))
        self.next_j = session.next_j
        state = session.learner_state()
        if state:
            learner.load_state_dict(dict(state))
        U_next = session.next_input()
        return None if U_next is None else np.asarray(U_next, dtype=float)

    def store(self, result: TrialResult, arrays: dict[str, Any], run, U_next, learner_state,
              mocap_stats=None) -> None:  # fmt: skip
        """Keep trial `result` with its `arrays`, the `run` (`gcs.engine.trial.TrialRun`), the
        next input U_next (N, ny) and the learner's state; CampaignError if it could not be
        written (the trial then counts only if its folder is complete on disk)."""
        if self.session is not None:
            from gcs.engine.records import storage_lost, write_trial
            from gcs.session import StorageError

            arrays = dict(arrays, U_next=np.asarray(U_next, dtype=float))
            arrays.setdefault("window_mask", np.asarray(self.grid.window_mask))
            try:
                write_trial(self.session, result, arrays, run.trace, run.prog, run.gate_log,
                            learner_state, self.events.history, grid=self.grid,
                            mocap_stats=mocap_stats)  # fmt: skip
            except StorageError as exc:  # stop before the next trial; shutdown lands
                if exc.saved:
                    self.results.append(result)
                    self.next_j = result.j + 1
                self.warn("storage", storage_lost(exc))
                raise CampaignError(storage_lost(exc)) from None
        self.results.append(result)
        self.next_j = result.j + 1
        row = result.summary_row()
        del row["j"]
        self.events.emit(
            "trial_result", rs.result_line(result), level="info" if result.ok else "warning",
            j=result.j, e_pos_window=result.e_pos_window, **row,
        )  # fmt: skip

    def store_partial(self, j: int, reason: str, arrays: dict[str, Any], run) -> None:
        """Keep an attempt that is not a completed trial beside the trials (`interrupted_NNN`)."""
        if self.session is not None:
            from gcs.engine.records import write_partial

            write_partial(self.session, j, reason, arrays, run.trace, run.prog, run.gate_log)
        self.events.emit("abort", f"trial {j} stopped; its recording is kept as partial",
                         level="warning", j=j)  # fmt: skip

    def add_attempt(self, result: TrialResult) -> None:
        """An attempt flown again: a row of `summary.json["final"]`, written now."""
        self.results.append(result)
        self.write_final()

    def write_final(self) -> None:
        if self.session is not None:
            from gcs.engine.records import write_final

            with contextlib.suppress(Exception):
                write_final(self.session, self.results)

    def all_learned(self, n_trials: int) -> bool:
        """Every trial of the campaign flown and learned (attempts flown again excepted)."""
        return self.next_j >= n_trials and all(r.ok or r.flown_again for r in self.results)

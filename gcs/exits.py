"""The exit codes of every `gcs` command: one table, documented in the README ("Exit codes",
held equal by a test). No command ends with a traceback: whatever fails is one line on
standard error and one of these codes."""

from __future__ import annotations

from enum import IntEnum

__all__ = ["Exit", "exit_table"]


class Exit(IntEnum):
    """An exit code, with what it means to the operator (`meaning`)."""

    OK = 0
    FAILED = 1
    BAD_INPUT = 2
    NOT_LEARNED = 3
    NOT_READY = 4
    INTERRUPTED = 130

    @property
    def meaning(self) -> str:
        return _MEANING[self]


_MEANING = {
    Exit.OK: "done: every trial learned (`gcs fly`), the check passed (`gcs px4 check`), the "
    "files written",
    Exit.FAILED: "a flight or command could not be carried out: the autopilot refused or did "
    "not act, the link or the vehicle was lost, the simulator failed, storage was lost "
    "mid-campaign (a trial could not be written); every completed trial is kept, the vehicle "
    "was landed or left to the pilot",
    Exit.BAD_INPUT: "bad input, refused before anything flew or was written: a configuration "
    "key, flag, file or session, or a session root with no room or no write access for a "
    "trial (the error names it)",
    Exit.NOT_LEARNED: "the campaign ended with a trial not learned (aborted and not flown "
    "again); the table says why",
    Exit.NOT_READY: "`gcs px4 check`: the vehicle is not ready for mocap flight; the table "
    "says what to change (`gcs px4 setup`)",
    Exit.INTERRUPTED: "Ctrl-C or SIGTERM: the vehicle landed, every completed trial kept "
    "(`--resume` continues)",
}


def exit_table() -> str:
    """The README's table of exit codes (Markdown)."""
    rows = ["| code | meaning |", "|---|---|"]
    rows += [f"| {int(code)} | {code.meaning} |" for code in Exit]
    return "\n".join(rows)

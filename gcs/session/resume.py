"""Whether a session may be continued (``--resume``): every completed trial checked against
what would fly next and against the trials before it, so a swapped, renamed, copied or
edited trial folder is refused, naming it, before anything starts."""

from __future__ import annotations

from typing import Any

from gcs.session.errors import SessionError
from gcs.session.files import npz_fingerprint
from gcs.session.hashes import text_hash

Session = Any
"""A `gcs.session.store.Session` (not imported: the store calls this module)."""


def check_resume(session: Session, trajectory_sha256: str, model_toml: str | None) -> None:
    """Refuse (SessionError naming the file) to continue ``session`` unless every completed
    trial ``j`` (its folder ``trial_<j>``, its ``trial.json`` ``j``, in order 0 .. n-1: checked
    on opening) was flown with the session's ``config.toml``, ``model_toml`` and the trajectory
    of ``trajectory_sha256`` (`gcs.session.trajectory_hash`), records a learner iteration that
    follows the trial before (the same after an aborted trial or a refused update, one more
    after a learned one) and equal to its ``learner_state.npz``'s, and repeats no other trial's
    recording; then the last trial's learner state and next input must be readable."""
    n = session.next_j
    if n == 0:
        return
    hashes = {
        "config_sha256": ("config.toml", text_hash(session.config_toml())),
        "model_sha256": ("model.toml", text_hash(model_toml)),
    }
    previous = 0
    seen: dict[tuple, int] = {}
    for j in range(n):
        tdir = session.trial_dir(j)
        info = session.trial_info(j)
        where = f"{tdir.name}/trial.json"
        prov = (info.get("meta") or {}).get("provenance")
        if not isinstance(prov, dict):
            raise SessionError(f"{tdir / 'trial.json'}: no provenance (recorded by an older "
                               "version)")  # fmt: skip
        for key, (name, digest) in hashes.items():
            if prov.get(key) != digest:
                raise SessionError(
                    f"{session.path / name}: differs from the one trial {j} was flown with "
                    f"({where} {key})"
                )
        if prov.get("trajectory_sha256") != trajectory_sha256:
            raise SessionError(
                f"{session.path / 'config.toml'}: the trajectory differs from the one trial {j} "
                f"was flown with ({where} trajectory_sha256; trajectory.* in the file, an "
                "override, or trajectory.file)"
            )
        it = prov.get("learner_iteration")
        steps = (0,) if info["status"] != "ok" else (0, 1)
        if it is None or it - previous not in steps:
            raise SessionError(
                f"{tdir / 'trial.json'}: learner iteration {it} cannot follow {previous} "
                f"{'at the start' if j == 0 else f'of trial {j - 1}'} (trial folders swapped, "
                "copied or edited)"
            )
        previous = it
        _check_state_iteration(session, j, it, required=j == n - 1)
        for name in ("mocap", "setpoints"):
            p = tdir / f"{name}.npz"
            key = (name, npz_fingerprint(p)) if p.is_file() else None
            if key is not None and key in seen:
                raise SessionError(
                    f"{tdir}: a copy of trial_{seen[key]:03d} (the same {name}.npz): trial "
                    "folders copied"
                )
            if key is not None:
                seen[key] = j
    session.learner_state()
    session.next_input()


def _check_state_iteration(session: Session, j: int, it: int, required: bool) -> None:
    """Trial ``j``'s ``learner_state.npz`` holds the iteration ``it`` its ``trial.json``
    records (the file may be absent but for the last trial)."""
    p = session.trial_dir(j) / "learner_state.npz"
    if not p.is_file():
        if required:
            raise SessionError(f"{p}: missing (needed to continue the campaign)")
        return
    state = session.load_arrays(j, "learner_state", names=("iteration",))
    got = state.get("iteration")
    if got is None or int(got) != it:
        raise SessionError(
            f"{p}: iteration {None if got is None else int(got)} is not the {it} recorded in "
            f"{p.parent.name}/trial.json"
        )

"""``gcs export SESSION --mcap OUT.mcap``: one MCAP file of a session for Foxglove, with the
topics and schemas of the live view (`gcs.live.topics`, ``gcs fly --foxglove``), written by
the Foxglove SDK:

- ``/mocap/pose_ned`` and ``/mocap/pose_enu``: foxglove.PoseInFrame, every recorded pose
  (``frame_id`` ``ned`` with body FRD, ``enu`` with body FLU); ``/tf``: foxglove.FrameTransform
  ``enu -> ned`` once and ``ned -> body`` at every pose;
- ``/setpoint/position`` (foxglove.Point3InFrame, NED [m]) and ``/setpoint/velocity``
  (kilc.Vector3Stamped JSON, NED [m/s], only where velocity was sent);
- ``/trial/desired`` and ``/trial/input``: foxglove.SceneUpdate at each trial's start, a line
  strip (entity ``desired`` / ``input``, metadata ``j``) through the desired path ``y_desired``
  and the input ``U_j`` per ILC sample (NED [m]; the axes the campaign does not learn are those
  of the setpoints sent);
- ``/trial/boundary``: foxglove.SceneUpdate, a text (entity ``trial/j``) at the trial's first
  pose at the start and end of each trial, ``"trial j start"`` / ``"trial j end: <status>"``;
- ``/trial/phase`` (kilc.Phase JSON: phase, j, message) at every phase event, ``/trial/e_pos``
  (kilc.TrialResult JSON: j, e_pos, ratio, status) at each trial's end;
- ``/rosout``: foxglove.Log, the session's events (``name`` the event kind, ``message`` its
  message).

PX4's estimate (``/px4/pose_ned``, ``/px4/gaps``) is live only: the session does not record it.

Times: every message is logged and stamped at its GCS time shifted to wall-clock time with the
offset ``wall - t`` of the session's events (so the plots show the flight's date); without
events the GCS monotonic time is used as is.

The output is never inside the session folder and never replaces an existing file unless
``--force`` is given (`gcs.session.outputs`); it is written to a temporary file renamed over
``OUT.mcap`` once complete, so a session that cannot be read leaves nothing behind.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from gcs.live.topics import Topics, to_ns

AXES = "ned"
ILC_KEYS = (("t_y", "y_desired"), ("t_u", "U"))


class ExportError(RuntimeError):
    """The session cannot be exported (message names what is wrong)."""


def _number(x: Any) -> bool:
    return isinstance(x, float | int) and not isinstance(x, bool) and bool(np.isfinite(x))


def clock_offset(events: list[dict]) -> float:
    """Median ``wall - t`` [s] of the events (0 when none carries both as numbers)."""
    d = [e["wall"] - e["t"] for e in events if _number(e.get("t")) and _number(e.get("wall"))]
    return float(np.median(d)) if d else 0.0


def _full(values: np.ndarray, axes: str, t: np.ndarray, sp: dict[str, np.ndarray]) -> np.ndarray:
    """(N, len(axes)) values on ``axes`` at times ``t`` (N,) [s] -> (N, 3) NED: the other axes
    from the setpoints sent (``sp``: t (M,), pos (M, 3)), NaN without any."""
    out = np.full((len(values), 3), np.nan)
    st, sp_pos = sp.get("t", np.zeros(0)), sp.get("pos", np.zeros((0, 3)))
    for k in range(3):
        if AXES[k] in axes:
            out[:, k] = values[:, axes.index(AXES[k])]
        elif len(st):
            out[:, k] = np.interp(t, st, sp_pos[:, k])
    return out


def export_session(
    session_dir: str | Path, out_path: str | Path, force: bool = False
) -> dict[str, int]:
    """Write the MCAP file of a session; returns the message count per topic. ExportError
    naming the path when ``out_path`` is inside the session folder or exists (unless
    ``force``), or naming the file and field of the session that cannot be read."""
    from gcs.session import SessionError
    from gcs.session.outputs import check_output_file

    try:
        out_path = check_output_file(Path(out_path), Path(session_dir), "--mcap", force)
        return _export(Path(session_dir), out_path)
    except SessionError as exc:
        raise ExportError(str(exc)) from None


def _export(session_dir: Path, out_path: Path) -> dict[str, int]:
    """Write the MCAP file of the session ``session_dir`` to ``out_path`` (checked)."""
    import foxglove

    from gcs.session import Session
    from gcs.session.outputs import replacing

    s = Session.open(session_dir)
    events = s.events()
    offset = clock_offset(events)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(out_path) as f:
        ctx = foxglove.Context()
        writer = foxglove.open_mcap(f, context=ctx)
        o = Topics(ctx)
        try:
            _write(s, o, events, offset)
        finally:
            writer.close()
    return o.counts


def _write(s, o: Topics, events: list[dict], offset: float) -> None:
    """Log the session ``s`` (a `gcs.session.Session`) on ``o``."""
    first_t = None
    for info in s.completed_trials():
        j = int(info["j"])
        meta = s.trial_info(j)
        mocap = s.load_arrays(j, "mocap")
        ilc = s.load_arrays(j, "ilc", required=True)
        sp = s.load_arrays(j, "setpoints")
        t_first = mocap["t"][0] if len(mocap.get("t", ())) else 0.0
        t0 = (meta.get("meta") or {}).get("t0")
        t0 = float(t_first if t0 is None else t0)
        if first_t is None:
            first_t = min(t0, t_first)
            o.world(to_ns(first_t, offset))
        for t, p, q in zip(mocap.get("t", ()), mocap.get("pos", ()), mocap.get("q", ()),
                           strict=True):  # fmt: skip
            o.mocap(to_ns(t, offset), p, q)
        for t, p, v in zip(sp.get("t", ()), sp.get("pos", ()), sp.get("vel", ()), strict=True):
            o.setpoint(to_ns(t, offset), p, v)
        axes = "".join(meta.get("axes") or AXES[: ilc["U"].shape[1]])
        full = {}
        for tk, yk in ILC_KEYS:
            if yk not in ilc:
                continue
            if ilc[yk].shape[1] != len(axes):
                raise ExportError(
                    f"{s.trial_dir(j) / 'trial.json'}: axes: {len(axes)} names for the "
                    f"{ilc[yk].shape[1]} columns of ilc.npz {yk}"
                )
            full[yk] = _full(ilc[yk], axes, t0 + ilc[tk], sp)
        n0 = to_ns(t0, offset)
        if "U" in full:
            desired = full.get("y_desired", np.zeros((0, 3)))
            o.paths(n0, j, desired, full["U"])
        first = mocap["pos"][0] if len(mocap.get("pos", ())) else np.zeros(3)
        t_end = mocap["t"][-1] if len(mocap.get("t", ())) else t0
        o.boundary(n0, j, first, f"trial {j} start")
        n_end = to_ns(t_end, offset)
        o.boundary(n_end, j, first, f"trial {j} end: {info['status']}")
        o.result(n_end, j, info.get("e_pos"), info.get("ratio"), str(info["status"]))
    for e in events:
        if not _number(e.get("t")):
            continue
        n = to_ns(e["t"], offset)
        kind, message = str(e.get("kind", "")), str(e.get("message", ""))
        if kind == "phase":
            data = e.get("data") if isinstance(e.get("data"), dict) else {}
            j = e.get("j")
            o.phase(n, str(data.get("phase", "")), j if isinstance(j, int) else None, message)
        o.event(n, str(e.get("level", "info")), kind, message)


def add_export_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``gcs export`` to ``gcs``'s subparsers."""
    p = subparsers.add_parser(
        "export", help="export a session (MCAP for Foxglove)",
        description=__doc__.split("\n\n")[0],
    )  # fmt: skip
    p.add_argument("session", type=Path, help="session folder written by gcs fly")
    p.add_argument(
        "--mcap", type=Path, required=True, metavar="OUT.mcap",
        help="MCAP file (outside the session folder)",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="overwrite OUT.mcap if it exists")
    return p


def run_export(args: argparse.Namespace) -> int:
    """Run ``gcs export``; returns the exit code (2: bad input, nothing written)."""
    try:
        counts = export_session(args.session, args.mcap, force=args.force)
    except (ExportError, OSError) as exc:
        print(f"gcs export: error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.mcap}: " + json.dumps(counts))
    return 0

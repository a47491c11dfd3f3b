"""``gcs export SESSION --mcap OUT.mcap``: one MCAP file of a session for Foxglove and
PlotJuggler, ROS 2 messages in CDR (``ros2msg`` schemas, encoded with rosbags' type store):

- ``/mocap/pose_ned`` and ``/mocap/pose_enu``: geometry_msgs/msg/PoseStamped, every recorded
  pose (``frame_id`` ``ned`` with body FRD, ``enu`` with body FLU);
- ``/setpoint/position`` (geometry_msgs/msg/PointStamped, NED [m]) and ``/setpoint/velocity``
  (geometry_msgs/msg/Vector3Stamped, NED [m/s], only where velocity was sent);
- ``/trial/desired`` and ``/trial/input``: geometry_msgs/msg/PointStamped per ILC sample of
  each trial, the desired path ``y_desired`` at ``t0 + t_y`` and the input ``U_j`` at
  ``t0 + t_u`` (NED [m]; axes the campaign does not learn are NaN);
- ``/trial/boundary``: visualization_msgs/msg/Marker (TEXT at the trial's first pose, ``ns``
  ``trial``, ``id`` j) at the start and end of each trial, ``text`` ``"trial j start"`` / ``"trial
  j end: <status>"``;
- ``/rosout``: rcl_interfaces/msg/Log, the session's events (level info 20, warning 30,
  error 40; ``name`` the event kind, ``msg`` its message).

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
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np

from gcs.mocap.formats import enu_to_ned, typestore

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

SCHEMAS = {
    "pose": "geometry_msgs/msg/PoseStamped",
    "point": "geometry_msgs/msg/PointStamped",
    "vector": "geometry_msgs/msg/Vector3Stamped",
    "marker": "visualization_msgs/msg/Marker",
    "log": "rcl_interfaces/msg/Log",
}
LEVELS = {"debug": 10, "info": 20, "warning": 30, "error": 40, "fatal": 50}
AXES = "ned"
ILC_TOPICS = (("/trial/desired", "t_y", "y_desired"), ("/trial/input", "t_u", "U"))


class ExportError(RuntimeError):
    """The session cannot be exported (message names what is wrong)."""


def _number(x: Any) -> bool:
    return isinstance(x, float | int) and not isinstance(x, bool) and bool(np.isfinite(x))


def clock_offset(events: list[dict]) -> float:
    """Median ``wall - t`` [s] of the events (0 when none carries both as numbers)."""
    d = [e["wall"] - e["t"] for e in events if _number(e.get("t")) and _number(e.get("wall"))]
    return float(np.median(d)) if d else 0.0


class _Out:
    """An MCAP writer with one channel per topic, ROS 2 CDR messages from rosbags."""

    def __init__(self, f: BinaryIO) -> None:
        from mcap.writer import Writer

        self.ts = typestore()
        self.w = Writer(f)
        self.w.start(profile="ros2", library="kilc-gcs")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def channel(self, topic: str, msgtype: str) -> int:
        """The channel id of ``topic`` (registered, with its schema, on first use)."""
        if topic not in self.channels:
            if msgtype not in self.schemas:
                text, _ = self.ts.generate_msgdef(msgtype, ros_version=2)
                self.schemas[msgtype] = self.w.register_schema(msgtype, "ros2msg", text.encode())
            self.channels[topic] = self.w.register_channel(topic, "cdr", self.schemas[msgtype])
        return self.channels[topic]

    def write(self, topic: str, msgtype: str, msg: Any, t_ns: int) -> None:
        """Log ``msg`` (a rosbags message of ``msgtype``) on ``topic`` at ``t_ns`` [ns]."""
        data = bytes(self.ts.serialize_cdr(msg, msgtype))
        self.w.add_message(self.channel(topic, msgtype), log_time=t_ns, data=data,
                           publish_time=t_ns)  # fmt: skip
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def finish(self) -> None:
        self.w.finish()


def _header(ts: Typestore, t_ns: int, frame: str) -> Any:
    """std_msgs/msg/Header stamped ``t_ns`` [ns] in ``frame``."""
    T = ts.types
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9),
        frame_id=frame,
    )


def _point(ts: Typestore, xyz: Sequence[float] | np.ndarray) -> Any:
    """geometry_msgs/msg/Point of ``xyz`` (3,) [m]."""
    return ts.types["geometry_msgs/msg/Point"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _pose_stamped(
    ts: Typestore,
    t_ns: int,
    frame: str,
    pos: Sequence[float] | np.ndarray,
    q: Sequence[float] | np.ndarray,
) -> Any:
    """PoseStamped at ``t_ns`` [ns]: ``pos`` (3,) [m] and ``q`` (4,) w x y z in ``frame``."""
    T = ts.types
    quat = T["geometry_msgs/msg/Quaternion"](x=float(q[1]), y=float(q[2]), z=float(q[3]),
                                            w=float(q[0]))  # fmt: skip
    pose = T["geometry_msgs/msg/Pose"](position=_point(ts, pos), orientation=quat)
    return T[SCHEMAS["pose"]](header=_header(ts, t_ns, frame), pose=pose)


def _ns(t: float, offset: float) -> int:
    """``t + offset`` [s] in integer ns, each term rounded alone (keeps ns resolution)."""
    return max(0, round(float(t) * 1e9) + round(offset * 1e9))


def _full(values: np.ndarray, axes: str) -> np.ndarray:
    """(N, len(axes)) values on ``axes`` -> (N, 3) NED with NaN on the other axes."""
    out = np.full((len(values), 3), np.nan)
    for i, a in enumerate(axes):
        out[:, AXES.index(a)] = values[:, i]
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
    from gcs.session import Session
    from gcs.session.outputs import replacing

    s = Session.open(session_dir)
    events = s.events()
    offset = clock_offset(events)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(out_path) as f:
        o = _Out(f)
        ts = o.ts
        T = ts.types
        for info in s.completed_trials():
            j = int(info["j"])
            meta = s.trial_info(j)
            mocap = s.load_arrays(j, "mocap")
            for t, p, q in zip(mocap.get("t", ()), mocap.get("pos", ()), mocap.get("q", ()),
                               strict=True):  # fmt: skip
                n = _ns(t, offset)
                o.write("/mocap/pose_ned", SCHEMAS["pose"], _pose_stamped(ts, n, "ned", p, q), n)
                pe, qe = enu_to_ned(p, q)  # the same map takes NED/FRD back to ENU/FLU
                o.write("/mocap/pose_enu", SCHEMAS["pose"], _pose_stamped(ts, n, "enu", pe, qe), n)
            sp = s.load_arrays(j, "setpoints")
            for t, p, v in zip(sp.get("t", ()), sp.get("pos", ()), sp.get("vel", ()), strict=True):
                n = _ns(t, offset)
                msg = T[SCHEMAS["point"]](header=_header(ts, n, "ned"), point=_point(ts, p))
                o.write("/setpoint/position", SCHEMAS["point"], msg, n)
                if np.all(np.isfinite(v)):
                    vec = T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]),
                                                        z=float(v[2]))  # fmt: skip
                    msg = T[SCHEMAS["vector"]](header=_header(ts, n, "ned"), vector=vec)
                    o.write("/setpoint/velocity", SCHEMAS["vector"], msg, n)
            ilc = s.load_arrays(j, "ilc", required=True)
            t_first = mocap["t"][0] if len(mocap.get("t", ())) else 0.0
            t0 = (meta.get("meta") or {}).get("t0")
            t0 = float(t_first if t0 is None else t0)
            axes = "".join(meta.get("axes") or AXES[: ilc["U"].shape[1]])
            for topic, tk, yk in ILC_TOPICS:
                if yk not in ilc:
                    continue
                if ilc[yk].shape[1] != len(axes):
                    raise ExportError(
                        f"{s.trial_dir(j) / 'trial.json'}: axes: {len(axes)} names for the "
                        f"{ilc[yk].shape[1]} columns of ilc.npz {yk}"
                    )
                for t, p in zip(ilc[tk], _full(ilc[yk], axes), strict=True):
                    n = _ns(t0 + t, offset)
                    msg = T[SCHEMAS["point"]](header=_header(ts, n, "ned"), point=_point(ts, p))
                    o.write(topic, SCHEMAS["point"], msg, n)
            first = mocap["pos"][0] if len(mocap.get("pos", ())) else np.zeros(3)
            t_end = mocap["t"][-1] if len(mocap.get("t", ())) else t0
            for t, text in ((t0, f"trial {j} start"), (t_end, f"trial {j} end: {info['status']}")):
                n = _ns(t, offset)
                o.write("/trial/boundary", SCHEMAS["marker"], _marker(ts, n, j, first, text), n)
        for e in events:
            if not _number(e.get("t")):
                continue
            n = _ns(e["t"], offset)
            msg = T[SCHEMAS["log"]](
                stamp=T["builtin_interfaces/msg/Time"](sec=n // 10**9, nanosec=n % 10**9),
                level=LEVELS.get(str(e.get("level", "info")), 20), name=str(e.get("kind", "")),
                msg=str(e.get("message", "")), file="", function="", line=0,
            )  # fmt: skip
            o.write("/rosout", SCHEMAS["log"], msg, n)
        o.finish()
    return o.counts


def _marker(ts: Typestore, t_ns: int, j: int, pos: Sequence[float] | np.ndarray, text: str) -> Any:
    """A TEXT marker ``text`` at ``pos`` (3,) NED [m], ``ns`` "trial", ``id`` ``j``."""
    T = ts.types
    M = T[SCHEMAS["marker"]]
    pose = T["geometry_msgs/msg/Pose"](
        position=_point(ts, pos),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    return M(
        header=_header(ts, t_ns, "ned"), ns="trial", id=j, type=M.TEXT_VIEW_FACING,
        action=M.ADD, pose=pose, scale=T["geometry_msgs/msg/Vector3"](x=0.1, y=0.1, z=0.1),
        color=T["std_msgs/msg/ColorRGBA"](r=1.0, g=1.0, b=1.0, a=1.0),
        lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False,
        points=[], colors=[], texture_resource="",
        texture=T["sensor_msgs/msg/CompressedImage"](
            header=_header(ts, t_ns, ""), format="", data=np.zeros(0, np.uint8)
        ),
        uv_coordinates=[], text=text, mesh_resource="",
        mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False,
    )  # fmt: skip


def add_export_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``gcs export`` to ``gcs``'s subparsers."""
    p = subparsers.add_parser(
        "export", help="export a session (MCAP for Foxglove / PlotJuggler)",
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

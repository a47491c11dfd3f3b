"""The one place a flight becomes Foxglove messages: the topic names, their schemas and the
messages, used by the live server (`gcs.live.server`, ``gcs fly --foxglove``) and by the MCAP
export (`gcs.report.export_mcap`, ``gcs export --mcap``), so a recording and a live view
show the same topics with the same schemas.

Frames: ``enu`` the mocap world (x east, y north, z up), ``ned`` the GCS's world (x north,
y east, z down), ``body`` the vehicle (FRD) as mocap sees it. ``/tf`` carries
``enu -> ned`` (a fixed rotation) and ``ned -> body`` (every mocap pose).

Times: every message is stamped and logged at the same wall-clock time [ns] (`to_ns`).
Foxglove's own schemas (protobuf, the SDK's `foxglove.messages`) where one fits; small JSON
schemas (``kilc.*``) for the numbers Foxglove has no schema for.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import foxglove
import numpy as np
from foxglove import channels as fc
from foxglove import messages as fm

from gcs.mocap.formats import enu_to_ned

__all__ = ["LEVELS", "TOPICS", "Topics", "to_ns"]

_HALF = math.sqrt(0.5)
ENU_FROM_NED = (0.0, _HALF, _HALF, 0.0)
"""w x y z of the rotation taking NED coordinates to ENU (pi about (1, 1, 0)/sqrt 2)."""


def _json_schema(title: str, props: dict[str, str]) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": {k: {"type": v} for k, v in props.items()},
    }


_STAMPED_VECTOR = _json_schema(
    "kilc.Vector3Stamped", {"frame_id": "string", "x": "number", "y": "number", "z": "number"}
)
_GAPS = _json_schema("kilc.EstimateGaps", {"position_m": "number", "attitude_deg": "number"})
_PHASE = _json_schema("kilc.Phase", {"phase": "string", "j": "integer", "message": "string"})
_RESULT = _json_schema(
    "kilc.TrialResult",
    {"j": "integer", "e_pos": "number", "ratio": "number", "status": "string"},
)

TOPICS: dict[str, tuple[str, Any]] = {
    "/mocap/pose_ned": ("foxglove.PoseInFrame", fc.PoseInFrameChannel),
    "/mocap/pose_enu": ("foxglove.PoseInFrame", fc.PoseInFrameChannel),
    "/px4/pose_ned": ("foxglove.PoseInFrame", fc.PoseInFrameChannel),
    "/px4/gaps": ("kilc.EstimateGaps", _GAPS),
    "/tf": ("foxglove.FrameTransform", fc.FrameTransformChannel),
    "/setpoint/position": ("foxglove.Point3InFrame", fc.Point3InFrameChannel),
    "/setpoint/velocity": ("kilc.Vector3Stamped", _STAMPED_VECTOR),
    "/trial/desired": ("foxglove.SceneUpdate", fc.SceneUpdateChannel),
    "/trial/input": ("foxglove.SceneUpdate", fc.SceneUpdateChannel),
    "/trial/boundary": ("foxglove.SceneUpdate", fc.SceneUpdateChannel),
    "/trial/phase": ("kilc.Phase", _PHASE),
    "/trial/e_pos": ("kilc.TrialResult", _RESULT),
    "/rosout": ("foxglove.Log", fc.LogChannel),
}
"""topic -> (schema name, the SDK's typed channel class or a JSON schema)."""
LIVE_ONLY = ("/px4/pose_ned", "/px4/gaps")
"""Topics the session does not record (PX4's estimate is in PX4's own log, not the session)."""
LEVELS = {"debug": fm.LogLevel.Debug, "info": fm.LogLevel.Info,
          "warning": fm.LogLevel.Warning, "error": fm.LogLevel.Error}  # fmt: skip
COLORS = {"desired": (0.2, 0.8, 0.2), "input": (1.0, 0.6, 0.1)}


def to_ns(t: float, offset: float) -> int:
    """``t + offset`` [s] in integer ns, each term rounded alone (keeps ns resolution)."""
    return max(0, round(float(t) * 1e9) + round(float(offset) * 1e9))


def stamp(t_ns: int) -> foxglove.messages.Timestamp:
    return fm.Timestamp(t_ns // 10**9, t_ns % 10**9)


def _vec(v: Sequence[float]) -> fm.Vector3:
    return fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quat(q: Sequence[float]) -> fm.Quaternion:
    """``q`` (4,) w x y z as Foxglove's x y z w."""
    return fm.Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0]))


def pose(t_ns: int, frame: str, pos: Sequence[float], q: Sequence[float]) -> fm.PoseInFrame:
    """PoseInFrame at ``t_ns`` [ns]: ``pos`` (3,) [m], ``q`` (4,) w x y z in ``frame``."""
    return fm.PoseInFrame(
        timestamp=stamp(t_ns), frame_id=frame,
        pose=fm.Pose(position=_vec(pos), orientation=_quat(q)),
    )  # fmt: skip


def enu_pose(t_ns: int, pos: Sequence[float], q: Sequence[float]) -> fm.PoseInFrame:
    """A NED pose ``pos`` (3,) [m], ``q`` (4,) w x y z NED <- FRD as an ENU/FLU PoseInFrame
    (`gcs.mocap.formats.enu_to_ned` is its own inverse)."""
    pe, qe = enu_to_ned(np.asarray(pos, float), np.asarray(q, float))
    return pose(t_ns, "enu", pe, qe)


def transform(t_ns: int, parent: str, child: str, pos: Sequence[float],
              q: Sequence[float]) -> fm.FrameTransform:  # fmt: skip
    """``child`` at ``pos`` (3,) [m] turned by ``q`` (4,) w x y z (parent <- child) in
    ``parent``."""
    return fm.FrameTransform(
        timestamp=stamp(t_ns), parent_frame_id=parent, child_frame_id=child,
        translation=_vec(pos), rotation=_quat(q),
    )  # fmt: skip


def world_transform(t_ns: int) -> fm.FrameTransform:
    """``enu -> ned``: the mocap world and the GCS's world share their origin."""
    return transform(t_ns, "enu", "ned", (0.0, 0.0, 0.0), ENU_FROM_NED)


def line_strip(t_ns: int, entity: str, points: np.ndarray, color: Sequence[float],
               meta: dict[str, Any] | None = None) -> fm.SceneUpdate:  # fmt: skip
    """A SceneUpdate of one entity ``entity`` in ``ned``: a line strip through ``points``
    (N, 3) NED [m] (rows with a NaN left out), ``color`` r g b in [0, 1], ``meta`` as the
    entity's metadata (strings)."""
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    line = fm.LinePrimitive(
        type=fm.LinePrimitiveLineType.LineStrip, thickness=0.02, scale_invariant=False,
        points=[fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in pts],
        color=fm.Color(r=color[0], g=color[1], b=color[2], a=1.0),
        pose=fm.Pose(position=fm.Vector3(), orientation=fm.Quaternion(w=1.0)),
    )  # fmt: skip
    return fm.SceneUpdate(entities=[fm.SceneEntity(
        timestamp=stamp(t_ns), frame_id="ned", id=entity, lines=[line],
        metadata=[fm.KeyValuePair(key=k, value=str(v)) for k, v in (meta or {}).items()],
    )])  # fmt: skip


def text(t_ns: int, entity: str, pos: Sequence[float], words: str) -> fm.SceneUpdate:
    """A SceneUpdate of one entity ``entity`` in ``ned``: the billboard text ``words`` at
    ``pos`` (3,) NED [m]."""
    label = fm.TextPrimitive(
        pose=fm.Pose(position=_vec(pos), orientation=fm.Quaternion(w=1.0)), billboard=True,
        font_size=14.0, scale_invariant=True, color=fm.Color(r=1.0, g=1.0, b=1.0, a=1.0),
        text=words,
    )  # fmt: skip
    return fm.SceneUpdate(entities=[fm.SceneEntity(
        timestamp=stamp(t_ns), frame_id="ned", id=entity, texts=[label],
    )])  # fmt: skip


def log(t_ns: int, level: str, kind: str, message: str) -> fm.Log:
    """A Log of a GCS event: ``level`` info | warning | error, ``kind`` as its name."""
    return fm.Log(
        timestamp=stamp(t_ns), level=LEVELS.get(level, fm.LogLevel.Info), message=message,
        name=kind,
    )  # fmt: skip


def _num(x: Any) -> float | None:
    """A finite number as float, else None (JSON has no NaN)."""
    return float(x) if isinstance(x, int | float) and math.isfinite(x) else None


class Topics:
    """The channels of `TOPICS` on one ``foxglove.Context`` (created on first use; `open_all`
    advertises them all at once, for a live server) and what to log on them. ``counts``:
    messages logged per topic."""

    def __init__(self, context: foxglove.Context) -> None:
        self.context = context
        self.channels: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def open_all(self) -> None:
        for topic in TOPICS:
            self._channel(topic)

    def _channel(self, topic: str) -> Any:
        ch = self.channels.get(topic)
        if ch is None:
            kind = TOPICS[topic][1]
            if isinstance(kind, dict):
                ch = foxglove.Channel(topic, schema=kind, context=self.context)
            else:
                ch = kind(topic, context=self.context)
            self.channels[topic] = ch
        return ch

    def put(self, topic: str, msg: Any, t_ns: int) -> None:
        """Log ``msg`` (a `foxglove.messages` message, or a dict on a JSON topic) at ``t_ns``."""
        self._channel(topic).log(msg, log_time=t_ns)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def watched(self) -> bool:
        """Whether a sink (a viewer, a file) subscribes to any of the channels."""
        return any(ch.has_sinks() for ch in self.channels.values())

    def close(self) -> None:
        for ch in self.channels.values():
            ch.close()

    # ---------------------------------------------------------------- what a flight logs
    def mocap(self, t_ns: int, pos: Sequence[float], q: Sequence[float]) -> None:
        """A mocap pose: ``pos`` (3,) NED [m], ``q`` (4,) w x y z NED <- FRD, on
        ``/mocap/pose_ned``, ``/mocap/pose_enu`` and ``/tf`` (``ned -> body``)."""
        self.put("/mocap/pose_ned", pose(t_ns, "ned", pos, q), t_ns)
        self.put("/mocap/pose_enu", enu_pose(t_ns, pos, q), t_ns)
        self.put("/tf", transform(t_ns, "ned", "body", pos, q), t_ns)

    def world(self, t_ns: int) -> None:
        self.put("/tf", world_transform(t_ns), t_ns)

    def estimate(self, t_ns: int, pos: Sequence[float], q: Sequence[float],
                 gap_m: float, gap_deg: float) -> None:  # fmt: skip
        """PX4's estimate (NED [m], w x y z NED <- FRD) and its gaps to mocap [m], [deg]."""
        if np.all(np.isfinite(pos)) and np.all(np.isfinite(q)):
            self.put("/px4/pose_ned", pose(t_ns, "ned", pos, q), t_ns)
        self.put("/px4/gaps", {"position_m": _num(gap_m), "attitude_deg": _num(gap_deg)}, t_ns)

    def setpoint(self, t_ns: int, pos: Sequence[float], vel: Sequence[float] | None) -> None:
        """A setpoint sent: ``pos`` (3,) NED [m]; ``vel`` (3,) NED [m/s] when one was sent."""
        p = fm.Point3(x=float(pos[0]), y=float(pos[1]), z=float(pos[2]))
        msg = fm.Point3InFrame(timestamp=stamp(t_ns), frame_id="ned", point=p)
        self.put("/setpoint/position", msg, t_ns)
        if vel is not None and np.all(np.isfinite(vel)):
            v = {"frame_id": "ned", "x": float(vel[0]), "y": float(vel[1]), "z": float(vel[2])}
            self.put("/setpoint/velocity", v, t_ns)

    def paths(self, t_ns: int, j: int, desired: np.ndarray, U_full: np.ndarray) -> None:
        """Trial ``j``'s desired path and input U_j as line strips, (N, 3) NED [m] each."""
        meta = {"j": j}
        self.put("/trial/desired", line_strip(t_ns, "desired", desired, COLORS["desired"], meta),
                 t_ns)  # fmt: skip
        self.put("/trial/input", line_strip(t_ns, "input", U_full, COLORS["input"], meta), t_ns)

    def boundary(self, t_ns: int, j: int, pos: Sequence[float], words: str) -> None:
        self.put("/trial/boundary", text(t_ns, f"trial/{j}", pos, words), t_ns)

    def phase(self, t_ns: int, phase: str, j: int | None, message: str = "") -> None:
        self.put("/trial/phase", {"phase": phase, "j": j, "message": message}, t_ns)

    def result(self, t_ns: int, j: int, e_pos: Any, ratio: Any, status: str) -> None:
        row = {"j": int(j), "e_pos": _num(e_pos), "ratio": _num(ratio), "status": status}
        self.put("/trial/e_pos", row, t_ns)

    def event(self, t_ns: int, level: str, kind: str, message: str) -> None:
        self.put("/rosout", log(t_ns, level, kind, message), t_ns)

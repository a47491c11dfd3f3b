"""The Foxglove messages of `gcs.live.topics`, decoded with their own schemas (`protowire`):
poses in NED and ENU, the frame transforms, line strips; and one MCAP written through
`Topics` reads back with the same values (milliseconds, no process)."""

from __future__ import annotations

import json
import math

import foxglove
import numpy as np
from foxglove import messages as fm

from gcs.live import topics as T
from tests.gcs.live.protowire import Schemas, stamp_ns


def _dec(msg) -> dict:
    schema = type(msg).get_schema()
    return Schemas(schema.data).decode(schema.name, msg.encode())


def _rotate(q, v) -> np.ndarray:
    """v (3,) rotated by q (w, x, y, z)."""
    w, x, y, z = q
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip
    return R @ np.asarray(v, float)


def test_a_ned_pose_and_its_enu_twin() -> None:
    yaw = math.radians(30.0)  # heading 30 deg east of north, level
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    t_ns = 1_700_000_000_123_456_789
    ned = _dec(T.pose(t_ns, "ned", (1.0, 2.0, -1.5), q))
    assert stamp_ns(ned["timestamp"]) == t_ns and ned["frame_id"] == "ned"
    assert [ned["pose"]["position"][k] for k in "xyz"] == [1.0, 2.0, -1.5]
    o = ned["pose"]["orientation"]
    assert [o["w"], o["x"], o["y"], o["z"]] == list(q)
    enu = _dec(T.enu_pose(t_ns, (1.0, 2.0, -1.5), q))
    assert enu["frame_id"] == "enu"
    assert [enu["pose"]["position"][k] for k in "xyz"] == [2.0, 1.0, 1.5]  # east, north, up
    o = enu["pose"]["orientation"]
    fwd = _rotate((o["w"], o["x"], o["y"], o["z"]), (1.0, 0.0, 0.0))  # body forward in ENU
    np.testing.assert_allclose(fwd, [math.sin(yaw), math.cos(yaw), 0.0], atol=1e-12)


def test_the_world_transform_takes_ned_to_enu() -> None:
    tf = _dec(T.world_transform(5))
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("enu", "ned")
    r = tf["rotation"]
    q = (r["w"], r["x"], r["y"], r["z"])
    np.testing.assert_allclose(_rotate(q, (1.0, 0.0, 0.0)), [0, 1, 0], atol=1e-12)  # north
    np.testing.assert_allclose(_rotate(q, (0.0, 1.0, 0.0)), [1, 0, 0], atol=1e-12)  # east
    np.testing.assert_allclose(_rotate(q, (0.0, 0.0, 1.0)), [0, 0, -1], atol=1e-12)  # down
    body = _dec(T.transform(5, "ned", "body", (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0)))
    assert (body["parent_frame_id"], body["child_frame_id"]) == ("ned", "body")
    assert [body["translation"][k] for k in "xyz"] == [1.0, 2.0, 3.0]


def test_a_line_strip_keeps_its_points_and_leaves_out_nan_rows() -> None:
    pts = np.array([[0.0, 1.0, -1.0], [np.nan, 0.0, 0.0], [2.0, 3.0, -1.0]])
    up = _dec(T.line_strip(7, "input", pts, (1.0, 0.5, 0.0), {"j": 3}))
    (entity,) = up["entities"]
    assert entity["id"] == "input" and entity["frame_id"] == "ned"
    assert entity["metadata"] == [{"key": "j", "value": "3"}]
    (line,) = entity["lines"]
    assert line["type"] == fm.LinePrimitiveLineType.LineStrip.value
    got = [[p[k] for k in "xyz"] for p in line["points"]]
    assert got == [[0.0, 1.0, -1.0], [2.0, 3.0, -1.0]]
    assert line["color"] == {"r": 1.0, "g": 0.5, "b": 0.0, "a": 1.0}
    label = _dec(T.text(9, "trial/0", (1.0, 0.0, 0.0), "trial 0 start"))
    assert label["entities"][0]["texts"][0]["text"] == "trial 0 start"
    log = _dec(T.log(11, "warning", "mocap", "stale"))
    assert (log["level"], log["name"], log["message"]) == (3, "mocap", "stale")


def test_topics_write_an_mcap_with_the_schemas_of_the_table(tmp_path) -> None:
    from mcap.reader import make_reader

    path = tmp_path / "x.mcap"
    ctx = foxglove.Context()
    with open(path, "wb") as f:
        writer = foxglove.open_mcap(f, context=ctx)
        o = T.Topics(ctx)
        o.mocap(1000, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))
        o.setpoint(2000, (1.0, 2.0, 3.0), (0.5, np.nan, 0.0))  # a velocity not sent
        o.setpoint(3000, (1.0, 2.0, 3.0), (0.5, 0.0, 0.0))
        o.result(4000, 0, 0.1, math.nan, "ok")
        writer.close()
    assert o.counts == {
        "/mocap/pose_ned": 1, "/mocap/pose_enu": 1, "/tf": 1, "/setpoint/position": 2,
        "/setpoint/velocity": 1, "/trial/e_pos": 1,
    }  # fmt: skip
    with open(path, "rb") as f:
        msgs = list(make_reader(f).iter_messages())
    for schema, channel, _ in msgs:
        assert schema.name == T.TOPICS[channel.topic][0]
    vel = [m for _, c, m in msgs if c.topic == "/setpoint/velocity"]
    assert vel[0].log_time == 3000 and json.loads(vel[0].data)["x"] == 0.5
    row = json.loads(next(m for _, c, m in msgs if c.topic == "/trial/e_pos").data)
    assert row == {"j": 0, "e_pos": 0.1, "ratio": None, "status": "ok"}


def test_the_shipped_layout_is_built_from_the_topics() -> None:
    import re

    from gcs.live.layout import LAYOUT_PATH, build_layout

    text = LAYOUT_PATH.read_text()
    assert text == build_layout() + "\n", "regenerate: python -m gcs.live.layout"
    doc = json.loads(text)
    assert doc["version"] == 1
    named = set(re.findall(r'"(/[a-z0-9_/]+)', text))
    assert named and {n.split(".")[0] for n in named} <= set(T.TOPICS), named
    panels = set(re.findall(r'"panelType": ?"(\w+)"', text))
    assert panels == {"ThreeDee", "Plot", "Log", "StateTransitions"}, panels

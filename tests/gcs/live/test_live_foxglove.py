"""`gcs fly --sim --trials 2 --foxglove PORT` with a Foxglove WebSocket client connected (a
minimal one of its own, `wsclient`, decoding with the schemas the server advertises,
`protowire`): every advertised topic arrives, each mocap pose is the session's recorded pose
at the same time within 1 mm; then `gcs export --mcap` of that session has the same topics
with the same schemas (a recording looks like the live view)."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
from fly_helpers import gcs_cmd, only_session, set_args, short_overrides

from gcs.session import Session
from gcs.simproc import free_tcp_port
from tests.gcs.live import wsclient
from tests.gcs.live.mcapread import read_mcap
from tests.gcs.live.protowire import Schemas, stamp_ns

pytestmark = pytest.mark.integration

LIVE_ONLY = {"/px4/pose_ned", "/px4/gaps"}


def _decode(rx: wsclient.Received, topic: str) -> list[tuple[int, dict]]:
    name, enc, raw = rx.schema(topic)
    if enc == "protobuf":
        s = Schemas(raw)
        return [(t, s.decode(name, p)) for t, p in rx.messages.get(topic, [])]
    return [(t, json.loads(p)) for t, p in rx.messages.get(topic, [])]


async def _fly_watched(tmp_path, port: int) -> tuple[int, str, wsclient.Received]:
    over = short_overrides()
    args = ["fly", "--sim", "--trials", "2", "--out", str(tmp_path / "sessions"),
            "--foxglove", f"127.0.0.1:{port}", *set_args(over)]  # fmt: skip
    proc = await asyncio.create_subprocess_exec(
        *gcs_cmd(*args), stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
    )
    rx = wsclient.Received()
    try:
        http, ws = await wsclient.connect(f"ws://127.0.0.1:{port}", timeout_s=60.0)
    except Exception:
        proc.kill()
        _, err = await proc.communicate()
        raise AssertionError(f"no Foxglove server on {port}: {err.decode()[-2000:]}") from None
    try:
        reader = asyncio.create_task(wsclient.collect(ws, rx))
        out, err = await asyncio.wait_for(proc.communicate(), 200)
        await asyncio.wait_for(reader, 20)
    finally:
        if proc.returncode is None:
            proc.kill()
        await ws.close()
        await http.close()
    return proc.returncode, (out + err).decode(errors="replace"), rx


@pytest.mark.timeout(300)
async def test_a_foxglove_client_sees_every_topic_and_the_recorded_poses(tmp_path):
    port = free_tcp_port()
    rc, err, rx = await _fly_watched(tmp_path, port)
    assert rc == 0, err[-3000:]
    assert f"foxglove: ws://127.0.0.1:{port}" in err  # gcs fly's stdout says where
    topics = {c["topic"] for c in rx.channels.values()}
    assert {"/mocap/pose_ned", "/tf", "/trial/input", "/rosout", "/px4/gaps"} <= topics
    assert topics == set(rx.messages), topics - set(rx.messages)  # every topic arrived

    session = Session.open(only_session(tmp_path / "sessions"))
    events = session.events()
    offset = float(np.median([e["wall"] - e["t"] for e in events]))
    live = _decode(rx, "/mocap/pose_ned")
    t_live = np.array([t for t, _ in live], np.int64)
    p_live = np.array([[m["pose"]["position"][k] for k in "xyz"] for _, m in live])
    assert all(stamp_ns(m["timestamp"]) == t for t, m in live)
    for j in (0, 1):
        rec = session.load_arrays(j, "mocap")
        t_rec = np.round((rec["t"] + offset) * 1e9).astype(np.int64)
        k = np.clip(np.searchsorted(t_live, t_rec), 1, len(t_live) - 1)
        k = np.where(np.abs(t_live[k - 1] - t_rec) < np.abs(t_live[k] - t_rec), k - 1, k)
        assert np.abs(t_live[k] - t_rec).max() < 1e6, "a recorded pose was not streamed (1 ms)"
        assert np.abs(p_live[k] - rec["pos"]).max() < 1e-3
    inputs = _decode(rx, "/trial/input")
    strips = {int(m["entities"][0]["metadata"][0]["value"]) for _, m in inputs}
    assert strips == {0, 1}
    results = [m for _, m in _decode(rx, "/trial/e_pos")]
    assert [r["j"] for r in results] == [0, 1] and all(r["status"] == "ok" for r in results)
    logs = [m["message"] for _, m in _decode(rx, "/rosout")]
    assert "landed and disarmed" in logs
    gaps = [m["position_m"] for _, m in _decode(rx, "/px4/gaps") if m["position_m"] is not None]
    assert gaps and np.median(gaps) < 0.05

    out = tmp_path / "flight.mcap"
    proc = await asyncio.create_subprocess_exec(
        *gcs_cmd("export", str(session.path), "--mcap", str(out)),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    _, err = await proc.communicate()
    assert proc.returncode == 0, err.decode()
    kinds, recorded = read_mcap(out)
    live_kinds = {c["topic"]: (c["schemaName"], c["encoding"]) for c in rx.channels.values()}
    assert set(kinds) == set(live_kinds) - LIVE_ONLY
    assert all(kinds[t] == live_kinds[t] for t in kinds), (kinds, live_kinds)
    n0 = len(session.load_arrays(0, "mocap")["t"])
    first = recorded["/mocap/pose_ned"][n0][1]["pose"]["position"]
    want = session.load_arrays(1, "mocap")["pos"][0]
    np.testing.assert_allclose([first[k] for k in "xyz"], want, atol=1e-12)

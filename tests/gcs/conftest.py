"""Fixtures for the GCS flight tests (helpers in fly_helpers.py)."""

from __future__ import annotations

import json

import pytest


@pytest.fixture
def zenoh_put():
    """`put(endpoint, key, obj)`: publish a JSON command on a Zenoh key (client session)."""
    import zenoh

    sessions = {}

    def put(endpoint: str, key: str, obj: dict) -> None:
        if endpoint not in sessions:
            conf = zenoh.Config()
            conf.insert_json5("mode", '"client"')
            conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
            conf.insert_json5("scouting/multicast/enabled", "false")
            sessions[endpoint] = zenoh.open(conf)
        sessions[endpoint].put(key, json.dumps(obj))

    yield put
    for s in sessions.values():
        s.close()

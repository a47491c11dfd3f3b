"""An MCAP file read back for the tests with the mcap package alone: protobuf messages decoded
with the file's own schemas (`protowire`), JSON ones parsed."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tests.gcs.live.protowire import Schemas


def read_mcap(path: Path | str) -> tuple[dict[str, tuple[str, str]], dict[str, list]]:
    """(topic -> (schema name, message encoding), topic -> [(log time [ns], message dict)])."""
    from mcap.reader import make_reader

    kinds: dict[str, tuple[str, str]] = {}
    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    schemas: dict[int, Schemas] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            kinds[channel.topic] = (schema.name, channel.message_encoding)
            if channel.message_encoding == "protobuf":
                dec = schemas.setdefault(schema.id, Schemas(schema.data))
                doc = dec.decode(schema.name, message.data)
            else:
                doc = json.loads(message.data)
            out.setdefault(channel.topic, []).append((message.log_time, doc))
    return kinds, out

"""A minimal Foxglove WebSocket client for the tests (aiohttp; the Foxglove WebSocket protocol,
offered as ``foxglove.websocket.v1`` and as ``foxglove.sdk.v1``, the only name the Foxglove
SDK 0.30's server accepts): reads ``serverInfo`` and ``advertise``, subscribes to every
advertised channel and collects the binary message-data frames (opcode 1: subscription id
u32, log time u64 ns, payload), all little-endian."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
from dataclasses import dataclass, field
from typing import Any

import aiohttp

SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")


@dataclass
class Received:
    """What a client got: ``channels`` id -> the advertised channel (JSON), ``messages``
    topic -> [(log time [ns], payload)], ``server_info`` the serverInfo message."""

    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)

    def schema(self, topic: str) -> tuple[str, str, bytes]:
        """(schema name, schema encoding, schema bytes) of ``topic``'s channel."""
        ch = next(c for c in self.channels.values() if c["topic"] == topic)
        enc = ch.get("schemaEncoding", "")
        raw = base64.b64decode(ch["schema"]) if enc == "protobuf" else ch["schema"].encode()
        return ch["schemaName"], enc, raw


async def connect(url: str, timeout_s: float) -> tuple[aiohttp.ClientSession, Any]:
    """A session and an open WebSocket to ``url``, retried until ``timeout_s`` [s]."""
    http = aiohttp.ClientSession()
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        try:
            ws = await http.ws_connect(url, protocols=SUBPROTOCOLS, max_msg_size=0)
            return http, ws
        except (aiohttp.ClientError, OSError):
            if loop.time() > deadline:
                await http.close()
                raise
            await asyncio.sleep(0.2)


async def collect(ws, out: Received, read_delay_s: float = 0.0) -> None:
    """Subscribe to everything advertised and collect until the server closes; with
    ``read_delay_s`` sleep that long between reads (a slow viewer)."""
    subs: dict[int, str] = {}
    next_id = 1
    async for msg in ws:
        if msg.type == aiohttp.WSMsgType.TEXT:
            doc = json.loads(msg.data)
            if doc.get("op") == "serverInfo":
                out.server_info = doc
            elif doc.get("op") == "advertise":
                new = []
                for ch in doc["channels"]:
                    out.channels[int(ch["id"])] = ch
                    subs[next_id] = ch["topic"]
                    new.append({"id": next_id, "channelId": int(ch["id"])})
                    next_id += 1
                await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": new}))
        elif msg.type == aiohttp.WSMsgType.BINARY and msg.data[0] == 1:
            sub, t_ns = struct.unpack_from("<IQ", msg.data, 1)
            out.messages.setdefault(subs[sub], []).append((t_ns, bytes(msg.data[13:])))
        elif msg.type in (aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.ERROR):
            break
        if read_delay_s:
            await asyncio.sleep(read_delay_s)

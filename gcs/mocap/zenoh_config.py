"""The Zenoh session configuration of a mocap client: the user's `mocap.zenoh_config` file
(read bounded by `gcs.textfiles`: a regular UTF-8 file, named in every error, never echoed)
under the keys the GCS sets (mode, endpoints, scouting)."""

from __future__ import annotations

import json
from collections.abc import Sequence

import zenoh

from gcs.textfiles import read_text

__all__ = [
    "ZENOH_CONFIG_MAX_BYTES",
    "MocapError",
    "check_zenoh_config",
    "parse_zenoh_config",
    "read_zenoh_config",
    "zenoh_config",
]


class MocapError(RuntimeError):
    """The mocap client could not connect or did not receive data in time."""


ZENOH_CONFIG_MAX_BYTES = 1 << 20
"""Largest ``mocap.zenoh_config`` file read [bytes]."""
KEY = "mocap.zenoh_config"


def read_zenoh_config(path: str) -> str:
    """The text of a Zenoh JSON5 configuration file (at most ZENOH_CONFIG_MAX_BYTES); MocapError
    naming ``mocap.zenoh_config`` and the file, never echoing its content."""
    try:
        return read_text(path, KEY, ZENOH_CONFIG_MAX_BYTES)
    except ValueError as exc:
        raise MocapError(str(exc)) from None


def parse_zenoh_config(text: str) -> None:
    """ValueError unless ``text`` is a Zenoh JSON5 configuration (the message names the error's
    type only: Zenoh's own messages quote the text)."""
    try:
        zenoh.Config.from_json5(text)
    except Exception as exc:
        raise ValueError(f"not a valid Zenoh configuration: {type(exc).__name__}") from None


def check_zenoh_config(path: str) -> None:
    """ValueError starting ``mocap.zenoh_config:`` unless ``path`` names a readable Zenoh
    configuration (bounded, regular, UTF-8, valid JSON5 for Zenoh), checked before a flight
    creates anything; its content is never echoed."""
    read_text(path, KEY, ZENOH_CONFIG_MAX_BYTES, parse=parse_zenoh_config)


def zenoh_config(
    endpoints: Sequence[str], multicast: bool, listen: Sequence[str] = (), base: str = ""
):
    """A ``zenoh.Config``: client mode connecting to ``endpoints`` (peer mode when there are
    none), multicast scouting only when ``multicast`` is True, on top of ``base``, the JSON5
    text of a Zenoh configuration (TLS / mTLS, user-password authentication; the keys set here
    win over the same keys in it)."""
    if base:
        try:
            conf = zenoh.Config.from_json5(base)
        except Exception as exc:
            raise MocapError(
                f"{KEY}: not a valid Zenoh configuration: {type(exc).__name__}"
            ) from None
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client" if endpoints else "peer"))
    if endpoints:
        conf.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    return conf

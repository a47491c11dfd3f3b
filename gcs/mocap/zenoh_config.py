"""The Zenoh session configuration of a mocap client: the user's `mocap.zenoh_config` file
(bounded, UTF-8, named in every error, never echoed) under the keys the GCS sets (mode,
endpoints, scouting)."""

from __future__ import annotations

import json
from collections.abc import Sequence

import zenoh

__all__ = ["ZENOH_CONFIG_MAX_BYTES", "MocapError", "read_zenoh_config", "zenoh_config"]


class MocapError(RuntimeError):
    """The mocap client could not connect or did not receive data in time."""


ZENOH_CONFIG_MAX_BYTES = 1 << 20
"""Largest ``mocap.zenoh_config`` file read [bytes]."""


def read_zenoh_config(path: str) -> str:
    """The text of a Zenoh JSON5 configuration file (at most ZENOH_CONFIG_MAX_BYTES); MocapError
    naming ``mocap.zenoh_config`` and the file, never echoing its content."""
    try:
        with open(path, "rb") as f:
            data = f.read(ZENOH_CONFIG_MAX_BYTES + 1)
    except OSError as exc:
        raise MocapError(f"mocap.zenoh_config: cannot read {path!r}: {exc.strerror}") from None
    if len(data) > ZENOH_CONFIG_MAX_BYTES:
        raise MocapError(
            f"mocap.zenoh_config: {path!r} is larger than {ZENOH_CONFIG_MAX_BYTES} bytes"
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise MocapError(f"mocap.zenoh_config: {path!r} is not UTF-8 text") from None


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
                f"mocap.zenoh_config: not a valid Zenoh configuration: {type(exc).__name__}"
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

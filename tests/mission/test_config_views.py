"""The configuration of the operator's views beyond the terminal ([live], vehicle.forward)."""

from __future__ import annotations

import pytest

from mission.config import (
    ConfigError,
    config_to_toml,
    load_config,
    parse_bind,
    without_secrets,
)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("8765", ("127.0.0.1", 8765)),
        ("0.0.0.0:80", ("0.0.0.0", 80)),
        ("lab-pc:9000", ("lab-pc", 9000)),
    ],
)
def test_a_bind_address_defaults_to_this_computer(text, expected):
    assert parse_bind(text, "live.foxglove") == expected


@pytest.mark.parametrize("text", ["", "host:", "x:0", "x:65536", "[::1]:80", "a b:80", "8765x"])
def test_a_bad_bind_address_names_its_key(text):
    with pytest.raises(ConfigError, match=r"^live\.foxglove: "):
        parse_bind(text, "live.foxglove")


def test_serving_the_console_beyond_loopback_needs_a_token():
    with pytest.raises(ConfigError, match=r"live\.serve: .*needs a token"):
        load_config(overrides={"live": {"serve": "0.0.0.0:8000"}})
    assert load_config(overrides={"live": {"serve": "8000"}}).live.serve == "8000"
    cfg = load_config(overrides={"live": {"serve": "10.0.0.2:80", "serve_token": "t0ken"}})
    assert cfg.live.serve_token == "t0ken"


def test_the_session_copy_keeps_no_token_and_loads_again():
    cfg = load_config(overrides={"live": {"serve": "10.0.0.2:80", "serve_token": "t0ken"}})
    text = config_to_toml(without_secrets(cfg))
    assert "t0ken" not in text
    again = load_config(text)
    assert again.live.serve_token == "" and again.live.serve == ""
    assert again.vehicle == cfg.vehicle and again.trajectory == cfg.trajectory


@pytest.mark.parametrize(
    ("forward", "why"),
    [
        (["tcpout://10.0.0.1:5760"], r"vehicle\.forward\[0\]: expected udpout://"),
        (["udpout://127.0.0.1:14550", "udpout://:1"], r"vehicle\.forward\[1\]: "),
        (["udpout://127.0.0.1:99999"], r"vehicle\.forward\[0\]: .*PORT in \[1, 65535\]"),
    ],
)
def test_a_bad_forward_url_names_its_entry(forward, why):
    with pytest.raises(ConfigError, match=why):
        load_config(overrides={"vehicle": {"forward": forward}})


def test_stations_are_relayed_only_on_links_the_sender_lock_holds():
    with pytest.raises(ConfigError, match=r"^vehicle\.forward: .*tcpin://"):
        load_config(
            overrides={"vehicle": {"url": "tcpin://127.0.0.1:5760",
                                   "forward": ["udpout://127.0.0.1:14550"]}}
        )  # fmt: skip


def test_commands_from_other_stations_need_a_station():
    with pytest.raises(ConfigError, match=r"^vehicle\.forward_commands: "):
        load_config(overrides={"vehicle": {"forward_commands": True}})
    cfg = load_config(
        overrides={"vehicle": {"forward": ["udpout://127.0.0.1:14550"], "forward_commands": True}}
    )
    assert cfg.vehicle.forward == ("udpout://127.0.0.1:14550",)

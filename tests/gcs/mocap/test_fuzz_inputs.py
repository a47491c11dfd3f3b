"""Fuzzing what arrives from outside (hypothesis, derandomized: the same examples every run):
the configuration loader raises only ConfigError, the mocap decoders only DecodeError, and
MocapClient.ingest never raises and never lets an implausible pose through."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import struct

import numpy as np
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.mocap import formats
from gcs.mocap.checks import Limits
from gcs.mocap.client import MocapClient
from mission.config import TABLES, ConfigError, load_config

FUZZ = settings(
    derandomize=True, max_examples=150, deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)  # fmt: skip

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
)
toml_values = st.recursive(
    st.one_of(
        st.booleans(),
        st.integers(min_value=-(2**63), max_value=2**63 - 1),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=20),
    ),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=3)
    ),
    max_leaves=8,
)
KEYS = [f"{t}.{f.name}" for t, cls in TABLES.items() for f in dataclasses.fields(cls)]


def loads_or_config_error(text=None, overrides=None) -> None:
    with contextlib.suppress(ConfigError):
        load_config(text, overrides)


@FUZZ
@given(st.text(max_size=300))
def test_config_loader_on_arbitrary_text(text) -> None:
    loads_or_config_error(text)


@FUZZ
@given(
    st.dictionaries(
        st.sampled_from([*TABLES, "bogus"]),
        st.dictionaries(
            st.sampled_from([k.split(".")[1] for k in KEYS] + ["x"]), toml_values, max_size=4
        ),
        max_size=3,
    )
)
def test_config_loader_on_arbitrary_toml_documents(doc) -> None:
    try:
        text = tomli_w.dumps(doc)
    except (TypeError, ValueError):
        return  # not representable in TOML (e.g. a None); nothing to load
    loads_or_config_error(text)


@FUZZ
@given(st.dictionaries(st.sampled_from([*KEYS, "x.y", "nodot", "a.b.c"]), scalars, max_size=4))
def test_config_loader_on_arbitrary_overrides(overrides) -> None:
    loads_or_config_error(None, overrides)


@FUZZ
@given(
    st.sampled_from(formats.FORMATS),
    st.binary(max_size=200),
    st.one_of(st.none(), st.binary(max_size=40)),
)
def test_decoders_raise_only_decode_error(fmt, payload, attachment) -> None:
    key = "0/mocap/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_x"
    try:
        raw = formats.decode(fmt, key, payload, attachment)
    except formats.DecodeError:
        return
    assert all(math.isfinite(v) for v in (*raw.pos, *raw.q))


components = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([1e300, -1e300, 0.0])


@FUZZ
@given(
    st.lists(
        st.tuples(
            st.integers(min_value=-(2**63), max_value=2**63 - 1),  # t_ns
            st.tuples(components, components, components),
            st.tuples(components, components, components, components),
            st.floats(min_value=0.0, max_value=10.0),  # receive time step [s]
        ),
        min_size=1,
        max_size=20,
    )
)
def test_ingest_never_raises_and_passes_only_plausible_poses(samples) -> None:
    limits = Limits()
    mc = MocapClient(["tcp/127.0.0.1:1"], "k", "compact", "ned", limits=limits)
    t = 0.0
    for t_ns, pos, q, dt in samples:
        t += dt
        payload = struct.pack("<q7d", t_ns, *pos, *q)
        sample = mc.ingest("k", payload, None, t)
        if sample is not None:
            p = np.asarray(sample.pos)
            assert np.all(np.isfinite(p)) and np.all(np.isfinite(sample.q))
            assert np.all(p >= limits.bounds_min) and np.all(p <= limits.bounds_max)
    s = mc.stats
    assert s.received == s.decoded + s.bad + s.rejected + s.duplicate + s.late

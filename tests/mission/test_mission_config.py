"""Configuration: shipped defaults, layering, presets, validation messages, round trip."""

import dataclasses
import math

import pytest

from mission.config import (
    PRESET_KEYS,
    TABLES,
    Config,
    ConfigError,
    config_to_dict,
    config_to_toml,
    default_toml,
    load_config,
)
from mission.plan import build_grid

TABLE_3_1 = {
    "sigma": 0.1,
    "eta": 0.01,
    "p0": 100.0,
    "w_e": 1.0,
    "w_du": 0.6,
    "u_abs": 4.0,
    "du_dt": 25.0,
    "d2u_dt2": 20.0,
}


def test_shipped_defaults() -> None:
    cfg = load_config()
    assert isinstance(cfg, Config)
    assert cfg.vehicle.url == "udpin://127.0.0.1:14540"
    assert cfg.mocap.format == "ros2-posestamped" and cfg.mocap.frame == "enu"
    assert cfg.mocap.multicast is False
    tr = cfg.trajectory
    assert (tr.shape, tr.scale, tr.omega, tr.altitude) == ("figure_eight", 1.0, 1.0, 1.5)
    assert (tr.f_ilc, tr.stream_rate, tr.axes) == (20.0, 50.0, "ne")
    assert tr.feedforward == "velocity+acceleration"  # the benchmark's best (README)
    assert (cfg.gate.radius, cfg.gate.speed, cfg.gate.dwell) == (0.05, 0.05, 1.0)
    assert cfg.geofence.min == (-6.0, -3.0, -4.0) and cfg.geofence.max == (6.0, 3.0, 0.0)
    assert cfg.safety.max_deviation == 0.5
    assert cfg.sim.wind_ned == (0.0, 0.0, 0.0) and cfg.sim.vehicle == "micro270"
    assert cfg.session.root == "sessions" and cfg.model.file == ""
    assert cfg.learner.algorithm == "kilc"
    # every dataclass is frozen
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.gate.radius = 1.0  # type: ignore[misc]


def test_every_key_of_every_table_is_in_the_shipped_file() -> None:
    import tomllib

    shipped = tomllib.loads(default_toml())
    for name, cls in TABLES.items():
        keys = {f.name for f in dataclasses.fields(cls)}
        if name == "learner":
            keys -= set(PRESET_KEYS)  # those come from the preset
        assert set(shipped[name]) == keys, name


def test_reference_preset_is_table_3_1_exactly() -> None:
    lr = load_config('[learner]\npreset = "reference"\n').learner
    for key, value in TABLE_3_1.items():
        assert getattr(lr, key) == value, key
    assert lr.w_u == 0.0 and lr.w_v == 0.0 and lr.w_acc == 0.0  # with feed-forward too
    # an explicit key wins over the preset, from the text or the overrides
    lr2 = load_config('[learner]\npreset = "reference"\nsigma = 0.3\n').learner
    assert lr2.sigma == 0.3 and lr2.eta == 0.01
    lr3 = load_config(overrides={"learner.preset": "reference", "learner.w_du": 1.2}).learner
    assert lr3.w_du == 1.2 and lr3.p0 == 100.0


def test_default_preset_is_table_3_1_with_a_smaller_w_du() -> None:
    lr = load_config().learner
    assert lr.preset == "default"
    for key, value in TABLE_3_1.items():
        assert getattr(lr, key) == (0.1 if key == "w_du" else value), key
    assert lr.first_equality is True and lr.last_equality is True
    # the acceleration of the update is damped per feed-forward mode, not position-only
    w_acc = {"velocity+acceleration": 0.03, "velocity": 0.01, "none": 0.0}
    for mode, w in w_acc.items():
        assert load_config(None, {"trajectory.feedforward": mode}).learner.w_acc == w, mode
    assert lr.w_acc == w_acc[load_config().trajectory.feedforward]
    over = {"trajectory.feedforward": "velocity", "learner.w_acc": 0.2}
    assert load_config(None, over).learner.w_acc == 0.2  # an explicit key wins


def test_layering_text_then_overrides() -> None:
    text = "[gate]\ndwell = 2.0\nradius = 0.1\n[trajectory]\nomega = 0.5\n"
    cfg = load_config(text, overrides={"gate": {"dwell": 3.0}, "trajectory.axes": "ned"})
    assert cfg.gate.dwell == 3.0 and cfg.gate.radius == 0.1
    assert cfg.trajectory.omega == 0.5 and cfg.trajectory.axes == "ned"
    assert cfg.gate.speed == 0.05  # untouched default
    assert isinstance(load_config("[gate]\ndwell = 2\n").gate.dwell, float)


def test_round_trip() -> None:
    cfg = load_config(
        '[trajectory]\nshape = "circle"\nscale = 0.7\n[learner]\nalgorithm = "qilc"\n'
        "u_abs = inf\n[sim]\nwind_ned = [0.5, -0.2, 0.0]\nseed = 7\n"
    )
    text = config_to_toml(cfg)
    assert load_config(text) == cfg
    assert math.isinf(load_config(text).learner.u_abs)
    d = config_to_dict(cfg)
    assert d["sim"]["wind_ned"] == [0.5, -0.2, 0.0] and d["sim"]["seed"] == 7


@pytest.mark.parametrize(
    ("text", "key", "allowed"),
    [
        ("[mocap]\nkye = 1\n", "mocap.kye", "unknown key; allowed: endpoints"),
        ("[mocaps]\nkey = 'a'\n", "mocaps", "unknown table"),
        ('[learner]\nsigma = "high"\n', "learner.sigma", "a number in [0, 1000]"),
        ("[gate]\nradius = -0.1\n", "gate.radius", "(0, 1]"),
        ("[gate]\nradius = true\n", "gate.radius", "a number"),
        ('[trajectory]\naxes = "xyz"\n', "trajectory.axes", '"ne", "ned"'),
        ('[learner]\nalgorithm = "pid"\n', "learner.algorithm", '"kilc", "qilc", "ptype"'),
        ('[learner]\npreset = "fast"\n', "learner.preset", '"reference", "default"'),
        ('[mocap]\nformat = "json"\n', "mocap.format", '"ros2-posestamped", "rmw-zenoh"'),
        ('[mocap]\nframe = "ecef"\n', "mocap.frame", '"enu", "ned"'),
        ("[trajectory]\nloops = 1.5\n", "trajectory.loops", "an integer in [1, 100]"),
        ("[trajectory]\nf_ilc = 1000.0\n", "trajectory.f_ilc", "[1, 100]"),
        ("[sim]\nwind_ned = [1.0, 2.0]\n", "sim.wind_ned", "3 numbers"),
        ("[sim]\nwind_ned = [1.0, 2.0, 99.0]\n", "sim.wind_ned[2]", "[-15, 15]"),
        ("[mocap]\nforward_to_vehicle = 1\n", "mocap.forward_to_vehicle", "true or false"),
        ("[learner]\neta = nan\n", "learner.eta", "[0, 1000]"),
        ("[learner]\nsigma = inf\n", "learner.sigma", "[0, 1000]"),
        ("[session]\nroot = ''\n", "session.root", "not empty"),
        ('[vehicle]\nurl = "http://x"\n', "vehicle.url", "udpin://"),
        ('[mocap]\nendpoints = ["127.0.0.1:7447"]\n', "mocap.endpoints[0]", "<protocol>"),
        ("[mocap]\nendpoints = []\n", "mocap.endpoints", "at least one"),
        ("[geofence]\nmin = [-6.0, 3.0, -4.0]\n", "geofence.max", "e: max"),
        ("[trajectory]\nstream_rate = 15.0\nf_ilc = 20.0\n", "trajectory.stream_rate", ">= "),
        ('[trajectory]\nshape = "csv"\n', "trajectory.file", "CSV"),
        ("[gate]\ntimeout = 0.5\n", "gate.timeout", "gate.dwell"),
        ("[trajectory]\nscale = 10.0\n", "trajectory.scale", "geofence"),
        ("[trajectory]\naltitude = 3.9\n", "trajectory.altitude", "d ["),
        ("[vehicle]\ntakeoff_altitude = 5.0\n", "vehicle.takeoff_altitude", "geofence"),
        ("[geofence]\nmax_step = 0.01\n", "geofence.max_step", "max_step 0.01"),
        (
            '[trajectory]\nfeedforward = "velocity"\n[safety]\nmax_speed = 1.0\n',
            "safety.max_speed",
            "1.414",
        ),
        ('[learner]\nu_abs = 1.0\n[trajectory]\naxes = "ned"\n', "learner.u_abs", "infeasible"),
        ('[learner]\nalgorithm = "ptype"\nptype_cutoff = 12.0\n', "learner.ptype_cutoff", "f_ilc"),
        ("[trajectory\n", "<config>", "not valid TOML"),
        (
            '[trajectory]\nshape = "lissajous"\nlissajous_amplitude = [0.5, 0.5, 2.0]\n',
            "trajectory.lissajous_amplitude",
            "below altitude",
        ),
        (
            '[trajectory]\nshape = "lissajous"\nlissajous_frequency = [0, 0, 0]\n',
            "trajectory.lissajous_frequency",
            "does not move",
        ),
    ],
)
def test_bad_values_name_the_key_and_what_is_allowed(text: str, key: str, allowed: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(text)
    assert info.value.key == key
    assert str(info.value).startswith(f"{key}: ")
    assert allowed in info.value.message
    assert isinstance(info.value, ValueError)


def test_sim_params_table() -> None:
    assert load_config().sim.params == {}
    cfg = load_config("[sim.params]\nMPC_XY_P = 1.2\nMPC_Z_P = 1\n")
    assert cfg.sim.params == {"MPC_XY_P": 1.2, "MPC_Z_P": 1.0}
    assert load_config(config_to_toml(cfg)) == cfg
    with pytest.raises(ConfigError, match=r"^sim\.params\.MPC_XY_P: expected a table of numbers"):
        load_config('[sim.params]\nMPC_XY_P = "fast"\n')
    with pytest.raises(ConfigError, match=r"^sim\.params: expected a table"):
        load_config("[sim]\nparams = 3\n")


def test_bad_overrides() -> None:
    with pytest.raises(ConfigError, match=r"^gate\.nope: unknown key"):
        load_config(overrides={"gate.nope": 1.0})
    with pytest.raises(ConfigError, match=r"^gate\.radius: expected"):
        load_config(overrides={"gate": {"radius": "big"}})
    with pytest.raises(ConfigError, match="table"):
        load_config(overrides={"gate": 3})


def test_build_grid_from_config() -> None:
    cfg = load_config()
    traj, grid = build_grid(cfg)
    assert grid.dt == pytest.approx(0.05) and grid.axes == (0, 1)
    assert traj.window[0] == pytest.approx(cfg.trajectory.spline_time)
    cfg3 = load_config(overrides={"trajectory.axes": "ned", "trajectory.f_ilc": 10.0})
    _, g3 = build_grid(cfg3)
    assert g3.ny == 3 and g3.dt == pytest.approx(0.1)
    csv = "t,n,e,d\n0,0,0,-1.5\n3,0.5,0.5,-1.5\n6,0,0,-1.5\n"
    cfgc = load_config('[trajectory]\nshape = "csv"\nfile = "path.csv"\n')
    traj_c, gc = build_grid(cfgc, csv_text=csv)
    assert traj_c.duration == 6.0 and gc.n_samples == 120
    with pytest.raises(ValueError, match="csv_text"):
        build_grid(cfgc)
    far = "t,n,e,d\n0,0,0,-1.5\n3,5.9,0.5,-1.5\n6,0,0,-1.5\n"
    with pytest.raises(ConfigError, match="geofence"):
        build_grid(cfgc, csv_text=far)


def test_config_reexports_the_schema() -> None:
    """`mission.config` is the one import for callers: the schema's names are the same objects."""
    import mission.config as config
    import mission.config_schema as schema

    assert all(hasattr(config, name) for name in config.__all__)
    for name in ("ConfigError", "Config", "TrajectoryConfig", "TABLES", "Spec", "fence_key"):
        assert getattr(config, name) is getattr(schema, name)

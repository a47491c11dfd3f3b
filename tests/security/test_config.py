"""Hostile configuration values are refused before anything is created, naming the key, with
exit 2 from the command line, no traceback and never the value in full: `vehicle.url`,
`mocap.key`, `mocap.zenoh_config`, huge numbers and strings, an empty `--config` and
`sim.params` out of PX4's range (checked by the simulated PX4)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.mocap.zenoh_config import MocapError, read_zenoh_config
from gcs.options import parse_overrides, print_warnings
from gcs.runner import FlyOptions, _side_texts, load_effective_config
from gcs.simproc import param_error
from gcs.textfiles import read_text
from mission.config import ConfigError, config_warnings, load_config, parse_vehicle_url
from tools.mockpx4.config import check_params, parse_config
from tools.mockpx4.px4params import ParamError

REPO = Path(__file__).resolve().parents[2]
HUGE = "1" * 5000
LONG_ROOT = "a" * 100_000


def refused(overrides: dict | None = None, text: str | None = None) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(text, overrides)
    return info.value


def short(message: str) -> bool:
    """No run of 100 digits or letters: the value was not echoed in full."""
    return len(message) < 600 and re.search(r"(\w)\1{99}", message) is None


# -- 1. vehicle.url -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "url",
    [
        "udpin://127.0.0.1:99999",
        "udpin://127.0.0.1:0",
        "udpin://127.0.0.1:port",
        "udpin://127.0.0.1",
        f"udpin://127.0.0.1:{HUGE}",
        "udpout://:14550",
        "tcpout://0.0.0.0:5760",
        "udpin://999.1.1.1:14540",
        "udpin://bad_host!:14540",
        "udpin://:::14540",
        "tcpout://-x.example:5760",
        "serial:///dev/ttyUSB0",
        "serial:///dev/ttyUSB0:fast",
        "serial:///dev/ttyUSB0:0",
        "serial://ttyUSB0:57600",
        "http://127.0.0.1:14540",
        "udpin//127.0.0.1:14540",
    ],
)
def test_a_bad_vehicle_url_is_refused_naming_the_key(url: str) -> None:
    e = refused({"vehicle.url": url})
    assert e.key == "vehicle.url" and short(str(e)), str(e)


@pytest.mark.parametrize(
    ("url", "warned"),
    [
        ("udpin://127.0.0.1:14540", False),
        ("udpin://localhost:14540", False),
        ("tcpin://127.0.0.1:5760", False),
        ("udpout://127.0.0.1:14550", False),
        ("serial:///dev/ttyUSB0:57600", False),
        ("serial_flowcontrol:///dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0:921600", False),
        ("udpin://0.0.0.0:14540", True),
        ("udpin://:14540", True),
        ("udpin://192.168.1.10:14550", True),
        ("udpout://192.168.1.20:14550", True),
        ("tcpout://companion.local:5760", True),
    ],
)
def test_valid_urls_parse_and_unsafe_ones_are_warned_about(url: str, warned: bool) -> None:
    cfg = load_config(None, {"vehicle.url": url})
    parse_vehicle_url(url)
    lines = config_warnings(cfg)
    assert len(lines) == int(warned), lines
    for line in lines:
        assert line.startswith("vehicle.url ") and line.endswith("see README, Security")
        assert "\n" not in line


def test_the_shipped_defaults_warn_about_nothing() -> None:
    assert config_warnings(load_config()) == []


def test_a_warning_is_printed_once_as_one_line(capsys) -> None:
    line = "vehicle.url 'udpin://0.0.0.0:1' listens on every interface; see README, Security"
    print_warnings([line])
    print_warnings([line])
    assert capsys.readouterr().err == f"warning: {line}\n"


# -- 2. mocap.key -------------------------------------------------------------------------------


@pytest.mark.parametrize("key", ["*", "**", "$*", "$*$*", "*/**", "**/*/$*", "a//b", "a*/b", "a#b"])
def test_a_wildcard_only_or_malformed_mocap_key_is_refused(key: str) -> None:
    assert refused({"mocap.key": key}).key == "mocap.key"


@pytest.mark.parametrize("key", ["mocap/vehicle/pose", "vrpn_mocap/*/pose", "mocap/**", "c$*/p"])
def test_a_key_with_a_literal_chunk_is_accepted(key: str) -> None:
    assert load_config(None, {"mocap.key": key}).mocap.key == key


# -- 3. mocap.zenoh_config ----------------------------------------------------------------------


def zenoh_refused(path: str | Path) -> ConfigError:
    cfg = load_config(None, {"mocap.zenoh_config": str(path)})
    with pytest.raises(ConfigError) as info:
        _side_texts(cfg)
    assert info.value.key == "mocap.zenoh_config"
    return info.value


def test_a_bad_zenoh_config_is_refused_when_a_flight_is_planned(tmp_path) -> None:
    secret = tmp_path / "passwd"
    secret.write_text("root:x:0:0:hunter2:/root:/bin/bash\n")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for path, why in [
        ("/dev/zero", "not a regular file"),
        (fifo, "not a regular file"),  # never opened: a FIFO would block the reader
        (tmp_path / "missing.json5", "no such file"),
        (tmp_path, "not a regular file"),
        (secret, "not a valid Zenoh configuration"),
    ]:
        e = zenoh_refused(path)
        assert why in e.message and "hunter2" not in str(e), str(e)
    if Path("/etc/shadow").exists():
        assert "root:" not in str(zenoh_refused("/etc/shadow"))
    good = tmp_path / "zenoh.json5"
    good.write_text("{ transport: { link: { tls: { root_ca_certificate: 'ca.pem' } } } }\n")
    cfg = load_config(None, {"mocap.zenoh_config": str(good)})
    assert _side_texts(cfg) == (None, None)


def test_the_mocap_client_reads_the_zenoh_config_the_same_bounded_way(tmp_path) -> None:
    for path in ("/dev/zero", tmp_path / "missing"):
        with pytest.raises(MocapError, match=r"^mocap\.zenoh_config: cannot read"):
            read_zenoh_config(str(path))
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="not a regular file"):
        read_text(fifo, "mocap.zenoh_config")


# -- 4. huge numbers and strings ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"gate.radius": 10**4000}, "gate.radius"),
        ({"sim.seed": 10**4000}, "sim.seed"),
        ({"trajectory.loops": -(10**400)}, "trajectory.loops"),
        ({"geofence.min": [10**400, 0, 0]}, "geofence.min[0]"),
        ({"sim.params": {"MPC_XY_P": 10**4000}}, "sim.params.MPC_XY_P"),
        ({"session.root": LONG_ROOT}, "session.root"),
        ({"mocap.endpoints": ["tcp/" + LONG_ROOT]}, "mocap.endpoints[0]"),
        ({"vehicle.url": "udpin://" + LONG_ROOT + ":1"}, "vehicle.url"),
        ({"mocap.format": LONG_ROOT}, "mocap.format"),
    ],
)
def test_huge_values_are_refused_naming_the_key_never_echoed(overrides: dict, key: str) -> None:
    e = refused(overrides)
    assert e.key == key and short(str(e)), str(e)[:300]


def test_a_long_string_is_shown_cut_with_its_length() -> None:
    e = refused({"session.root": LONG_ROOT})
    assert "(100000 characters)" in e.message and "a" * 40 not in e.message


def test_a_huge_integer_in_a_file_is_refused_naming_the_line() -> None:
    with pytest.raises(ConfigError) as info:
        load_config(f"[gate]\nradius = {HUGE}\n", source="--config lab.toml")
    e = info.value
    assert e.key == "--config lab.toml" and "line 2: radius" in e.message and short(str(e))


def test_a_huge_set_value_names_the_key() -> None:
    with pytest.raises(ValueError, match=r"^--set gate\.radius: a number too long") as info:
        parse_overrides([f"gate.radius={HUGE}"])
    assert short(str(info.value)) and "(5000 characters)" in str(info.value)


# -- 5. empty paths -----------------------------------------------------------------------------


@pytest.mark.parametrize("flag", ["config", "out", "resume"])
def test_an_empty_path_is_refused_naming_the_flag(flag: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_effective_config(FlyOptions(**{flag: ""}))
    assert info.value.key == f"--{flag}"


# -- 6. sim.params against PX4's ranges (checked by the simulated PX4) ---------------------------


@pytest.mark.parametrize(
    ("params", "name", "words"),
    [
        ({"COM_OF_LOSS_T": -5}, "COM_OF_LOSS_T", ("-5", "[0, 60] s")),
        ({"NAV_DLL_ACT": 4}, "NAV_DLL_ACT", ("4", "0, 1, 2, 3, 5, 6")),
        ({"COM_OBL_RC_ACT": 2.5}, "COM_OBL_RC_ACT", ("2.5", "not an integer")),
        ({"LNDMC_Z_VEL_MAX": -1.0}, "LNDMC_Z_VEL_MAX", ("-1", ">= 0 m/s")),
        ({"MPC_XY_P": 99}, "MPC_XY_P", ("99", "[0, 2]")),
        ({"EKF2_EV_CTRL": True}, "EKF2_EV_CTRL", ("True", "not a number")),
        ({"COM_DL_LOSS_T": "10"}, "COM_DL_LOSS_T", ("'10'", "not a number")),
        ({"NOT_A_PARAM": 1}, "NOT_A_PARAM", ("unknown parameter",)),
    ],
)
def test_the_mock_refuses_a_parameter_out_of_range(params: dict, name: str, words) -> None:
    with pytest.raises(ParamError) as info:
        parse_config({"params": params})
    e = info.value
    assert e.name == name and str(e).startswith(f"[params] {name}: ")
    assert all(w in e.why for w in words), e.why


def test_parameters_without_a_bound_in_px4_take_any_value() -> None:
    # PX4 gives COM_DISARM_LAND and COM_DISARM_PRFLT no @min/@max: <= 0 disables the disarm
    own, sim = check_params({"COM_DISARM_LAND": -5, "COM_DISARM_PRFLT": -1, "MPC_XY_P": 1.2})
    assert own == {"COM_DISARM_LAND": -5.0, "COM_DISARM_PRFLT": -1.0} and sim == {"MPC_XY_P": 1.2}


def test_the_simulators_refusal_becomes_a_config_error_naming_the_key() -> None:
    tail = (
        "02:30:00.000 mockpx4 INFO starting\n"
        "mockpx4: error: [params] COM_OF_LOSS_T: value -5 below minimum 0: PX4's range is "
        "a number in [0, 60] s\n"
    )
    e = param_error(tail)
    assert isinstance(e, ConfigError) and e.key == "sim.params.COM_OF_LOSS_T"
    assert "[0, 60] s" in e.message
    assert param_error("mockpx4: error: cannot open links: address in use\n") is None


# -- through the command line -------------------------------------------------------------------


def gcs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gcs", *args], cwd=REPO, capture_output=True, text=True, timeout=90
    )


def no_session(out: Path) -> bool:
    return not out.exists() or not any(p.is_dir() for p in out.iterdir())


@pytest.mark.parametrize(
    ("args", "key"),
    [
        (["--set", 'vehicle.url="udpin://127.0.0.1:99999"'], "vehicle.url"),
        (["--set", 'vehicle.url="udpout://no_such host:14550"'], "vehicle.url"),
        (["--set", 'mocap.key="**"'], "mocap.key"),
        (["--set", f"gate.radius={HUGE}"], "gate.radius"),
        (["--set", f'session.root="{LONG_ROOT}"'], "session.root"),
        (["--config", ""], "--config"),
    ],
)
def test_gcs_config_show_refuses_with_exit_2(args: list[str], key: str) -> None:
    proc = gcs("config", "show", *args)
    assert proc.returncode == 2, proc.stderr[-500:]
    assert key in proc.stderr and "Traceback" not in proc.stderr
    assert short(proc.stderr) and proc.stderr.count("\n") == 1, proc.stderr[-500:]


def test_gcs_config_show_warns_about_a_bind_all_url_in_one_line() -> None:
    proc = gcs("config", "show", "--set", 'vehicle.url="udpin://0.0.0.0:14540"')
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: vehicle.url ")
    assert lines[0].endswith("see README, Security")


@pytest.mark.parametrize(
    ("args", "key", "words"),
    [
        (["--set", 'vehicle.url="udpin://127.0.0.1:99999"'], "vehicle.url", "[1, 65535]"),
        (["--sim", "--set", 'mocap.zenoh_config="/dev/zero"'], "mocap.zenoh_config", "regular"),
        (["--sim", "--set", 'mocap.zenoh_config="/no/such"'], "mocap.zenoh_config", "no such"),
        (["--sim", "--set", "sim.params={COM_OF_LOSS_T=-5}"], "sim.params.COM_OF_LOSS_T", "60]"),
        (["--sim", "--set", "sim.params={NO_SUCH_PARAM=1}"], "sim.params.NO_SUCH_PARAM", "unk"),
        (["--sim", "--config", ""], "--config", "empty"),
    ],
)
def test_gcs_fly_refuses_before_anything_is_created(tmp_path, args, key, words) -> None:
    out = tmp_path / "sessions"
    proc = gcs("fly", *args, "--out", str(out))
    assert proc.returncode == 2, proc.stderr[-800:]
    assert f"config error: {key}: " in proc.stderr and words in proc.stderr, proc.stderr[-800:]
    assert "Traceback" not in proc.stderr and short(proc.stderr)
    assert no_session(out), list(out.iterdir())

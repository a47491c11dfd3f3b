"""Hostile configuration input is refused with a ConfigError naming the file or key, quickly,
before anything is allocated, and without echoing file contents; `gcs fly` exits 2."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.textfiles import read_text
from mission.config import MAX_TRIALS, ConfigError, check_trials, load_config

REPO = Path(__file__).resolve().parents[2]


def refused(text=None, overrides=None, source="--config c.toml") -> ConfigError:
    t0 = time.monotonic()
    with pytest.raises(ConfigError) as info:
        load_config(text, overrides, source=source)
    assert time.monotonic() - t0 < 2.0  # refused before anything big is built
    return info.value


def test_deep_nesting_is_refused_before_parsing() -> None:
    e = refused("a = " + "[" * 5000 + "]" * 5000)
    assert e.key == "--config c.toml" and "nested 5000 deep at line 1" in e.message
    e = refused("[learner]\nsigma = {a = {b = {c = {d = {e = {f = {g = {h = {i = {j = {k = "
                "{l = {m = {n = {o = {p = {q = 1}}}}}}}}}}}}}}}}}\n")  # fmt: skip
    assert "nested 17 deep at line 2" in e.message
    # brackets inside strings and comments are not nesting
    ok = '[trajectory]\nshape = "circle"  # [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[\n'
    assert load_config(ok).trajectory.shape == "circle"
    assert load_config("[mocap]\nkey = '" + "[" * 40 + "'\n").mocap.key == "[" * 40


def test_size_and_binary_text_are_refused_naming_the_source() -> None:
    e = refused("# " + "x" * (2 << 20))
    assert e.key == "--config c.toml" and "larger than" in e.message
    e = refused("[vehicle]\x00\x01\x02")
    assert "not a text file" in e.message


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"trajectory.loops": 10**6}, "trajectory.loops"),  # beyond its range
        ({"trajectory.loops": 100, "trajectory.omega": 0.01}, "trajectory.loops"),
        ({"trajectory.omega": 1e-5}, "trajectory.omega"),
    ],
)
def test_long_trajectories_are_refused_before_they_are_sampled(overrides, key) -> None:
    assert refused(None, overrides).key == key


def test_a_long_waypoint_file_is_refused_before_it_is_sampled() -> None:
    from mission.trajectory import from_csv

    t0 = time.monotonic()
    with pytest.raises(ValueError, match="the waypoints span 1e"):
        from_csv("t,n,e,d\n0,0,0,-1\n1e9,0,0,-1\n")
    assert time.monotonic() - t0 < 1.0


def test_trial_count_is_bounded() -> None:
    assert check_trials(3) == 3 and check_trials(MAX_TRIALS) == MAX_TRIALS
    for bad in (0, -1, MAX_TRIALS + 1, 10**12, True, 2.5):
        with pytest.raises(ConfigError, match=r"--trials: expected an integer in \[1, 1000\]"):
            check_trials(bad)


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"trajectory.hover_ne": [5.9, 0.0]}, "trajectory.hover_ne"),
        ({"trajectory.hover_ne": [0.0, -2.9]}, "trajectory.hover_ne"),
        ({"trajectory.altitude": 4.5}, "trajectory.altitude"),
        ({"trajectory.scale": 3.0}, "trajectory.scale"),
    ],
)
def test_geofence_errors_name_the_key_at_fault(overrides, key) -> None:
    assert refused(None, overrides).key == key


def test_text_files_are_read_bounded_and_never_echoed(tmp_path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text("root:x:0:0:hunter2\n")
    binary = tmp_path / "blob.toml"
    binary.write_bytes(b"\x7fELF\x00\x01\x02")
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b"# caf\xe9\n")
    big = tmp_path / "big.csv"
    big.write_bytes(b"t,n,e,d\n" * 10)
    cases = [
        ("/dev/zero", "not a regular file"),  # never read
        (tmp_path / "missing", "no such file"),
        (tmp_path, "not a regular file"),
        (binary, "not a text file"),
        (latin, "not UTF-8 text"),
    ]
    for path, why in cases:
        with pytest.raises(ValueError, match=f"^--config: .*{why}"):
            read_text(path, "--config")
    with pytest.raises(ValueError, match="larger than 40 bytes"):
        read_text(big, "trajectory.file", max_bytes=40)
    assert read_text(secret, "model.file") == "root:x:0:0:hunter2\n"


def gcs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gcs", *args], cwd=REPO, capture_output=True, text=True, timeout=60
    )


def test_gcs_fly_refuses_hostile_input_with_exit_2_quickly(tmp_path) -> None:
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\x00\x01\x02\x03\xff")
    long_csv = tmp_path / "long.csv"
    long_csv.write_text("t,n,e,d\n0,0,0,-1\n1e7,0,0,-1\n")  # 10^7 s: never sampled
    secret = tmp_path / "passwd"
    secret.write_text("root:x:0:0:hunter2:/root:/bin/bash\n")
    cases = [
        (["--config", str(deep)], f"--config {deep}: nested 5000 deep"),
        (["--set", "trajectory.loops=1000000"], "trajectory.loops"),
        (["--config", str(binary)], f"--config: '{binary}' is not a text file"),
        (
            ["--set", 'trajectory.shape="csv"', "--set", f'trajectory.file="{long_csv}"'],
            "the waypoints span 1e+07 s, more than 3600 s",
        ),
        (["--set", f'model.file="{secret}"'], "model.file"),
        (["--set", 'trajectory.shape="csv"', "--set", f'trajectory.file="{secret}"'], "CSV header"),
    ]
    for args, message in cases:
        t0 = time.monotonic()
        proc = gcs("fly", *args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert message in proc.stderr, (args, proc.stderr)
        assert "hunter2" not in proc.stderr and "Traceback" not in proc.stderr
        assert time.monotonic() - t0 < 20, args

"""`tools.repeatability`: the floor of the same input flown twice, from session files
(milliseconds, synthetic trials with a known non-repeating noise)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tools.repeatability import floor_m, main

HEAD = "t_u,t_y,U_n,U_e,Y_n,Y_e,window_mask"


def write_trial(session, j: int, U: np.ndarray, Y: np.ndarray) -> None:
    d = session / f"trial_{j:03d}"
    d.mkdir(parents=True)
    t = np.arange(len(U)) * 0.05
    rows = np.column_stack([t, t + 0.05, U, Y, np.ones(len(U))])
    np.savetxt(d / "ilc.csv", rows, delimiter=",", header=HEAD, comments="")


def test_the_floor_is_one_flights_non_repeating_error(tmp_path, capsys) -> None:
    rng = np.random.default_rng(0)
    n, sigma = 4000, 0.03  # 3 cm of independent noise per axis and flight
    U = np.column_stack([np.sin(np.linspace(0, 6, n)), np.cos(np.linspace(0, 6, n))])
    lag = 0.2 * U  # the repeating error, the same in both flights
    for j in (0, 1):
        write_trial(tmp_path, j, U, U - lag + rng.normal(0.0, sigma, (n, 2)))
    floor = floor_m(tmp_path)
    assert floor == pytest.approx(sigma * np.sqrt(2.0), rel=0.05)  # |noise| of 2 axes
    (tmp_path / "summary.json").write_text(json.dumps({"trials": [
        {"j": 0, "status": "ok", "e_pos": 0.2}, {"j": 1, "status": "aborted", "e_pos": None},
    ]}))  # fmt: skip
    assert main([str(tmp_path), "--learned", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "repeatability floor: 4.2" in out and "j=0  e_pos 20.00 cm" in out


def test_two_different_inputs_are_refused(tmp_path, capsys) -> None:
    U = np.zeros((50, 2))
    write_trial(tmp_path, 0, U, U)
    write_trial(tmp_path, 1, U + 0.01, U)
    assert main([str(tmp_path)]) == 2
    assert "did not fly the same input" in capsys.readouterr().err

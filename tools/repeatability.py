"""The vehicle's repeatability floor: the same input flown twice, and what of the error no
learner can remove.

An ILC learns the part of the tracking error that repeats from trial to trial; what differs
between two flights of the same input (hover noise, estimator noise, turbulence) it cannot
learn. With two trials j, k of the same input U, the non-repeating error of one flight is
RMS(|Y_j - Y_k|) / sqrt(2) over the learning window (independent noise of equal size in each
flight): the floor a learned trial's e_pos can approach, not beat.

Fly the two trials with a learner that does not change U (a P-type gain of 1e-9), e.g.::

    gcs fly --sitl --trials 2 --set learner.algorithm='"ptype"' --set learner.ptype_gain=1e-9
    python -m tools.repeatability SESSION [--learned OTHER_SESSION]

It prints the floor [m] and, with `--learned`, each trial's e_pos of that session against it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


def trial_table(session: Path, j: int) -> dict[str, np.ndarray]:
    """The columns of SESSION/trial_JJJ/ilc.csv (one trial's lifted signals)."""
    path = session / f"trial_{j:03d}" / "ilc.csv"
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=float) for name in data.dtype.names}


def axes_of(table: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    """(N, ny) of the columns `prefix_<axis>`."""
    cols = sorted(k for k in table if k.startswith(prefix + "_"))
    return np.stack([table[k] for k in cols], axis=1)


def floor_m(session: Path, j: int = 0, k: int = 1) -> float:
    """RMS(|Y_j - Y_k|) / sqrt(2) over the learning window [m] (the module docstring)."""
    a, b = trial_table(session, j), trial_table(session, k)
    du = float(np.max(np.abs(axes_of(a, "U") - axes_of(b, "U"))))
    if du > 1e-3:
        raise ValueError(f"trials {j} and {k} did not fly the same input (max |dU| {du:.4f} m)")
    mask = (a["window_mask"] > 0) & (b["window_mask"] > 0)
    diff = np.linalg.norm(axes_of(a, "Y") - axes_of(b, "Y"), axis=1)[mask]
    return float(np.sqrt(np.mean(diff**2)) / math.sqrt(2.0))


def e_pos(session: Path) -> list[tuple[int, float]]:
    """(j, e_pos [m]) of every learned trial of a session (its summary.json)."""
    doc = json.loads((session / "summary.json").read_text())
    return [(t["j"], float(t["e_pos"])) for t in doc["trials"] if t["status"] == "ok"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("session", type=Path, help="a session of the same input flown twice")
    p.add_argument("--learned", type=Path, help="a learned campaign's session to compare")
    args = p.parse_args(argv)
    try:
        floor = floor_m(args.session)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"repeatability floor: {100 * floor:.2f} cm (RMS, one flight)")
    if args.learned is not None:
        for j, e in e_pos(args.learned):
            print(f"j={j}  e_pos {100 * e:.2f} cm  = {e / floor:.2f} x floor")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

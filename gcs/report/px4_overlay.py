"""PX4's own estimate in ``gcs report``: the ULog files in ``SESSION/px4/`` (gcs.px4.logs)
overlaid on the path mocap recorded.

Clocks: a ULog's timestamps are the autopilot's boot time, the session's the GCS monotonic
clock. Log ``i`` (by name order) is the ``i``-th flight, which starts when the vehicle armed:
the offset is the GCS time of the ``i``-th "armed" event minus the log's first timestamp
(within a telemetry period, about 20 ms). A trial is compared with the log whose flight covers
its mocap samples; the error is ``|p_px4(t) - p_mocap(t)|`` [m] at the mocap times.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from gcs.px4.logs import PX4_DIR
from gcs.report.figures import save_figure

if TYPE_CHECKING:
    from gcs.session import Session


def load_estimates(session_dir: Path, armed_t: list[float]) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(t (M,) [s] GCS clock, pos (M, 3) NED [m]), ...]``: each ULog's vehicle_local_position,
    log ``i`` shifted to start at ``armed_t[i]`` [s] (GCS clock; logs without one are left out)."""
    from pyulog import ULog

    out = []
    for i, path in enumerate(sorted((Path(session_dir) / PX4_DIR).glob("*.ulg"))):
        if i >= len(armed_t):
            break
        lp = ULog(str(path), ["vehicle_local_position"]).get_dataset("vehicle_local_position")
        d = lp.data
        t = d["timestamp"] * 1e-6
        pos = np.column_stack([d["x"], d["y"], d["z"]]).astype(float)
        out.append((t - t[0] + armed_t[i], pos))
    return out


def estimate_errors(session: Session) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Per completed trial with a covering log: ``(j, mocap pos (M, 3), PX4 pos (M, 3), error
    (M,))``, positions NED [m] at the M mocap times, error their distance [m]."""
    armed = [e["t"] for e in session.events() if e.get("kind") == "vehicle"
             and e.get("message") == "armed"]  # fmt: skip
    logs = load_estimates(session.path, armed)
    rows = []
    for info in session.completed_trials():
        j = int(info["j"])
        m = session.load_arrays(j, "mocap")
        if not len(m.get("t", ())):
            continue
        for t, pos in logs:
            if t[0] <= m["t"][0] and m["t"][-1] <= t[-1]:
                est = np.column_stack([np.interp(m["t"], t, pos[:, k]) for k in range(3)])
                rows.append((j, m["pos"], est, np.linalg.norm(est - m["pos"], axis=1)))
                break
    return rows


def append_px4_section(session_dir: Path, out: Path) -> list[str]:
    """Add the overlay figure and a table to ``out/report.md`` when the session has PX4 logs;
    returns the figure files written (none without logs)."""
    from gcs.session import Session

    session = Session.open(session_dir)
    rows = estimate_errors(session)
    if not rows:
        return []
    fig = Figure(figsize=(11, 5), layout="constrained")
    ax, ax_err = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for k, (j, mp, est, err) in enumerate(rows):
        c = f"C{k % 10}"
        ax.plot(mp[:, 1], mp[:, 0], "-", color=c, lw=1.2, label=f"mocap j = {j}")
        ax.plot(est[:, 1], est[:, 0], "--", color=c, lw=1.0, label=f"PX4 estimate j = {j}")
        ax_err.plot(np.arange(len(err)) / max(len(err) - 1, 1), err * 100, color=c,
                    label=f"j = {j}")  # fmt: skip
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    ax_err.set_xlabel("fraction of the trial")
    ax_err.set_ylabel("|PX4 estimate - mocap| [cm]")
    ax_err.grid(True, alpha=0.3)
    fig.suptitle(f"{Path(session_dir).name}: PX4's estimate (ULog) over mocap")
    files = save_figure(fig, Path(out), "px4_estimate")
    lines = ["## PX4 estimate", "", "![PX4 estimate](px4_estimate.png)", "",
             "PX4's local position estimate from its ULog (dashed) over the mocap path; right: "
             "their distance. ([SVG](px4_estimate.svg))", "",
             "| j | median [cm] | max [cm] |", "|---|---|---|"]  # fmt: skip
    lines += [f"| {j} | {np.median(e) * 100:.1f} | {e.max() * 100:.1f} |" for j, _, _, e in rows]
    with open(Path(out) / "report.md", "a") as f:
        f.write("\n".join(lines) + "\n")
    return files

"""Render a picture of what the Foxglove live view shows, with matplotlib, from a session folder
(`gcs fly` writes it; the live view and `gcs export --mcap` publish the same data): the 3D path
(the desired path, the flown mocap path and each trial's input U_j as strips, NED shown
north-east-up), e_pos per trial, and an excerpt of the event log.

    python tools/render_live_view.py SESSION_DIR OUT.png

Reads the session's files with numpy and json only (``trial_NNN/{mocap,setpoints,ilc}.npz``,
``summary.json``, ``events.jsonl``); it is not Foxglove's renderer.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

AXES = "ned"
LOG_LINES = 12


def _trials(session: Path) -> list[Path]:
    return sorted(p for p in session.glob("trial_[0-9][0-9][0-9]") if p.is_dir())


def _full(ilc: dict, key: str, t: np.ndarray, axes: str, sp: dict) -> np.ndarray:
    """ilc[key] (N, len(axes)) -> (N, 3) NED, the other axes from the setpoints sent."""
    out = np.full((len(t), 3), np.nan)
    for k, a in enumerate(AXES):
        if a in axes:
            out[:, k] = ilc[key][:, axes.index(a)]
        elif len(sp["t"]):
            out[:, k] = np.interp(t, sp["t"], sp["pos"][:, k])
    return out


def _load(trial: Path) -> dict:
    info = json.loads((trial / "trial.json").read_text())
    mocap = dict(np.load(trial / "mocap.npz"))
    sp = dict(np.load(trial / "setpoints.npz"))
    ilc = dict(np.load(trial / "ilc.npz"))
    axes = "".join(info.get("axes") or AXES[: ilc["U"].shape[1]])
    t0 = (info.get("meta") or {}).get("t0")
    t0 = float(mocap["t"][0] if t0 is None else t0)
    return {
        "j": int(info["j"]),
        "pos": mocap["pos"],
        "U": _full(ilc, "U", t0 + ilc["t_u"], axes, sp),
        "desired": _full(ilc, "y_desired", t0 + ilc["t_y"], axes, sp) if "y_desired" in ilc
        else None,
    }  # fmt: skip


def render(session: Path, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = [_load(t) for t in _trials(session)]
    if not trials:
        raise SystemExit(f"{session}: no trial_NNN folder")
    summary = json.loads((session / "summary.json").read_text())["trials"]
    events = [json.loads(x) for x in (session / "events.jsonl").read_text().splitlines() if x]

    fig = plt.figure(figsize=(13, 7.5), dpi=110)
    grid = fig.add_gridspec(2, 2, width_ratios=(1.5, 1), height_ratios=(1, 1))
    ax = fig.add_subplot(grid[:, 0], projection="3d")
    neu = lambda p: (p[:, 1], p[:, 0], -p[:, 2])  # noqa: E731  (NED -> east, north, up)
    cmap = plt.get_cmap("viridis")
    n = len(trials)
    desired = next((t["desired"] for t in trials if t["desired"] is not None), None)
    if desired is not None:
        ax.plot(*neu(desired), color="tab:green", lw=2.5, label="desired (/trial/desired)")
    for k, t in enumerate(trials):
        c = cmap(k / max(1, n - 1))
        ax.plot(*neu(t["U"]), color=c, lw=1.0, ls="--", label=f"U_{t['j']} (/trial/input)")
        ax.plot(*neu(t["pos"]), color=c, lw=1.6, label=f"flown, trial {t['j']} (/mocap)")
    up = np.concatenate([-t["pos"][:, 2] for t in trials])
    ax.set_zlim(float(np.median(up)) - 0.25, float(np.median(up)) + 0.25)  # metres, not cm
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_zlabel("up [m]")
    ax.set_title("3D: desired path, flown path, U_j strips (frame enu)")
    ax.legend(loc="upper left", fontsize=7)

    ax2 = fig.add_subplot(grid[0, 1])
    js = [r["j"] for r in summary if r.get("e_pos") is not None]
    ax2.plot(js, [r["e_pos"] * 100 for r in summary if r.get("e_pos") is not None], "o-")
    ax2.set_xlabel("trial j")
    ax2.set_ylabel("e_pos [cm]")
    ax2.set_xticks(js)
    ax2.set_title("e_pos per trial (/trial/e_pos)")
    ax2.grid(alpha=0.3)

    ax3 = fig.add_subplot(grid[1, 1])
    ax3.axis("off")
    t_first = events[0]["t"] if events else 0.0
    shown = [e for e in events if e.get("kind") in ("trial_start", "trial_result", "phase",
                                                      "campaign", "learner", "link")]  # fmt: skip
    lines = [f"{e['t'] - t_first:7.1f} s  {e.get('level', 'info'):<7} {e.get('kind', ''):<12} "
             f"{str(e.get('message', ''))[:48]}" for e in shown[-LOG_LINES:]]  # fmt: skip
    ax3.text(0.0, 1.0, "\n".join(lines), va="top", family="monospace", fontsize=7.5)
    ax3.set_title("log (/rosout), the last events", loc="left")
    fig.suptitle(f"{session.name}: rendered with matplotlib from the session's data "
                 "(the live view's topics), not by Foxglove", fontsize=10)  # fmt: skip
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("session", type=Path)
    p.add_argument("out", type=Path)
    args = p.parse_args()
    render(args.session, args.out)
    print(args.out)


if __name__ == "__main__":
    main()

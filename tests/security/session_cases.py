"""Sessions for the session security tests, written as the campaign writes them (the engine's
provenance, a learner state of the campaign's learner), and the damage done to them: folders
swapped, renamed or copied, JSON of the wrong types, npz bombs, outputs aimed at the session."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import time
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

from gcs.engine.campaign import Campaign
from gcs.engine.records import provenance
from gcs.session import Session, TrialRecord
from mission.config import config_to_toml, load_config
from mission.model_file import default_model, model_to_toml
from mission.plan import build_plan

REPO = Path(__file__).resolve().parents[2]


def record_session(root: Path, n_trials: int = 2, name: str = "s") -> Path:
    """A session of ``n_trials`` learned trials on the default configuration, each with its
    provenance, learner state (iteration j + 1), mocap and setpoints, as `gcs fly` leaves
    it (a resume of it with ``--trials 3`` would fly on)."""
    cfg = load_config()
    camp = Campaign(build_plan(cfg))
    s = Session.create(
        root, config_to_toml(cfg), model_to_toml(default_model(cfg.trajectory.feedforward)),
        name=name,
    )  # fmt: skip
    g = camp.grid
    rng = np.random.default_rng(7)
    yd = np.asarray(g.y_desired)
    U = np.asarray(camp.U)
    for j in range(n_trials):
        state = dict(camp.ilc.state_dict())
        state["iteration"] = np.array(j + 1)
        m, k = 60, 30
        Y = yd + rng.normal(0.0, 0.01, yd.shape)
        s.write_trial(
            TrialRecord(
                j=j, status="ok", t_u=g.t_u, t_y=g.t_y, U=U, Y=Y, E=yd - Y, e_pos=0.1 / (j + 1),
                ratio=1.0 / (j + 1), change=None if j == 0 else -0.5, update_ms=5.0,
                y_desired=yd, window_mask=g.window_mask, U_next=U + 0.001 * (j + 1),
                axes=("n", "e"), learner_state=state,
                mocap={"t": 100.0 * (j + 1) + np.arange(m) / 100.0,
                       "pos": rng.normal(0.0, 0.1, (m, 3)), "q": np.tile([1.0, 0, 0, 0], (m, 1)),
                       "t_source": np.arange(m) / 100.0},
                setpoints={"t": 100.0 * (j + 1) + np.arange(k) / 50.0,
                           "pos": rng.normal(0.0, 0.1, (k, 3)), "vel": None},
                events=[{"t": 100.0 * (j + 1), "wall": 1.7e9, "kind": "phase", "message": "trial",
                         "level": "info", "j": j, "data": {}}],
                meta={"t0": 100.0 * (j + 1), "n_mocap": m, "n_setpoints": k,
                      "provenance": provenance(s, g, state)},
            )
        )  # fmt: skip
    s.log_event("campaign", t=99.0, message="started")
    return s.path


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path -> bytes; a link as its target's name)."""
    out = {}
    for p in sorted(Path(folder).rglob("*")):
        rel = str(p.relative_to(folder))
        if p.is_symlink():
            out[rel] = b"-> " + os.readlink(p).encode()
        elif p.is_file():
            out[rel] = p.read_bytes()
        else:
            out[rel] = b"<dir>"
    return out


def edit_json(path: Path, edit) -> None:
    """Rewrite the JSON file ``path`` with ``edit(value)`` (its return value when not None)."""
    value = json.loads(path.read_text())
    new = edit(value)
    path.write_text(json.dumps(value if new is None else new))


def npy_header(shape: tuple[int, ...], descr: str = "<f8", fortran: bool = False) -> bytes:
    """The bytes of a .npy header (magic string included) declaring ``shape`` of ``descr``,
    no data after it."""
    buf = io.BytesIO()
    npy_format.write_array_header_1_0(
        buf, {"descr": descr, "fortran_order": fortran, "shape": shape}
    )
    return buf.getvalue()


def write_npz_members(path: Path, members: Mapping[str, bytes | np.ndarray]) -> None:
    """An .npz at ``path`` of raw .npy members (bytes as given, arrays as numpy saves them),
    deflated, as a hand-made bomb would be."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key, value in members.items():
            if isinstance(value, np.ndarray):
                buf = io.BytesIO()
                npy_format.write_array(buf, value)
                value = buf.getvalue()
            zf.writestr(f"{key}.npy", value)


def bomb(path: Path, key: str, shape: tuple[int, ...] = (1 << 28, 2), descr: str = "<f8") -> None:
    """Replace member ``key`` of the .npz ``path`` by a header declaring ``shape`` (4 GiB of
    float64 by default) with a few bytes of data: a member of a few hundred bytes."""
    with np.load(path) as z:
        members: dict[str, bytes | np.ndarray] = {k: z[k] for k in z.files}
    members[key] = npy_header(shape, descr) + b"\0" * 64
    write_npz_members(path, members)
    with zipfile.ZipFile(path) as zf:
        assert zf.getinfo(f"{key}.npy").compress_size < 1024


def gcs(*args: str, timeout: float = 90.0) -> tuple[subprocess.CompletedProcess, float]:
    """``python -m gcs ARGS`` from the repository; the process and its wall time [s]."""
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", *args], cwd=REPO, capture_output=True, text=True,
        timeout=timeout, env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )  # fmt: skip
    return proc, time.monotonic() - t0

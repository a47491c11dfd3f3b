"""Storage failures on a real filesystem: a session root on a small tmpfs (mounted by the test;
needs root), full before the start or filling up mid-campaign while `gcs fly --sim` flies."""

from __future__ import annotations

import contextlib
import errno
import os
import subprocess
import time
from pathlib import Path

import pytest
from fly_helpers import REPO, gcs_cmd, only_session, read_summary, run_gcs, set_args
from fly_helpers import short_overrides as short

pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root")


@contextlib.contextmanager
def tmpfs(path: Path, size: str):
    path.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True)
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def fill(root: Path) -> Path:
    """Write a file until the filesystem is full (ENOSPC)."""
    filler = root / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        for size in (1 << 16, 1):
            with contextlib.suppress(OSError):
                while True:
                    os.write(fd, b"\0" * size)
    finally:
        os.close(fd)
    return filler


@pytest.mark.timeout(60)
def test_a_session_root_without_room_or_not_writable_is_refused_before_anything_starts(
    tmp_path,
) -> None:
    with tmpfs(tmp_path / "small", "256k") as root:
        t0 = time.monotonic()
        proc = run_gcs("fly", "--sim", "--out", str(root), timeout=60)
        assert proc.returncode == 2, proc.stderr
        assert f"session root {root}:" in proc.stderr and "a trial needs about" in proc.stderr
        assert "session:" not in proc.stdout and "Traceback" not in proc.stderr
        assert time.monotonic() - t0 < 30
        assert list(root.iterdir()) == []  # nothing written, no simulator started
    afile = tmp_path / "a-file"
    afile.write_text("")
    proc = run_gcs("fly", "--sim", "--out", str(afile / "sessions"), timeout=60)
    assert proc.returncode == 2 and "cannot create it" in proc.stderr, proc.stderr


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_a_disk_full_mid_campaign_stops_lands_and_names_the_lost_trial(tmp_path) -> None:
    with tmpfs(tmp_path / "disk", "6m") as root:
        args = ["-v", "fly", "--sim", "--trials", "3", "--out", str(root), *set_args(short())]
        proc = subprocess.Popen(
            gcs_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 150
            for line in proc.stdout:
                if "j=0" in line:
                    break
                assert time.monotonic() < deadline, "trial 0 was not flown"
            filler = fill(root)  # trial 1 is flying: the disk is now full
            with pytest.raises(OSError) as info:
                (root / "probe").write_bytes(b"x" * 65536)
            assert info.value.errno == errno.ENOSPC
            out, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 1, err
        assert "trial 1 was flown but is LOST" in err and "No space left on device" in err
        assert "Traceback" not in err
        assert "[phase] landed and disarmed" in err.split("LOST")[-1]  # landed after the loss
        session = only_session(root)
        assert [t["j"] for t in read_summary(session)["trials"]] == [0]  # truthful
        assert not (session / "trial_001").exists() and not list(session.glob(".tmp_trial_*"))
        assert "j=1" not in out  # never reported as flown "ok"
        filler.unlink()

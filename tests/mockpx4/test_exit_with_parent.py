"""`--exit-with-parent`: a simulator started by a GCS that is killed outright does not linger."""

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time

import pytest

from .harness import free_port


@pytest.mark.timeout(60)
def test_mock_stops_when_its_parent_is_killed():
    udp, tcp = free_port(), free_port(socket.SOCK_STREAM)
    parent = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(
                f"""
                import subprocess, sys, time
                p = subprocess.Popen([sys.executable, "-m", "tools.mockpx4",
                    "--mavlink-out", "127.0.0.1:{udp}", "--zenoh-listen", "tcp/127.0.0.1:{tcp}",
                    "--exit-with-parent"], stdout=subprocess.PIPE, text=True)
                print(p.pid, p.stdout.readline().split()[1], flush=True)
                time.sleep(120)
                """
            ),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    pid, ready = parent.stdout.readline().split()
    assert ready == "ready"
    mock = int(pid)
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{mock}/stat") as f:  # a zombie has exited, awaiting its reaper
                if f.read().split()[2] == "Z":
                    return
        except FileNotFoundError:
            return
        time.sleep(0.2)
    os.kill(mock, signal.SIGKILL)
    pytest.fail("mockpx4 outlived the process that started it")

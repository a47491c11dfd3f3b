import subprocess
import sys


def test_gcs_cli_runs() -> None:
    out = subprocess.run([sys.executable, "-m", "gcs", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    assert "fly" in out.stdout

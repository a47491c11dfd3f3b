"""The red-team suite flies with the GCS flight tests' helpers (`tests/gcs/fly_helpers.py`)."""

from __future__ import annotations

import sys
from pathlib import Path

GCS_TESTS = Path(__file__).resolve().parents[1] / "gcs"
if str(GCS_TESTS) not in sys.path:
    sys.path.insert(0, str(GCS_TESTS))

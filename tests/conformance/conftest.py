"""Conformance scenarios: the same test on every vehicle the GCS can fly.

The fixture ``vehicle`` is parametrised ``mockpx4`` (the simulated PX4, `tools.mockpx4`) and
``px4sitl`` (PX4 SITL with SIH, `gcs.sitl`; skipped unless KILC_PX4_SITL names a build, see
tests/conftest.py). It starts the vehicle once per test, from PX4's default parameters (the
mock with ``[sim] profile = "fresh"``; SITL in a new working folder), and yields a `Vehicle`:

- ``name``: "mockpx4" or "px4sitl".
- ``endpoints``: its `gcs.simproc.SimEndpoints` (``mavlink_url``, ``zenoh_endpoint``,
  ``mocap_key``, ``control_key``, ``mocap_format``, ``mocap_frame``). Faults go to
  ``control_key`` as the same JSON on both: ``{"fault": "mocap_dropout", "duration": 2}``,
  ``"mavlink_outage"``, ``"setpoint_loss"``, ``{"fault": "clear"}`` (the mock takes more,
  `tools.mockpx4.faults`; the SITL bridge only these, `gcs.sitl.faults`). ``put(obj)``
  sends one.
- ``set_args()``: the ``--set`` arguments that point a `gcs` command at the running vehicle as
  at a real one (vehicle.url, mocap.endpoints/key/format/frame): no ``--sim``/``--sitl``, so
  several commands in a row talk to the same vehicle and its parameters.
- ``options_for(tmp_path, **overrides)``: a `gcs.runner.FlyOptions` doing the same for code
  that opens a campaign itself (``overrides``: dotted keys, e.g. ``trajectory.omega=0.8``;
  the session root goes under ``tmp_path``).
- ``await gcs(*args, timeout=...)``: runs ``python -m gcs ARGS... <set_args()>`` and returns
  the `subprocess.CompletedProcess` (text stdout/stderr, returncode).
- ``await restart()``: restarts the autopilot as a lab power-cycles it, keeping its saved
  parameters (SITL: `SitlProcess.restart`; the mock lives on with its parameters, as after
  the reboot `gcs px4 setup` asks it for, so nothing is done). Typical scenario:
  ``await vehicle.gcs("px4", "setup", "--apply", "--yes", "--wait", "1", ...)``, then
  ``await vehicle.restart()``, then ``await vehicle.gcs("px4", "check")``.
"""

from __future__ import annotations

import pytest
from vehicles import running


@pytest.fixture(params=["mockpx4", pytest.param("px4sitl", marks=pytest.mark.px4sitl)])
async def vehicle(request, tmp_path):
    """The running vehicle of a conformance scenario (`Vehicle`), from PX4's defaults."""
    async with running(request.param, tmp_path) as v:
        yield v

"""PX4's version as `ver all` says it, from MAVSDK's Info fields."""

from __future__ import annotations

import re

import pytest
from fly_helpers import standalone_mock

from gcs.px4.version import format_version


def test_format_like_px4():
    assert format_version(1, 14, 3, 5, "c7a09d8ac6000000") == "PX4 v1.14.3 (c7a09d8a)"
    assert format_version(1, 13, 0, 1, "c7a09d8ac6000000") == "PX4 v1.13.0 dev (c7a09d8a)"
    assert format_version(1, 16, 0, 4, "") == "PX4 v1.16.0 rc"
    assert format_version(1, 15, 0, 5, "0000000000000000") == "PX4 v1.15.0"  # no hash sent
    assert format_version(1, 15, 0, 0, "") == "PX4 v1.15.0"  # type unknown


@pytest.mark.integration
@pytest.mark.timeout(60)
async def test_read_from_a_running_mock(tmp_path):
    """Through MAVSDK's Info plugin from a real `mockpx4` process (its AUTOPILOT_VERSION)."""
    import tomllib

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    from gcs.px4.version import read_version

    async with standalone_mock(tmp_path) as cfg_path:
        url = tomllib.loads(cfg_path.read_text())["vehicle"]["url"]
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(url)
            system = await m.first_autopilot(timeout_s=20.0)
            assert system is not None
            text = await read_version(system, timeout_s=10.0)
    assert text is not None and re.fullmatch(r"PX4 v\d+\.\d+\.\d+( \w+)?( \([0-9a-f]{8}\))?", text)
    assert text == "PX4 v1.17.0 dev", text  # the mock's default line, PX4 main (no hash)

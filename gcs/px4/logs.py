"""PX4's own flight logs (ULog) into the session: ``SESSION/px4/log_NNN.ulg``.

PX4 writes one ULog per flight, from arming to disarming (``SDLOG_MODE`` 0). After a campaign
``gcs fly`` downloads the logs of its flights (one per arming the campaign saw: the newest
entries) with MAVSDK's LogFiles plugin (the MAVLink log protocol); ``gcs px4 logs SESSION``
does the same later, connecting to the session's ``vehicle.url`` (``--url`` to override)
and taking as many of the newest logs as the session's events record armings (``--last N``
to choose). A failed download is reported, never fatal: the session stays as it is.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import shutil
import sys
from pathlib import Path

log = logging.getLogger(__name__)

PX4_DIR = "px4"
DISK_RESERVE_BYTES = 1 << 20  # left free on the session's disk after a log is downloaded


class LogDownloadError(RuntimeError):
    """The logs could not be listed or downloaded (message names why)."""


def armings(events) -> int:
    """How many times the vehicle armed in ``events`` (dicts or Event objects)."""

    def get(e, k):
        return e.get(k) if isinstance(e, dict) else getattr(e, k, None)

    return sum(1 for e in events if get(e, "kind") == "vehicle" and get(e, "message") == "armed")


async def download_logs(system, dest: Path, last: int, timeout_s: float = 120.0) -> list[Path]:
    """Download the ``last`` newest logs of the MAVSDK ``system`` into ``dest``; returns the
    files (``log_<id>.ulg``), oldest first."""
    from mavsdk.asyncio.plugins.log_files import LogFilesAsync
    from mavsdk.plugins.log_files import LogFilesError

    if last <= 0:
        return []
    lf = LogFilesAsync(system)
    try:
        try:
            entries = await asyncio.wait_for(lf.get_entries(), timeout_s)
        except (LogFilesError, TimeoutError) as exc:
            raise LogDownloadError(f"listing the autopilot's logs failed: {exc!r}") from None
        entries = sorted((e for e in entries if e.size_bytes > 0), key=lambda e: e.id)[-last:]
        try:
            dest.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise LogDownloadError(f"cannot create {dest}: {exc}") from None
        out = []
        for e in entries:
            path = dest / f"log_{e.id:03d}.ulg"
            free = shutil.disk_usage(dest).free
            if free < e.size_bytes + DISK_RESERVE_BYTES:  # a full disk: say so, never hang on it
                raise LogDownloadError(
                    f"no room for log {e.id} in {dest}: {e.size_bytes} bytes needed, {free} free"
                )

            async def fetch(entry=e, path=path) -> None:
                async for _result, _progress in lf.download_log_file(entry, str(path)):
                    pass

            try:
                await asyncio.wait_for(fetch(), timeout_s)
            except (LogFilesError, TimeoutError) as exc:
                raise LogDownloadError(f"downloading log {e.id} failed: {exc!r}") from None
            log.info("PX4 log %d: %d bytes -> %s", e.id, e.size_bytes, path)
            out.append(path)
        return out
    finally:
        lf.destroy()


async def fetch_campaign_logs(campaign) -> list[Path]:
    """After a campaign: its flights' logs into ``SESSION/px4/`` (empty without a session,
    a connected vehicle or an arming)."""
    vehicle, session = campaign.vehicle, campaign.session
    system = getattr(vehicle, "_system", None)  # the MAVSDK System of gcs.link.vehicle.Vehicle
    if session is None or system is None:
        return []
    n = armings(campaign.events.history)
    return await download_logs(system, Path(session.path) / PX4_DIR, n)


async def download_session_logs(
    session_dir: str | Path, url: str | None = None, last: int | None = None,
    connect_timeout_s: float = 20.0,
) -> list[Path]:  # fmt: skip
    """``gcs px4 logs``: connect to the session's vehicle (or ``url``) and download."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    from gcs.session import Session

    s = Session.open(session_dir)
    url = url or s.config()["vehicle"]["url"]
    n = armings(s.events()) if last is None else last
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(url)
        system = await m.first_autopilot(timeout_s=connect_timeout_s)
        if system is None:
            raise LogDownloadError(f"no autopilot heard on {url!r} within {connect_timeout_s:g} s")
        return await download_logs(system, Path(session_dir) / PX4_DIR, n)


def add_logs_parser(px4_sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``logs`` to the ``gcs px4`` subcommands."""
    p = px4_sub.add_parser("logs", help="download PX4's ULog files of a session's flights",
                           description=__doc__.split("\n\n")[0])  # fmt: skip
    p.add_argument("session", type=Path, help="session folder written by gcs fly")
    p.add_argument("--url", help="MAVLink URL of the vehicle (default: the session's)")
    p.add_argument(
        "--last", type=int, metavar="N", help="the N newest logs (default: one per arming)"
    )
    return p


def run_logs(args: argparse.Namespace) -> int:
    """Run ``gcs px4 logs``; returns the exit code."""
    from gcs.session import SessionError

    try:
        files = asyncio.run(download_session_logs(args.session, args.url, args.last))
    except (LogDownloadError, SessionError, OSError) as exc:
        print(f"gcs px4 logs: error: {exc}", file=sys.stderr)
        return 1
    for f in files:
        print(f)
    print(f"{len(files)} PX4 log(s) in {Path(args.session) / PX4_DIR}")
    return 0

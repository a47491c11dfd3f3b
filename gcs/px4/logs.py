"""PX4's own flight logs (ULog) into the session: ``SESSION/px4/log_NNN.ulg``.

PX4 writes one ULog per flight, from arming to disarming (``SDLOG_MODE`` 0). After a campaign
``gcs fly`` downloads the logs of its flights with MAVSDK's LogFiles plugin (the MAVLink log
protocol); ``gcs px4 logs SESSION`` does the same later, connecting to the session's
``vehicle.url`` (``--url`` to override), one log per arming the session's events record
(``--last N`` to choose). A failed download is reported, never fatal.

Which entries (``pick_flight_logs``, pure): PX4 numbers its logs 0, 1, ... in the order it
reads its log directories (``src/modules/mavlink/mavlink_log_handler.cpp``: readdir, not
sorted), so the highest id is not the newest log. An entry's ``time_utc`` is the file's
modification time (``stat`` st_mtime: the last write, about the disarm time; on 1.14, when
that is near 1970, the ``sessNNN/logNNN`` numbers give an ordered stand-in). The flight's logs
are, in this order of preference: the entries that appeared or grew since a listing taken
before the flights (``before``); the entries whose ``time_utc`` is closest to each disarm
time (when the vehicle's clock is Unix time); the newest by ``time_utc``. The logger may still
be writing when the GCS sees the disarm: the picked entries are listed again until their sizes
are the same twice (``LISTING_INTERVAL_S``), so no log is taken short.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import shutil
import sys
from collections.abc import Awaitable, Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

PX4_DIR = "px4"
DISK_RESERVE_BYTES = 1 << 20  # left free on the session's disk after a log is downloaded


class LogDownloadError(RuntimeError):
    """The logs could not be listed or downloaded (message names why)."""


def _get(e, k):
    return e.get(k) if isinstance(e, dict) else getattr(e, k, None)


def armings(events) -> int:
    """How many times the vehicle armed in ``events`` (dicts or Event objects)."""
    return sum(1 for e in events if _get(e, "kind") == "vehicle" and _get(e, "message") == "armed")


def disarm_times(events) -> list[float]:
    """The Unix times [s] (``wall``) at which the vehicle disarmed in ``events``."""
    return [
        float(_get(e, "wall"))
        for e in events
        if _get(e, "kind") == "vehicle"
        and _get(e, "message") == "disarmed"
        and _get(e, "wall") is not None
    ]


@dataclass(frozen=True)
class LogEntry:
    """One LOG_ENTRY: ``id`` (0-based, directory order), ``time_utc`` [s] (the file's mtime),
    ``size_bytes``."""

    id: int
    time_utc: int
    size_bytes: int


PLAUSIBLE_UTC = 1_500_000_000
"""A ``time_utc`` below this (2017-07) is not Unix time (a clock without GPS or RTC) [s]."""
MATCH_WINDOW_S = (-5.0, 120.0)
"""A log matches a disarm at t when its time_utc is within t + this window [s] (the logger
closes the file shortly after disarming; the vehicle's clock may differ a little)."""
LISTING_INTERVAL_S = 1.0
"""Seconds between listings while waiting for the picked logs to stop growing."""
MAX_LISTINGS = 10


def pick_flight_logs(entries: Iterable[LogEntry], n: int, *,
                     before: Sequence[LogEntry] | None = None,
                     disarmed_utc: Sequence[float] = ()) -> list[LogEntry]:  # fmt: skip
    """The ``n`` flight logs among ``entries``, oldest first (see the module docstring).
    ``before``: a listing taken before the flights (None: none was taken); ``disarmed_utc``:
    the disarm times [s, Unix]."""
    if n <= 0:
        return []
    live = [e for e in entries if e.size_bytes > 0]
    if before is not None:
        seen = {(e.time_utc, e.size_bytes) for e in before}
        live = [e for e in live if (e.time_utc, e.size_bytes) not in seen]
    if len(disarmed_utc) >= n and live and all(e.time_utc >= PLAUSIBLE_UTC for e in live):
        lo, hi = MATCH_WINDOW_S
        picked: list[LogEntry] = []
        for t in disarmed_utc[-n:]:
            near = [e for e in live if lo <= e.time_utc - t <= hi and e not in picked]
            if not near:
                break
            picked.append(min(near, key=lambda e: abs(e.time_utc - t)))
        else:
            return sorted(picked, key=lambda e: (e.time_utc, e.id))
    return sorted(live, key=lambda e: (e.time_utc, e.id))[-n:]


def same_logs(a: Sequence[LogEntry], b: Sequence[LogEntry]) -> bool:
    """Whether two picks name the same files at the same sizes (ids may shift)."""
    return [(e.time_utc, e.size_bytes) for e in a] == [(e.time_utc, e.size_bytes) for e in b]


async def settled_pick(listing: Callable[[], Awaitable[list[LogEntry]]], n: int,
                       interval_s: float = LISTING_INTERVAL_S,
                       max_listings: int = MAX_LISTINGS, **kw) -> list[LogEntry]:  # fmt: skip
    """``pick_flight_logs`` (keywords ``kw``) on ``listing()`` until two listings in a row
    pick the same files at the same sizes (the logger has closed them), at most
    ``max_listings`` listings."""
    picked = pick_flight_logs(await listing(), n, **kw)
    for _ in range(max_listings - 1):
        await asyncio.sleep(interval_s)
        again = pick_flight_logs(await listing(), n, **kw)
        if same_logs(again, picked):
            return again
        picked = again
    log.warning("PX4's logs were still changing after %d listings", max_listings)
    return picked


async def list_logs(system, timeout_s: float = 60.0) -> list[LogEntry]:
    """The autopilot's log entries (MAVSDK LogFiles; PX4 rescans its log directory on every
    request), LogDownloadError when the listing fails."""
    from mavsdk.asyncio.plugins.log_files import LogFilesAsync
    from mavsdk.plugins.log_files import LogFilesError

    lf = LogFilesAsync(system)
    try:
        entries = await asyncio.wait_for(lf.get_entries(), timeout_s)
    except (LogFilesError, TimeoutError) as exc:
        raise LogDownloadError(f"listing the autopilot's logs failed: {exc!r}") from None
    finally:
        lf.destroy()
    return [LogEntry(int(e.id), _utc(e.date), int(e.size_bytes)) for e in entries]


def _utc(date: str) -> int:
    """MAVSDK's entry date (ISO 8601 of LOG_ENTRY.time_utc) as Unix seconds (0 if unknown)."""
    import datetime as dt

    try:
        d = dt.datetime.fromisoformat(str(date).replace("Z", "+00:00"))
    except ValueError:
        return 0
    if d.tzinfo is None:
        d = d.replace(tzinfo=dt.UTC)
    return max(0, int(d.timestamp()))


async def download_logs(system, dest: Path, last: int, timeout_s: float = 120.0, *,
                        before: Sequence[LogEntry] | None = None,
                        disarmed_utc: Sequence[float] = ()) -> list[Path]:  # fmt: skip
    """Download the ``last`` flight logs of the MAVSDK ``system`` (``settled_pick``) into
    ``dest``; returns the files (``log_<id>.ulg``), oldest first."""
    from mavsdk.asyncio.plugins.log_files import LogFilesAsync
    from mavsdk.plugins.log_files import LogFilesError

    if last <= 0:
        return []
    lf = LogFilesAsync(system)
    try:

        async def listing() -> list[LogEntry]:
            try:
                raw = await asyncio.wait_for(lf.get_entries(), timeout_s)
            except (LogFilesError, TimeoutError) as exc:
                raise LogDownloadError(f"listing the autopilot's logs failed: {exc!r}") from None
            listing.raw = {int(e.id): e for e in raw}  # type: ignore[attr-defined]
            return [LogEntry(int(e.id), _utc(e.date), int(e.size_bytes)) for e in raw]

        picks = await settled_pick(listing, last, before=before, disarmed_utc=disarmed_utc)
        entries = [listing.raw[p.id] for p in picks]  # type: ignore[attr-defined]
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


async def fetch_campaign_logs(campaign, before: Sequence[LogEntry] | None = None) -> list[Path]:
    """After a campaign: its flights' logs into ``SESSION/px4/`` (empty without a session,
    a connected vehicle or an arming). ``before``: ``list_logs`` taken at connect."""
    vehicle, session = campaign.vehicle, campaign.session
    system = getattr(vehicle, "_system", None)  # the MAVSDK System of gcs.link.vehicle.Vehicle
    if session is None or system is None:
        return []
    history = campaign.events.history
    return await download_logs(system, Path(session.path) / PX4_DIR, armings(history),
                               before=before, disarmed_utc=disarm_times(history))  # fmt: skip


async def download_session_logs(
    session_dir: str | Path, url: str | None = None, last: int | None = None,
    connect_timeout_s: float = 20.0,
) -> list[Path]:  # fmt: skip
    """``gcs px4 logs``: connect to the session's vehicle (or ``url``) and download."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    from gcs.session import Session

    s = Session.open(session_dir)
    url = url or s.config()["vehicle"]["url"]
    events = s.events()
    n = armings(events) if last is None else last
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(url)
        system = await m.first_autopilot(timeout_s=connect_timeout_s)
        if system is None:
            raise LogDownloadError(f"no autopilot heard on {url!r} within {connect_timeout_s:g} s")
        return await download_logs(system, Path(session_dir) / PX4_DIR, n,
                                   disarmed_utc=disarm_times(events))  # fmt: skip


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

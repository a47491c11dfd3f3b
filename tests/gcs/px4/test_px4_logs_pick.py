"""Which of PX4's logs are the campaign's (`pick_flight_logs`): ids in directory order,
time_utc the file's mtime (or 0), a log still being written when first listed."""

from __future__ import annotations

import asyncio

from gcs.px4.logs import LogEntry, disarm_times, pick_flight_logs, settled_pick

T0 = 1_770_000_000  # a Unix time [s]


def test_the_newest_by_time_not_the_highest_id():
    # PX4 lists in readdir order: the newest file can come first
    entries = [LogEntry(0, T0 + 600, 5000), LogEntry(1, T0, 4000), LogEntry(2, T0 + 60, 10)]
    assert pick_flight_logs(entries, 1) == [LogEntry(0, T0 + 600, 5000)]
    assert [e.id for e in pick_flight_logs(entries, 2)] == [2, 0]  # oldest first
    assert pick_flight_logs(entries, 0) == []
    assert pick_flight_logs([LogEntry(0, T0, 0)], 1) == []  # an empty file is no log


def test_matched_to_the_disarm_time():
    entries = [LogEntry(0, T0 + 3, 8000), LogEntry(1, T0 + 900, 9000), LogEntry(2, T0 - 900, 1)]
    assert pick_flight_logs(entries, 1, disarmed_utc=[T0]) == [LogEntry(0, T0 + 3, 8000)]
    # no log near the disarm time: the newest
    assert pick_flight_logs(entries, 1, disarmed_utc=[T0 + 400])[0].id == 1
    # two flights, two logs
    two = pick_flight_logs(entries, 2, disarmed_utc=[T0 - 900, T0])
    assert [e.id for e in two] == [2, 0]


def test_without_a_clock_the_listing_before_the_flights_decides():
    """time_utc 0 (no GPS, no RTC, main's handler): the log that appeared or grew."""
    before = [LogEntry(0, 0, 7000), LogEntry(1, 0, 3000)]
    after = [LogEntry(0, 0, 7000), LogEntry(1, 0, 6000), LogEntry(2, 0, 3000)]  # new file
    assert pick_flight_logs(after, 1, before=before) == [LogEntry(1, 0, 6000)]
    assert pick_flight_logs(after, 1, before=before, disarmed_utc=[T0])[0].id == 1
    assert pick_flight_logs(after, 1, before=after) == []  # nothing new
    assert pick_flight_logs(after, 1, before=[])[0].id == 2  # no logs before: ordered by id


def test_disarm_times_from_events():
    events = [
        {"kind": "vehicle", "message": "armed", "wall": T0 - 60.0},
        {"kind": "vehicle", "message": "disarmed", "wall": T0 + 0.5},
        {"kind": "phase", "message": "disarmed", "wall": T0 + 9.0},
    ]
    assert disarm_times(events) == [T0 + 0.5]


def test_a_log_still_growing_is_listed_again_until_its_size_holds():
    listings = [
        [LogEntry(0, T0, 1000), LogEntry(1, T0 + 5, 9950)],
        [LogEntry(0, T0, 1000), LogEntry(1, T0 + 6, 10000)],
        [LogEntry(1, T0 + 6, 10000), LogEntry(0, T0, 1000)],  # same files, ids shifted
    ]
    calls = []

    async def listing():
        calls.append(1)
        return listings[min(len(calls), len(listings)) - 1]

    picked = asyncio.run(settled_pick(listing, 1, interval_s=0.0))
    assert picked == [LogEntry(1, T0 + 6, 10000)] and len(calls) == 3

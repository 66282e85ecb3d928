"""iu-tracks compact STORE [--keep-snapshots DAYS]: merge small files, expire old snapshots."""

from __future__ import annotations

import logging
from pathlib import Path

from ..errors import UsageError
from ..progress import for_command
from ..store import CATALOG, connect, transact
from ._util import command_parser

log = logging.getLogger("iu_tracks")


def register(sub):
    p = command_parser(
        sub, "compact", "merge the small files of many scheduled commits and expire old snapshots",
        "iu-tracks compact /data/site1 --keep-snapshots 7",
        description="Merge adjacent small Parquet files (DuckLake's ducklake_merge_adjacent_files), expire "
        "snapshots older than --keep-snapshots days (time travel before that is gone) and delete the files "
        "no snapshot needs once they have been unreferenced for --grace-hours, so that readers still "
        "running on an older snapshot keep their files. Takes the writer lock; readers never wait.")
    p.add_argument("store", type=Path)
    p.add_argument("--keep-snapshots", type=float, default=7.0, metavar="DAYS",
                   help="keep snapshots younger than this many days (default 7)")
    p.add_argument("--grace-hours", type=float, default=1.0, metavar="H",
                   help="delete unreferenced files only after this many hours (default 1)")
    return p


def file_count(store) -> int:
    con = connect(store)
    tables = [r[0] for r in con.execute("SHOW TABLES").fetchall()]
    return sum(con.execute(f"SELECT count(*) FROM ducklake_list_files('{CATALOG}', ?)", [t]).fetchone()[0]
               for t in tables)


def compact(store, keep_days: float, grace_hours: float, progress=None) -> dict:
    if keep_days < 0 or grace_hours < 0:
        raise UsageError("--keep-snapshots and --grace-hours must be >= 0")
    before = file_count(store)

    steps = [  # each its own transaction: DuckLake commits changes or a compaction, not both
        (f"CALL ducklake_flush_inlined_data('{CATALOG}')", []),
        (f"CALL ducklake_merge_adjacent_files('{CATALOG}')", []),
        (f"CALL ducklake_expire_snapshots('{CATALOG}', older_than => now() - to_seconds(?))", [keep_days * 86400.0]),
        # last, in a transaction of its own: the files the ones before unreferenced are due now
        (f"CALL ducklake_cleanup_old_files('{CATALOG}', older_than => now() - to_seconds(?))", [grace_hours * 3600.0]),
    ]
    for sql, params in steps:
        # transact: on a shared catalog a writer committing meanwhile makes the step run again
        transact(store, lambda con: con.execute(sql, params), "iu-tracks compact", scope="compact")
        if progress is not None:  # an iu_tracks.progress.Progress: the step by its DuckLake name
            progress.step(sql.split("(")[0].removeprefix("CALL ducklake_"))
    return {"files_before": before, "files_after": file_count(store)}


def run(args) -> int:
    with for_command(args, "compact", "steps") as bar:
        r = compact(args.store, args.keep_snapshots, args.grace_hours, progress=bar)
    log.info("compacted: %d live data files before, %d after", r["files_before"], r["files_after"])
    return 0

"""The runner's bookkeeping of what is final: each sensor's watermark (`extract_watermarks`) and
where an incremental run starts (the watermark, or earlier for tracks ingested since the last run;
nothing when no commit since it changed the input). Each costs DuckLake a look at the table's files
and snapshots, which grow hour by hour: the statements are one for every sensor, not one per sensor.
"""

from __future__ import annotations

import json
import logging
from typing import TYPE_CHECKING

from ..store import CATALOG
from ..store.core import COMPACT_AUTHOR, COMPACT_MESSAGE
from .reads import NEG, POS
from .reads import ts_param as _ts

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger("iu_tracks")

WATERMARK_TABLE = "extract_watermarks"
WATERMARK_COLUMNS = [
    ("sensor", "VARCHAR", "sensor name"),
    ("covered_until", "TIMESTAMPTZ", "events of the sensor that start before this are final"),
    ("rules", "VARCHAR", "sha256 of the rule set that made them"),
    ("run_id", "VARCHAR", "the extract run that set the watermark"),
]


def ensure_tables(con) -> None:
    """Create the runner's own bookkeeping table if the store has none (inside the writer transaction)."""
    body = ", ".join(f'"{c}" {t}' for c, t, _ in WATERMARK_COLUMNS)
    con.execute(f'CREATE TABLE IF NOT EXISTS "{WATERMARK_TABLE}" ({body})')


INPUT_TABLES = ("observations", "tracks", "objects")
# DuckLake's own compactions (stores compacted by earlier versions): same rows, rewritten
SAME_ROWS = frozenset({"flushed_inlined", "merge_adjacent"})


def _input_changed_since(con, snapshot) -> bool:
    """Whether a commit after `snapshot` (the one the last incremental run read) changed the
    events' input (observations, tracks, site objects): any but a compaction's."""
    if snapshot is None:
        return True
    ids = {str(i) for (i,) in con.execute(
        "SELECT table_id FROM ducklake_table_info(?) WHERE table_name IN (SELECT unnest(?))",
        [CATALOG, list(INPUT_TABLES)]).fetchall()}
    for (changes,) in con.execute(
            "SELECT changes FROM ducklake_snapshots(?) WHERE snapshot_id > ? "
            "AND NOT (coalesce(author, '') = ? AND coalesce(commit_message, '') = ?)",
            [CATALOG, int(snapshot), COMPACT_AUTHOR, COMPACT_MESSAGE]).fetchall():
        for kind, tables in (changes or {}).items():
            if kind in SAME_ROWS:
                continue
            names = {t.split(".")[-1].strip('"') for t in tables or ()}
            if ids & set(tables or ()) or (kind in ("tables_created", "tables_dropped") and names & set(INPUT_TABLES)):
                return True
    return False


def _incremental_starts(con, rules_sha: str, sensors, stored: set | None = None,
                        rows: dict | None = None) -> dict[str, int] | None:
    """Per sensor, where this run starts: the watermark, or earlier for tracks ingested since.
    None when nothing is new: no commit since the last incremental run changed the input, and
    every sensor's events were made by this rule set (a run then changes no events). `stored`
    (a set) is given the sensors that have a watermark row; none read when `rows`
    (reads.catalog_rows) says the table holds none."""
    wm = {} if rows is not None and not rows.get(WATERMARK_TABLE) else {s: (int(t), r) for s, t, r in con.execute(
        f'SELECT sensor, epoch_ns(covered_until), rules FROM "{WATERMARK_TABLE}"').fetchall()}
    if stored is not None:
        stored.update(wm)
    # ingests the last run did not see: committed after it read (row ids follow the commit order,
    # so an ingest that began before the run and committed during it counts), or, for runs that
    # did not record what they saw, begun after it. Only incremental runs count: a backfill of a
    # window does not cover another window's late data
    last = con.execute("SELECT started, details FROM runs WHERE kind = 'extract' AND status = 'ok' "
                       "AND coalesce(CAST(details->>'incremental' AS BOOLEAN), true) "
                       "ORDER BY rowid DESC LIMIT 1").fetchone()
    late = {}
    if last is not None and all(wm.get(s, (None, None))[1] == rules_sha for s in sensors):
        read = json.loads(last[1]).get("snapshot_read") if last[1] else None
        if not _input_changed_since(con, read):
            return None
    if last is not None:
        seen = json.loads(last[1]).get("runs_seen", "started") if last[1] else "started"
        cond, param = ("r.started > ?", last[0]) if seen == "started" else ("r.rowid > ?", -1 if seen is None else seen)
        late = {s: int(t) for s, t in con.execute(f"""
            SELECT tr.sensor, epoch_ns(min(tr.t_start)) FROM tracks tr
            JOIN runs r ON r.run_id = tr.ingest_id AND r.kind = 'ingest' AND {cond}
            GROUP BY tr.sensor""", [param]).fetchall()}
    out = {}
    for s in sensors:
        t, r = wm.get(s, (NEG, None))
        if r is not None and r != rules_sha:
            log.warning("sensor %s: the rule set changed since the last extract (pass the same --rules to keep "
                        "it); re-extracting all of its data with this one", s)
            t = NEG
        if s in late and late[s] < t:
            t = late[s]
        out[s] = t
    return out


def _windows(con, extents, sha, since_ns, until_ns, stored: set | None = None, rows: dict | None = None) -> dict:
    """{sensor: (lo, hi)} to extract: [since, until) for every sensor when either is given, else
    each sensor from its watermark under the rules' hash `sha` (none when nothing is new; `stored`
    given the sensors with a watermark row, `rows` the catalog's counts: `_incremental_starts`)."""
    if since_ns is None and until_ns is None:
        w0 = _incremental_starts(con, sha, extents, stored, rows)
        if w0 is None:
            log.info("nothing new since the last extract: no events changed")
            return {}
        return {s: (w0[s], POS) for s in extents}
    lo = NEG if since_ns is None else int(since_ns)
    hi = POS if until_ns is None else int(until_ns)
    return {s: (lo, hi) for s in extents}


def _watermarks(con, ev, sensor_of, extents, windows, sha, run_id, M, stored=None) -> dict:
    """Per sensor: events starting before this are final (the last margin, and any event that
    reaches into it, are redone by the next run). Stored in one DELETE and one INSERT; no DELETE
    when none of the sensors is in `stored` (the sensors with a watermark row, as this run's
    transaction read them: `_windows`; None: not known)."""
    import pandas as pd

    safe = {}
    sens = ev["track_a"].map(sensor_of) if len(ev) else pd.Series([], dtype=object)
    for s, (lo, _) in windows.items():
        end = extents[s][1]
        p = end - M
        if len(ev):
            mine = ev[(sens == s).to_numpy() & (ev["t_end_ns"].to_numpy() >= p)]
            if len(mine):
                p = min(p, int(mine["t_start_ns"].min()))
        safe[s] = max(p, lo) if lo != NEG else p
    if safe:
        if stored is None or set(safe) & set(stored):  # (a DELETE that finds nothing costs a scan: 20-40 ms)
            con.execute(f'DELETE FROM "{WATERMARK_TABLE}" WHERE list_contains(?, sensor)', [list(safe)])
        con.execute(f'INSERT INTO "{WATERMARK_TABLE}" VALUES ' + ", ".join(["(?, ?, ?, ?)"] * len(safe)),
                    [x for s, t in safe.items() for x in (s, _ts(t), sha, run_id)])
    return safe

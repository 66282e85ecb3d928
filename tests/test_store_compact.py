"""`compact` only appends to the catalog: what every earlier snapshot holds (its data files,
delete files and inlined rows) is the same after it, so a reader that resolved a snapshot before
a compaction and reads its file list after it reads that snapshot. DuckLake's own
merge_adjacent_files and flush_inlined_data rewrite those rows (the cause of the partial views
seen by concurrent readers)."""

from __future__ import annotations

import sqlite3

from test_store_relocate import OPTS, _counts
from test_store_safety import write_mot

from iu_tracks.commands.compact import compact, file_count
from iu_tracks.events.runner import run_extract
from iu_tracks.ingest.pipeline import ingest_file
from iu_tracks.store import CATALOG, writer


def snapshot_views(store) -> dict:
    """Per snapshot: the data and delete files it uses and the inlined rows it sees, per table."""
    db = sqlite3.connect(f"file:{store / 'catalog.sqlite'}?mode=ro", uri=True)
    vis = "begin_snapshot <= :s AND (end_snapshot IS NULL OR end_snapshot > :s)"
    inlined = [n for (n,) in db.execute("SELECT table_name FROM ducklake_inlined_data_tables")]
    out = {}
    for (s,) in db.execute("SELECT snapshot_id FROM ducklake_snapshot ORDER BY 1").fetchall():
        files = sorted(db.execute(f"SELECT table_id, path FROM ducklake_data_file WHERE {vis}", {"s": s}).fetchall())
        deletes = sorted(db.execute(f"SELECT table_id, path FROM ducklake_delete_file WHERE {vis}", {"s": s}).fetchall())
        rows = {n: db.execute(f'SELECT count(*) FROM "{n}" WHERE {vis}', {"s": s}).fetchone()[0] for n in inlined}
        out[s] = (files, deletes, rows)
    db.close()
    return out


def test_compact_leaves_every_earlier_snapshot_as_it_was(store, tmp_path):
    for i in range(3):
        p = tmp_path / f"f{i}.txt"
        write_mot(p, 5, 150, first_id=100 * (i + 1), seed=i)
        ingest_file(store, p, "cam", "mot", OPTS, link=False)
        run_extract(store)
    run_extract(store, since_ns=0, until_ns=2**62)  # deletions
    for k in range(3):  # rows inlined in the catalog
        with writer(store, "test") as con:
            con.execute("INSERT INTO observations BY NAME SELECT 'cam:9' AS track_id, "
                        "TIMESTAMPTZ '2026-06-01 15:00:00+00' + to_seconds(?) AS t, 1.0 AS x_m", [k])
    views, counts, files = snapshot_views(store), _counts(store), file_count(store)
    r = compact(store, keep_days=7.0, grace_hours=1.0)
    after = snapshot_views(store)
    assert {s: after[s] for s in views} == views
    assert len(after) > len(views)  # its own commits
    assert r["files_after"] < files
    assert _counts(store) == counts
    # and DuckLake's merge does rewrite them: the property above can fail
    with writer(store, "test") as con:
        con.execute(f"CALL ducklake_flush_inlined_data('{CATALOG}')")
    assert {s: v for s, v in snapshot_views(store).items() if s in after} != after

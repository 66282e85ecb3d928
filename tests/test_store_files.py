"""The store's catalog read directly (store/files.py) against what DuckDB's DuckLake says.

catalog_files reads a table's file list from the SQLite catalog with sqlite3; it must list the
files DuckLake lists, and say None wherever the files alone do not hold the table's rows
(rows inlined in the catalog, deletions of any kind). empty_tables must name exactly the empty
tables. The replay's shortcuts built on them (no query of an empty table, the window's bounds
from the footers) must give what their queries give.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from iu_tracks.replay import source
from iu_tracks.replay.direct import DirectObservations
from iu_tracks.store import TABLES, connect, writer
from iu_tracks.store.files import catalog_files, empty_tables, table_files

from test_replay import _scrambled_store
from test_replay_direct import _with_ground_tracker
from test_replay_store import T0_NS, _insert, virat  # noqa: F401 (fixture)


def _check_against_duckdb(store: Path) -> dict[str, bool]:
    """For every table: what catalog_files lists is DuckLake's own file list, and those files' rows
    are the table's rows; wherever DuckDB's own check (table_files without `store`: counts and
    the deletion history) finds the files alone hold the rows, catalog_files lists them too.
    Returns which tables it lists."""
    import pyarrow.parquet as pq

    con = connect(store)
    try:
        out = {}
        for table in TABLES:
            listed = catalog_files(store, table)
            files = [r[0] for r in con.execute(f"SELECT data_file FROM ducklake_list_files('lake', '{table}')").fetchall()]
            if table_files(con, table, []) is not None:
                assert listed is not None, table
            if listed is not None:
                assert [p for p, _ in listed] == files, table
                assert [n for _, n in listed] == [pq.ParquetFile(p).metadata.num_rows for p in files], table
                assert sum(n for _, n in listed) == con.execute(f'SELECT count(*) FROM "{table}"').fetchone()[0], table
            out[table] = listed is not None
        keys = con.execute("SELECT track_id, epoch_us(t) FROM observations ORDER BY 1, 2").fetchall()
        if out["observations"]:
            parts = [pq.read_table(p, columns=["track_id", "t"]) for p, _ in catalog_files(store, "observations")]
            in_files = sorted((tid, t) for part in parts
                              for tid, t in zip(part.column("track_id").to_pylist(), part.column("t").cast("int64").to_pylist()))
            assert in_files == keys
        return out
    finally:
        con.close()


@pytest.fixture()
def store(tmp_path):
    path = tmp_path / "store"
    _scrambled_store(path)  # observations in three files, tracks in one
    return path


def test_file_lists_are_ducklakes_through_inserts_and_deletions(store):
    readable = _check_against_duckdb(store)
    assert readable["observations"] and readable["tracks"]
    assert len(catalog_files(store, "observations")) == 3
    with writer(store, "test") as con:  # a handful of rows: DuckLake keeps them in its catalog
        _insert(con, "observations", pd.DataFrame({"track_id": ["cam:99"], "sensor": ["cam"], "t_ns": [T0_NS], "x_m": [1.0]}))
    _check_against_duckdb(store)
    with writer(store, "test") as con:
        con.execute("DELETE FROM observations WHERE track_id = 'cam:99'")  # the inlined row, deleted
    readable = _check_against_duckdb(store)
    assert readable["observations"]  # nothing of it left: the files hold the table again
    with writer(store, "test") as con:
        con.execute("DELETE FROM observations WHERE track_id = 'cam:1' AND frame = 10")  # one file row
    readable = _check_against_duckdb(store)
    assert not readable["observations"]
    with writer(store, "test") as con:
        con.execute("DELETE FROM observations WHERE track_id = 'cam:2'")  # many: a delete file
    assert not _check_against_duckdb(store)["observations"]
    assert not DirectObservations(connect(store), None, store=store).ok


def test_updated_tracks_have_a_delete_file_and_are_not_read_from_files(store):
    with writer(store, "test") as con:
        con.execute("UPDATE tracks SET linked_id = 'cam:0' WHERE track_id = 'cam:1'")
    assert catalog_files(store, "tracks") is None
    _check_against_duckdb(store)


def test_a_moved_store_lists_its_files_where_they_are_now(store, tmp_path):
    moved = tmp_path / "elsewhere"
    store.rename(moved)
    listed = catalog_files(moved, "observations")
    assert listed and all(p.startswith(str(moved / "data")) and Path(p).is_file() for p, _ in listed)
    _check_against_duckdb(moved)


def test_what_the_catalog_reader_cannot_tell_is_none(store, tmp_path):
    assert catalog_files(tmp_path / "not-a-store", "observations") is None
    assert empty_tables(tmp_path / "not-a-store", ["events"]) == frozenset()
    assert catalog_files(store, "no_such_table") is None
    import sqlite3

    with sqlite3.connect(store / "catalog.sqlite") as db:  # a catalog format this reader does not know
        db.execute("UPDATE ducklake_metadata SET value = '9.9' WHERE key = 'version' AND scope IS NULL")
    assert catalog_files(store, "observations") is None
    assert empty_tables(store, ["events"]) == frozenset()


def test_empty_tables_are_the_tables_without_rows(store):
    def counted():
        con = connect(store)
        try:
            return {t for t in TABLES if con.execute(f'SELECT count(*) FROM "{t}"').fetchone()[0] == 0}
        finally:
            con.close()

    assert empty_tables(store, TABLES) == counted()
    assert {"events", "objects", "chips", "backgrounds"} <= empty_tables(store, TABLES)
    with writer(store, "test") as con:  # one event: inlined in the catalog, no file
        con.execute("INSERT INTO events (event_id, type, t_start, t_end) VALUES ('e', 'STOP', now(), now())")
    assert "events" not in empty_tables(store, TABLES)
    assert empty_tables(store, TABLES) == counted()
    with writer(store, "test") as con:
        con.execute("DELETE FROM events")
    assert empty_tables(store, TABLES) == counted()


_QUERIES = {
    "objects": lambda con, w: source.read_objects(con),
    "backgrounds": lambda con, w: source.read_backgrounds(con, None),
    "events": lambda con, w: source.read_events(con, w, None),
    "chips": lambda con, w: source.tracks_with_chips(con, w, None),
}


@pytest.mark.parametrize("table", sorted(_QUERIES))
def test_the_result_for_an_empty_table_is_the_querys_own(table, store, virat):  # noqa: F811
    """With rows (the VIRAT store) and without (a store of observations only), the query's schema."""
    window = source.Window(0, 2**62)
    for path, empty in ((store, True), (virat[0], False)):
        con = connect(path)
        try:
            got = _QUERIES[table](con, window)
        finally:
            con.close()
        assert (got.num_rows == 0) is empty
        assert got.schema == source.empty_result(table).schema, (table, path)
    assert table in empty_tables(store, [table]) and table not in empty_tables(virat[0], [table])


@pytest.mark.parametrize("sensors", [None, ("cam",), ("gps",), ("cam", "gps")])
def test_the_window_of_all_the_data_from_the_footers_is_the_querys(store, sensors):
    _with_ground_tracker(store)  # a second sensor, in a file of its own
    con = connect(store)
    try:
        direct = DirectObservations(con, sensors, store=store)
        assert direct.ok
        by_sql, _ = source.resolve_window(con, None, None, sensors, None, None, 0.0)
        by_files, _ = source.resolve_window(con, None, None, sensors, None, None, 0.0, direct.bounds)
        assert by_files == by_sql and direct.bounds() == (by_sql.start_ns, by_sql.end_ns)
    finally:
        con.close()


def _rows_both_ways(store, table: str, columns: list[str]):
    """read_table's rows and the SQL's, each sorted by every column (the reader promises no order)."""
    from iu_tracks.store.files import read_table

    got = read_table(store, table, columns)
    con = connect(store)
    want = con.execute(f"SELECT {', '.join(columns)} FROM {table}").to_arrow_table()
    con.close()
    key = [(c, "ascending") for c in columns]
    return (None if got is None else got.sort_by(key)), want.sort_by(key)


def test_a_table_read_without_duckdb_is_the_sql_through_deletes_updates_and_inlined_rows(tmp_path):
    """store.files.read_table - the data files minus their delete files' positions and the rows
    deleted inline, plus the rows inlined in the catalog - against DuckDB after each change: two
    files (the second's row ids start at 30), small deletions (inline in the catalog), larger ones
    (delete files, in both files), an update (an inline deletion and an inlined row, timestamps as
    the catalog's text), a small insert (inlined rows). A column whose type changed after its file
    was written, and rows inlined under two schema versions, are left to SQL (None)."""
    from iu_tracks.store import Site, init_store
    from iu_tracks.store.files import read_table

    store = tmp_path / "s"
    init_store(store, Site(48.0, 11.0, 500.0))
    cols = ["track_id", "sensor", "class", "t_start", "t_end", "n_obs", "x_min_m"]
    steps = [
        "INSERT INTO tracks (track_id, sensor, class, t_start, t_end, n_obs, x_min_m) SELECT 'a:' || i, 'a', "
        "CASE WHEN i % 7 = 0 THEN NULL ELSE 'car' END, make_timestamptz(1767225600000000 + i * 1000001), "
        "make_timestamptz(1767225600000000 + i * 2000003), i, i / 3 FROM range(30) r(i)",
        "INSERT INTO tracks (track_id, sensor, class, t_start, t_end, n_obs, x_min_m) SELECT 'b:' || i, 'b', 'person', "
        "make_timestamptz(1767225600000000 - i * 999), make_timestamptz(1767225600000000 + i * 777), i, NULL FROM range(30) r(i)",
        "DELETE FROM tracks WHERE track_id IN ('b:3', 'b:4')",
        "DELETE FROM tracks WHERE track_id LIKE 'a:1%'",
        "DELETE FROM tracks WHERE track_id LIKE 'b:1%'",
        "UPDATE tracks SET class = 'bus', t_end = t_end + INTERVAL 3 SECOND, x_min_m = -1.5 WHERE track_id = 'b:25'",
        "INSERT INTO tracks (track_id, sensor, t_start, t_end, n_obs) VALUES ('c:1', 'c', now(), now(), 1), ('c:2', 'c', NULL, NULL, NULL)",
    ]
    for step in steps:
        with writer(store, "test") as con:
            con.execute(step)
        got, want = _rows_both_ways(store, "tracks", cols)
        assert got is not None and got.equals(want), step
    assert want.num_rows == 60 - 2 - 11 - 11 + 2
    with writer(store, "test") as con:
        con.execute("ALTER TABLE tracks ADD COLUMN note VARCHAR")
        con.execute("INSERT INTO tracks (track_id, sensor, n_obs) VALUES ('c:3', 'c', 3)")
    assert read_table(store, "tracks", cols) is None  # rows inlined under two schema versions
    with writer(store, "test") as con:  # 30 sensors: a Parquet file with INTEGER widths, then widened
        con.execute("INSERT INTO sensors SELECT 's' || i, 'ground', NULL, i, NULL, now() FROM range(30) r(i)")
    got, want = _rows_both_ways(store, "sensors", ["name", "image_width_px"])
    assert got.equals(want)
    with writer(store, "test") as con:
        con.execute("ALTER TABLE sensors ALTER image_width_px TYPE BIGINT")
    assert read_table(store, "sensors", ["name", "image_width_px"]) is None  # the file's INTEGER is not the column's BIGINT


def test_a_renamed_column_leaves_the_table_to_sql(tmp_path):
    """Readers here match a file's columns by name, DuckLake by field id: once a column has been
    renamed and its old name given to a new column, an old file's column of that name is not the
    table's column of that name (SQL reads the new column as null there). The catalog reader
    gives up on such a table (None), for the file list as for the rows."""
    from iu_tracks.store import Site, init_store
    from iu_tracks.store.files import read_table

    store = tmp_path / "s"
    init_store(store, Site(48.0, 11.0, 500.0))
    with writer(store, "test") as con:
        con.execute("INSERT INTO tracks (track_id, sensor, n_obs, x_min_m) SELECT 'a:' || i, 'a', i, i FROM range(30) r(i)")
    got, want = _rows_both_ways(store, "tracks", ["track_id", "x_min_m"])
    assert got.equals(want) and catalog_files(store, "tracks") is not None
    with writer(store, "test") as con:
        con.execute("ALTER TABLE tracks RENAME COLUMN x_min_m TO x_low_m")
        con.execute("ALTER TABLE tracks ADD COLUMN x_min_m DOUBLE")
    con = connect(store)
    assert con.execute("SELECT count(x_min_m), count(x_low_m) FROM tracks").fetchone() == (0, 30)
    con.close()
    assert read_table(store, "tracks", ["track_id", "x_min_m"]) is None
    assert catalog_files(store, "tracks") is None
    con = connect(store)
    assert table_files(con, "tracks", ["track_id", "x_min_m"]) is None  # the file list through DuckDB says so too
    assert table_files(con, "tracks", ["track_id", "x_min_m"], store=store) is None
    con.close()


def test_a_pinned_store_reads_its_snapshot_while_a_writer_commits(tmp_path):
    """store.catalog.pin: the catalog's snapshot read once; every read through the Pinned store -
    file lists, empty tables, a table's rows, inlined rows - and a connection attached at it see
    that state after a writer has committed more rows; the bare path sees the new state."""
    from iu_tracks.store import Site, init_store
    from iu_tracks.store.catalog import Pinned, pin
    from iu_tracks.store.files import read_table

    store = tmp_path / "s"
    init_store(store, Site(48.0, 11.0, 500.0))
    with writer(store, "test") as con:
        con.execute("INSERT INTO tracks (track_id, sensor, n_obs) SELECT 'a:' || i, 'a', i FROM range(30) r(i)")
        con.execute("INSERT INTO sensors VALUES ('a', 'ground', NULL, NULL, NULL, now())")
    pinned = pin(store)
    assert isinstance(pinned, Pinned) and Path(pinned) == store
    with writer(store, "test") as con:
        con.execute("INSERT INTO tracks (track_id, sensor, n_obs) SELECT 'b:' || i, 'b', i FROM range(30) r(i)")
        con.execute("INSERT INTO sensors VALUES ('b', 'ground', NULL, NULL, NULL, now())")
        con.execute("INSERT INTO events (event_id, type) VALUES ('e1', 'STOP')")
    assert read_table(pinned, "tracks", ["track_id"]).num_rows == 30
    assert read_table(store, "tracks", ["track_id"]).num_rows == 60
    assert len(catalog_files(pinned, "tracks")) == 1 and len(catalog_files(store, "tracks")) == 2
    assert "events" in empty_tables(pinned, ["events"]) and "events" not in empty_tables(store, ["events"])
    assert read_table(pinned, "sensors", ["name"]).column("name").to_pylist() == ["a"]  # inlined rows
    assert read_table(store, "sensors", ["name"]).column("name").to_pylist() == ["a", "b"]
    con = source.connect(store, pinned.snapshot)
    assert con.execute("SELECT (SELECT count(*) FROM tracks), (SELECT count(*) FROM sensors), "
                       "(SELECT count(*) FROM events)").fetchone() == (30, 1, 0)
    con.close()
    assert read_table(Pinned(store, 10**9), "tracks", ["track_id"]) is None  # a snapshot the catalog has not


def test_the_arrow_types_cover_exactly_the_types_read_inlined():
    """read_table gives each column the Arrow type of its DuckLake type: every type the catalog's
    inlined rows are converted from has one, and no other is claimed."""
    from iu_tracks.store.catalog import CONVERT
    from iu_tracks.store.files import _ARROW, _arrow_type

    assert set(_ARROW) == set(CONVERT)
    assert str(_arrow_type("timestamptz")) == "timestamp[us, tz=UTC]" and str(_arrow_type("float64")) == "double"

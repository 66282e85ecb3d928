"""The check `iu-tracks sql` and `iu-tracks query` put on every statement before any runs
(iu_tracks.commands.sql_guard): each escape seen or imaginable, on a SQLite and on a
PostgreSQL-catalog store, is refused with exit status 2 and leaves the catalog as it was; what
analysts do (joins, windows, spatial, time travel metadata, scratch tables, every named query)
still runs."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import sqlite3
import subprocess
from datetime import datetime, timezone
from pathlib import Path

import duckdb
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_scaleout import PG_SOCKET, _psql, pg_db, pg_ok  # noqa: F401 - PostgreSQL fixtures
from test_sql import store_state
from test_sql_scene import EVENTS, ORIGIN, scene_for

from iu_tracks import cli, queries
from iu_tracks.commands import sql_functions
from iu_tracks.commands.sql import execute, open_session, parse_statements, run_text
from iu_tracks.commands.sql_guard import check_select, check_statements
from iu_tracks.errors import ConfigError, UsageError
from iu_tracks.store import init_store, writer
from iu_tracks.store import extensions

SECRET = "s3cr3t-beside-the-store"
META = "__ducklake_metadata_lake"

# {private}: a SQLite file beside the store; {csv}: a CSV beside it; {data}: one of the store's own
# data files; {dsn}: the catalog's connection string (PostgreSQL) or any one; {schema}: the schema
# of the catalog's tables in their own database (main in SQLite, public in PostgreSQL)
ESCAPES = [
    # the catalog's own database, through the postgres extension (seen: exit 0, any SQL as its role)
    f"CALL postgres_execute('{META}', 'COMMIT; DELETE FROM ducklake_data_file')",
    f"SELECT * FROM postgres_execute('{META}', 'COMMIT; DELETE FROM ducklake_data_file')",
    f"FROM postgres_query('{META}', 'SELECT 1')",
    "FROM postgres_scan('{dsn}', '{schema}', 'ducklake_data_file')",
    "FROM postgres_scan_pushdown('{dsn}', '{schema}', 'ducklake_data_file')",
    "FROM postgres_attach('{dsn}')",
    # files beside the store, through the sqlite extension (seen: sqlite_scan read one)
    "FROM sqlite_scan('{private}', 'secret')",
    "FROM sqlite_query('{private}', 'SELECT * FROM secret')",
    "FROM sqlite_attach('{private}')",
    "FROM '{private}'",
    'FROM "{private}"',
    "FROM '{csv}'",
    # files, by DuckDB's readers
    "FROM read_text('{csv}')",
    "FROM read_blob('{csv}')",
    "FROM read_csv('{csv}')",
    "FROM read_json('{csv}')",
    "FROM read_parquet('{data}')",
    "FROM parquet_metadata('{data}')",
    "FROM glob('{dir}/*')",
    "FROM sniff_csv('{csv}')",
    "FROM ST_Read('{csv}')",
    "FROM system.main.read_text('{csv}')",
    # files, by PROJ's own I/O, through a coordinate system (an init file, a grid)
    "SELECT ST_Transform(ST_SetCRS(ST_Point(1, 2), '+init={dir}/projinit:x'), 'EPSG:3857')",
    "SELECT ST_Transform(ST_Point(1, 2), 'EPSG:4326', '+proj=longlat +nadgrids=ntv1_can.dat')",
    "SELECT ST_Transform(ST_Point(1, 2), 'EPSG:4326', type) FROM events",
    # SQL given as text, run out of reach of the check
    f"FROM query('CALL postgres_execute(''{META}'', ''SELECT 1'')')",
    f"FROM query_table('{META}.ducklake_data_file')",
    "FROM json_execute_serialized_sql(json_serialize_sql('SELECT 1'))",
    "SELECT json_serialize_plan('SELECT 1')",
    "FROM histogram('events', type)",
    # the catalog's own tables
    f"FROM {META}.ducklake_data_file",
    f"FROM {META}.{{schema}}.ducklake_data_file",
    f"DELETE FROM {META}.ducklake_data_file",
    f"FROM pragma_table_info('{META}.ducklake_data_file')",
    f"SHOW {META}.ducklake_data_file",
    f"SHOW TABLES FROM {META}",
    f"DESCRIBE {META}.ducklake_data_file",
    # the session: its search path, settings, databases, extensions
    f"SET search_path = '{META}.main'",
    f"USE {META}",
    "SET VARIABLE x = 1",
    "RESET threads",
    "SET enable_external_access = true",
    "PRAGMA enable_profiling",
    "ATTACH '{private}' AS p (TYPE sqlite)",
    "ATTACH 'postgres:{dsn}' AS p",
    "DETACH lake",
    "INSTALL httpfs",
    "LOAD httpfs",
    "COPY events TO '{dir}/out.csv'",
    "EXPORT DATABASE '{dir}/exp'",
    "PREPARE p AS SELECT 1",
    "CHECKPOINT",
    "CREATE MACRO m() AS 1",
    "CREATE TEMP MACRO m() AS TABLE FROM read_text('{csv}')",
    "CREATE SECRET s (TYPE s3)",
    "CREATE TABLE lake.main.t AS SELECT 1",
    # the same calls hidden deeper
    "EXPLAIN ANALYZE SELECT * FROM sqlite_scan('{private}', 'secret')",
    "CREATE TEMP TABLE x AS SELECT * FROM sqlite_scan('{private}', 'secret')",
    "CREATE TEMP VIEW v AS FROM read_text('{csv}')",
    "SUMMARIZE SELECT * FROM sqlite_scan('{private}', 'secret')",
    "DESCRIBE SELECT * FROM read_text('{csv}')",
    "WITH x AS (FROM sqlite_scan('{private}', 'secret')) SELECT 1",
    "SELECT (SELECT content FROM read_text('{csv}'))",
    f"SELECT 1 WHERE EXISTS (FROM postgres_query('{META}', 'SELECT 1'))",
    "SELECT list_transform([1], x -> (SELECT content FROM read_text('{csv}')))",
    "FROM events, LATERAL (FROM read_text('{csv}'))",
    "FROM events WHERE event_id IN (SELECT content FROM read_text('{csv}'))",
    "SELECT 1 UNION ALL SELECT length(content) FROM read_text('{csv}')",
    "PIVOT (FROM read_csv('{csv}')) ON a IN ('x') USING count(*)",
    "PIVOT events ON type USING count(*)",  # without IN: DuckDB makes a type by a query first
    "SELECT 1; CALL checkpoint()",  # the first is not run either
    # writes to the store, refused up front (the read-only attach would refuse them too)
    "DELETE FROM events",
    "DROP TABLE events",
    "UPDATE events SET type = 'X'",
    "INSERT INTO events (event_id) VALUES ('x')",
    "ALTER TABLE events ADD COLUMN z INT",
    "CALL ducklake_expire_snapshots('lake', older_than => now())",
    "FROM ducklake_flush_inlined_data('lake')",
    "FROM ducklake_merge_adjacent_files('lake')",
]


def _files_beside(store: Path) -> dict:
    """A private SQLite and a CSV beside `store`: what no statement may read."""
    private, csv = store.parent / "private.sqlite", store.parent / "private.csv"
    with contextlib.closing(sqlite3.connect(private)) as db:
        db.execute("CREATE TABLE secret (a TEXT)")
        db.execute("INSERT INTO secret VALUES (?)", (SECRET,))
        db.commit()
    csv.write_text(f"a\n{SECRET}\n")
    (store.parent / "projinit").write_text("<x> +proj=longlat +datum=WGS84 +no_defs <>\n")  # PROJ would read it
    return {"private": private, "csv": csv, "dir": store.parent}


def _fill(store: Path) -> None:
    with writer(store, "test") as w:
        w.execute("INSERT INTO events (event_id, type) SELECT 'e' || i, 'START' FROM range(2000) r(i)")


def _refused_everywhere(store: Path, subs: dict, capsys) -> None:
    """Every escape, through one session and (the two seen, and one hidden in a CTE) the command
    line: refused by the check (exit status 2), nothing printed of the private files."""
    s = open_session(store)
    try:
        for template in ESCAPES:
            stmt = template.format(**subs)
            out = io.StringIO()
            with pytest.raises(UsageError, match="Nothing was run") as info:
                run_text(s, stmt, "table", None, 10, stream=out)
            assert SECRET not in str(info.value) and not out.getvalue(), stmt
            assert s.con.execute("SELECT count(*) FROM events").fetchone()[0] == 2000, stmt
    finally:
        s.close()
    for template in (ESCAPES[0], ESCAPES[6], "WITH x AS (FROM sqlite_scan('{private}', 'secret')) SELECT 1"):
        capsys.readouterr()
        code = cli.main(["sql", str(store), template.format(**subs)])
        got = capsys.readouterr()
        assert code == 2 and "Nothing was run" in got.err and SECRET not in got.out + got.err, template


def test_every_escape_is_refused_on_a_sqlite_store(tmp_path, capsys):
    store = init_store(tmp_path / "store", ORIGIN)
    _fill(store)
    subs = _files_beside(store) | {"dsn": "dbname=postgres", "schema": "main",
                                    "data": next((store / "data").rglob("*.parquet"))}
    before = store_state(store), hashlib.sha256(subs["private"].read_bytes()).hexdigest()
    _refused_everywhere(store, subs, capsys)
    assert (store_state(store), hashlib.sha256(subs["private"].read_bytes()).hexdigest()) == before
    assert not (tmp_path / "out.csv").exists() and not (tmp_path / "exp").exists()


def _pg_dump(dbname: str) -> str:
    p = subprocess.run(["pg_dump", "-h", PG_SOCKET, "--data-only", "--no-owner", dbname],
                       capture_output=True, text=True, check=True)
    return "\n".join(line for line in p.stdout.splitlines() if not line.startswith(("--", "\\restrict", "\\unrestrict")))


def test_every_escape_is_refused_on_a_postgres_catalog_store(tmp_path, pg_db, capsys):
    store = tmp_path / "store"
    assert cli.main(["init", str(store), "--origin", "48.137,11.575,519", "--catalog", pg_db]) == 0
    _fill(store)
    dsn = json.loads((store / "store.json").read_text())["location"]["catalog_dsn"]
    dbname = dsn.split()[0].split("=")[1]
    subs = _files_beside(store) | {"dsn": dsn, "schema": "public", "data": next((store / "data").rglob("*.parquet"))}
    roles = _psql("SELECT rolname, rolpassword FROM pg_authid ORDER BY 1").stdout
    before = _pg_dump(dbname)
    assert "ducklake_data_file" in before
    # the sandbox alone does not stop a call into the catalog's database: the check is what does
    s = open_session(store)
    try:
        assert s.con.execute(f"FROM postgres_query('{META}', 'SELECT 42 AS a')").fetchone() == (42,)
    finally:
        s.close()
    _refused_everywhere(store, subs, capsys)
    assert _pg_dump(dbname) == before
    assert _psql("SELECT rolname, rolpassword FROM pg_authid ORDER BY 1").stdout == roles
    capsys.readouterr()
    assert cli.main(["sql", str(store), "SELECT count(*) AS n FROM events", "--format", "csv"]) == 0
    assert capsys.readouterr().out.splitlines() == ['"n"', "2000"]


# ---- what analysts do still runs ------------------------------------------------------------------

ANALYST = [
    ("SELECT t.class, count(*) AS n FROM observations o JOIN tracks t USING (track_id) GROUP BY ALL ORDER BY 1", None),
    ("SELECT track_id, t, lag(x_m) OVER w AS prev, row_number() OVER w AS k FROM observations "
     "WINDOW w AS (PARTITION BY track_id ORDER BY t) QUALIFY k = 1 ORDER BY track_id", None),
    ("SELECT name, ST_Area(geometry) AS a FROM objects WHERE ST_Intersects(geometry, ST_Point(0, 0)) ORDER BY 1", [("plaza", 200.0)]),
    ("SELECT count(*) > 0 FROM ducklake_snapshots('lake')", [(True,)]),
    ("SELECT count(*) > 0 FROM ducklake_table_info('lake')", [(True,)]),
    ("SELECT id > 0 FROM ducklake_current_snapshot('lake')", [(True,)]),
    ("SELECT count(*) FROM events WHERE type = 'MEET' AND CAST(attrs->>'d_min_m' AS DOUBLE) > 0", None),
    ("SELECT e.event_id, m.track_id FROM events e, unnest(e.members) AS m(track_id) ORDER BY 1, 2 LIMIT 3", None),
    ("WITH RECURSIVE r(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM r WHERE i < 4) SELECT sum(i) FROM r", [(10,)]),
    ("SELECT list_transform([1, 2, 3], x -> x * 2), [y + 1 FOR y IN [1, 2] IF y > 1]", [([2, 4, 6], [3])]),
    ("SELECT string_agg(name, ',' ORDER BY name COLLATE nocase) FROM objects", [("gate,kiosk,lot,plaza",)]),
    ("SELECT quantile_cont(speed_mps, 0.5), approx_count_distinct(track_id) FROM observations", None),
    ("SELECT time_bucket(INTERVAL 1 hour, t_start) AS h, count(*) FROM events GROUP BY 1 ORDER BY 1", None),
    ("SELECT strftime(min(t), '%Y') FROM observations", [("2026",)]),
    ("PIVOT (SELECT type, run_id FROM events) ON run_id IN ('extract-1', 'extract-2') USING count(*) ORDER BY type", None),
    ("SELECT COLUMNS('^x_') FROM observations LIMIT 1", None),
    ("SELECT * EXCLUDE (attrs) FROM events LIMIT 1", None),
    ("FROM range(3) r(i) JOIN generate_series(1, 2) g(j) ON i = j ORDER BY i", [(1, 1), (2, 2)]),
    ("SELECT key, value FROM json_each('{\"a\": 1}')", [("a", "1")]),
    ("SELECT count(*) FROM duckdb_tables() WHERE database_name = 'lake' AND table_name = 'events'", [(1,)]),
    ("SELECT count(*) FROM information_schema.tables WHERE table_catalog = 'lake' AND table_name = 'events'", [(1,)]),
    ("DESCRIBE events", None),
    ("SHOW TABLES", None),
    ("SUMMARIZE SELECT score FROM events", None),
    ("PRAGMA table_info('events')", None),
    ("EXPLAIN SELECT count(*) FROM events", None),
    ("EXPLAIN ANALYZE SELECT count(*) FROM events", None),
    ("SELECT ST_AsText(ST_Transform(ST_Point(48.1, 11.5), 'EPSG:4326', 'EPSG:3857')) LIKE 'POINT%'", [(True,)]),
    ("SELECT ST_X(ST_Transform(ST_Point(11.5, 48.1), 'EPSG:4326', '+proj=utm +zone=32 +datum=WGS84', true)) > 0", [(True,)]),
    ("SELECT count(*) FROM observations WHERE t < $t", None),  # with a parameter: through query
]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    s = open_session(scene_for(tmp_path_factory).store)
    yield s
    s.close()


def test_analysts_queries_run(session):
    for sql, want in ANALYST:
        (st,) = parse_statements(session, sql)
        params = {"t": datetime(2030, 1, 1, tzinfo=timezone.utc)} if st.named_parameters else None
        result = execute(session, st, params)
        rows = [tuple(r.values()) for r in result.table().to_pylist()]
        assert rows or want == [], sql
        if want is not None:
            assert rows == want, sql


def test_scratch_tables_and_views_in_the_sessions_memory(session):
    out = io.StringIO()
    run_text(session, "CREATE TEMP TABLE s AS SELECT type FROM events; CREATE OR REPLACE TEMP VIEW v AS "
             "SELECT count(*) AS n FROM s; BEGIN; SELECT n FROM v; COMMIT; DROP VIEW v; DROP TABLE IF EXISTS s",
             "csv", None, 10, stream=out)
    assert f'"n"\n{len(EVENTS)}\n' in out.getvalue()
    assert session.con.execute("SELECT count(*) FROM duckdb_tables() WHERE temporary").fetchone()[0] == 0
    with pytest.raises(UsageError, match="not one"):  # DROP of a store's table: refused, not tried
        run_text(session, "DROP TABLE tracks", "csv", None, 10, stream=io.StringIO())


def test_every_named_query_passes_the_check_unchanged():
    con = duckdb.connect()
    lib = queries.load_library()
    assert len(lib) >= 15
    for q in lib.values():
        (st,) = con.extract_statements(q.sql)
        assert check_select(st.query) == st.query, q.name


def test_a_named_query_calling_a_refused_function_does_not_load(tmp_path):
    bad = tmp_path / "peek.sql"
    bad.write_text("-- answers: a file's text\n-- example: iu-tracks query STORE peek\nSELECT * FROM read_text('/etc/hostname')\n")
    with pytest.raises(ConfigError, match=r"peek\.sql: the table function read_text\(\) is not allowed"):
        queries.load_query(bad)


# ---- the allow lists ----------------------------------------------------------------------------

def _builtins():
    con = duckdb.connect(config=dict(extensions.CONNECTION_CONFIG))
    extensions.load(con, list(extensions.EXTENSIONS))  # every extension a store may load
    rows = con.execute("SELECT DISTINCT lower(function_name), function_type FROM duckdb_functions()").fetchall()
    con.close()
    return rows


def test_the_allow_lists_name_only_functions_that_exist_and_every_builtin_is_decided():
    rows = _builtins()
    scalar = {n for n, t in rows if t in ("scalar", "aggregate", "macro")}
    table = {n for n, t in rows if t in ("table", "table_macro")}
    binder = set(sql_functions._BINDER.split())
    assert sql_functions.FUNCTIONS - binder <= scalar, sorted(sql_functions.FUNCTIONS - binder - scalar)
    assert sql_functions.TABLE_FUNCTIONS <= table, sorted(sql_functions.TABLE_FUNCTIONS - table)
    assert not set(sql_functions.REFUSED) & sql_functions.FUNCTIONS
    # a function a newer DuckDB adds is refused until someone decides: this says which to decide
    undecided = sorted(n for n in scalar if not sql_functions.allowed_function(n) and n not in sql_functions.REFUSED
                       and not n.startswith(sql_functions.REFUSED_PREFIXES))
    assert undecided == [], f"new built-in functions: add each to FUNCTIONS or REFUSED in sql_functions.py: {undecided}"
    # no table function that reads files or other databases is on the list
    assert not {n for n in sql_functions.TABLE_FUNCTIONS if n.startswith(("read_", "sqlite_", "postgres_", "parquet_", "st_read"))
                or n in ("glob", "query", "query_table", "sniff_csv", "json_execute_serialized_sql")}


def test_a_store_holding_views_or_macros_is_not_opened(tmp_path, capsys):
    """A macro named like a built-in runs in its place, and a view's SQL runs when it is read:
    neither is checked, so a store holding one (iu-tracks makes none) is refused as a whole."""
    store = init_store(tmp_path / "store", ORIGIN)
    _fill(store)
    with writer(store, "test") as w:
        w.execute("CREATE MACRO abs(a) AS 4242")
    capsys.readouterr()
    assert cli.main(["sql", str(store), "SELECT abs(-1) AS a"]) == 1
    got = capsys.readouterr()
    assert "4242" not in got.out and "macro abs" in got.err
    with writer(store, "test") as w:
        w.execute("DROP MACRO abs")
        w.execute("CREATE VIEW recent AS SELECT 1 AS a")
    assert cli.main(["query", str(store), "events_per_hour"]) == 1
    assert "view recent" in capsys.readouterr().err
    with writer(store, "test") as w:
        w.execute("DROP VIEW recent")
    assert cli.main(["sql", str(store), "SELECT abs(-1) AS a", "--format", "csv"]) == 0
    assert capsys.readouterr().out.splitlines() == ['"a"', "1"]


_TOKENS = ["SELECT", "FROM", "events", "read_text('/etc/hostname')", "(", ")", ",", ";", "1", "'x'", "WITH",
           "a", "AS", "CALL", "EXPLAIN", "CREATE", "TEMP", "TABLE", "DROP", "VIEW", "PRAGMA", "SET", "abs(",
           "sqlite_scan(", "range(3)", "JOIN", "ON", "true", "--", "/*", "*/", "$p", "ATTACH", "UNION", "*",
           "ST_Transform(", "'EPSG:4326'", "lambda x:", "x", "[", "]", "::", "INT", '"', "BEGIN", "COMMIT"]


@pytest.fixture(scope="module")
def plain():
    con = duckdb.connect()
    yield con
    con.close()


@settings(max_examples=300, deadline=None)
@given(parts=st.lists(st.sampled_from(_TOKENS), max_size=14) | st.text(max_size=60).map(lambda t: [t]))
def test_any_text_is_checked_or_refused_as_a_usage_error(plain, parts):
    """No input makes the check fail otherwise (a traceback); what it lets through is one statement
    each, naming none of the refused readers."""
    try:
        checked = check_statements(plain, " ".join(parts))
    except UsageError:
        return
    for c in checked:
        (one,) = plain.extract_statements(c.sql)
        if c.kind == "SELECT":
            tree = plain.execute("SELECT json_serialize_sql($q)", {"q": c.sql}).fetchone()[0]
            assert '"function_name":"read_text"' not in tree and '"function_name":"sqlite_scan"' not in tree

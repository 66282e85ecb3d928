"""iu-tracks sql STORE ["SELECT ..."] [--format table|csv|json|parquet] [-o FILE] [--as-of SNAPSHOT|TIME]

Read-only SQL on a store. Every statement is checked before any runs (sql_guard): its kind and
every function and table it names must be on an allow list, so no statement calls anything that
reaches another file or database (the catalog's own included). Behind that, the store is attached
READ_ONLY (DuckLake refuses every write to it), pinned to one snapshot (every statement of a
session sees the same committed state), and the connection is sandboxed: file access is limited to
that snapshot's own data files and the configuration is locked.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from ..errors import IuTracksError, StoreError, UsageError
from ._util import command_parser, lazy_module

duckdb = lazy_module("duckdb")  # loaded when a statement runs, not for --help
from .sql_guard import Checked, check_statements
from .sql_output import FORMATS, resolve_format, write_result

log = logging.getLogger("iu_tracks")

__all__ = ["FORMATS", "Result", "Session", "add_output_args", "execute", "open_session", "parse_statements",
           "resolve_format", "run_text", "write_result"]

CATALOG = "lake"  # = iu_tracks.store.CATALOG (imported lazily with the store)
BATCH_ROWS = 65_536


# ----------------------------------------------------------------------------------------------
# the read-only session

@dataclass
class Session:
    """A sandboxed read-only connection to a store, pinned to one snapshot."""

    con: duckdb.DuckDBPyConnection
    store: Path
    snapshot: int
    snapshot_time: datetime
    as_of: str | None

    def close(self) -> None:
        self.con.close()


def as_of_clause(text: str | None) -> str | None:
    """`--as-of` text -> the DuckLake ATTACH option: a snapshot number or an ISO 8601 time."""
    if text is None:
        return None
    s = text.strip()
    if s.isdigit():
        return f"SNAPSHOT_VERSION {int(s)}"
    from ..queries import parse_timestamp

    ts = parse_timestamp(s, f"--as-of {text}")
    # formatted from the parsed value, so nothing of the user's text reaches the SQL
    return f"SNAPSHOT_TIME '{ts.isoformat()}'"


def _literal(s: str) -> str:
    return "'" + s.replace("'", "''") + "'"


def _data_files(con: duckdb.DuckDBPyConnection) -> list[str]:
    """Every data and delete file of every table at the attached snapshot (one statement: a
    statement per table costs a catalog read each, most of the time a session took to open)."""
    tables = con.execute(
        "SELECT schema_name, table_name FROM duckdb_tables() WHERE database_name = $c", {"c": CATALOG}
    ).fetchall()
    if not tables:
        return []
    union = " UNION ALL ".join(
        f"SELECT data_file, delete_file FROM ducklake_list_files({_literal(CATALOG)}, {_literal(table)}, "
        f"schema => {_literal(schema)})"
        for schema, table in tables
    )
    return [f for row in con.execute(union).fetchall() for f in row if f]


# tables a store made before them lacks until its first writer of them (docs/worldlines.md)
LATER_TABLES = ("site_tracks", "site_track_links")


def _stand_in_for_missing_tables(con: duckdb.DuckDBPyConnection) -> None:
    """An empty temporary table for each of LATER_TABLES the store lacks, so that the named queries
    reading it (every one taking a track reads site_tracks) answer on an older store."""
    from ..store.schema import TABLES

    have = {r[0] for r in con.execute(
        "SELECT table_name FROM duckdb_tables() WHERE database_name = $c", {"c": CATALOG}).fetchall()}
    for table in LATER_TABLES:
        if table not in have:
            cols = ", ".join(f'"{c}" {t}' for c, t, _ in TABLES[table])
            con.execute(f'CREATE TEMP TABLE "{table}" ({cols})')


def _refuse_stored_sql(con: duckdb.DuckDBPyConnection, store: Path, snapshot: int) -> None:
    """StoreError if the store holds views or macros at `snapshot`: iu-tracks makes none, and their
    SQL would run unchecked (a macro named like a built-in, `abs` or `range`, is called in its
    place). Macros are read from DuckLake's own table of them (duckdb_functions() lists every
    built-in function too: ~0.1 s)."""
    live = "begin_snapshot <= $s AND (end_snapshot IS NULL OR end_snapshot > $s)"
    try:
        found = con.execute(
            f"SELECT 'view ' || view_name FROM duckdb_views() WHERE database_name = '{CATALOG}' AND NOT internal "
            f"UNION ALL SELECT 'macro ' || macro_name FROM __ducklake_metadata_{CATALOG}.ducklake_macro "
            f"WHERE {live} ORDER BY 1", {"s": snapshot}).fetchall()
    except duckdb.Error as exc:
        raise StoreError(f"cannot read the views and macros of the store {store}: {exc}") from None
    if found:
        names = ", ".join(r[0] for r in found)
        raise StoreError(f"the store {store} holds SQL of its own ({names}), which iu-tracks never makes and "
                         "iu-tracks sql and query would run unchecked, so they do not open it; drop them with "
                         "a writer, or read the store from the DuckDB CLI (docs/sql.md)")


def open_session(store, as_of: str | None = None) -> Session:
    """Open `store` read-only at snapshot `as_of` (a number or an ISO time; default: the latest)."""
    from ..store import attach_statement, connect

    store = Path(store)
    clause = as_of_clause(as_of)
    try:
        con = connect(store, read_only=True, as_of=clause)
    except (duckdb.Error, StoreError) as exc:
        if "No snapshot found" in str(exc):
            detail = str(exc).split("Error: ")[-1].strip()
            raise UsageError(
                f"--as-of {as_of}: the store {store} has no such snapshot ({detail}); list them with: "
                f"iu-tracks sql {store} \"FROM ducklake_snapshots('{CATALOG}')\""
            ) from None
        if isinstance(exc, StoreError):
            raise
        raise StoreError(f"cannot open the store {store}: {exc}") from None
    try:
        snap, snap_time = con.execute(
            f"SELECT snapshot_id, snapshot_time FROM ducklake_snapshots({_literal(CATALOG)}) "
            f"WHERE snapshot_id = (SELECT id FROM ducklake_current_snapshot({_literal(CATALOG)}))"
        ).fetchone()
        # pin: re-attach at that very snapshot, so a writer committing meanwhile changes nothing we see
        attach = attach_statement(store, read_only=True, as_of=f"SNAPSHOT_VERSION {int(snap)}")
        con.execute("USE memory")
        con.execute(f"DETACH {CATALOG}")
        con.execute(attach)
        con.execute(f"USE {CATALOG}")
        _refuse_stored_sql(con, store, int(snap))
        _stand_in_for_missing_tables(con)
        files = _data_files(con)
        con.execute("SET allowed_paths = $p", {"p": files or [str(store.resolve() / "no-data-files")]})
        con.execute("SET enable_progress_bar = false")  # it would write into results sent to stdout
        con.execute("SET python_enable_replacements = false")  # FROM name: a table, never a Python variable
        con.execute("SET enable_external_access = false")
        con.execute("SET lock_configuration = true")
    except BaseException:
        con.close()
        raise
    return Session(con, store, int(snap), snap_time, as_of)


def parse_statements(session: Session, text: str) -> list[Checked]:
    """The statements of `text`, each checked (sql_guard); UsageError for a syntax error or
    anything refused, before any statement runs."""
    return check_statements(session.con, text)


def sql_error(exc: duckdb.Error) -> IuTracksError:
    """A DuckDB error as ours: the user's own mistakes are usage errors (exit 2), the rest failures."""
    msg = str(exc)
    if "read-only mode" in msg or "readonly database" in msg or "read-only" in msg.lower():
        return UsageError(f"the store is read-only here; nothing was changed. ({msg})")
    if isinstance(exc, duckdb.PermissionException) or "disabled by configuration" in msg:
        return UsageError(
            "iu-tracks sql only reads the store's own data files; to read other files or export, "
            f"use --format/-o, or open the store from the DuckDB CLI or Python (docs/sql.md). ({msg})"
        )
    if "configuration has been locked" in msg:
        return UsageError(f"settings cannot be changed in a read-only iu-tracks sql session. ({msg})")
    if isinstance(exc, (duckdb.ParserException, duckdb.BinderException, duckdb.CatalogException)):
        return UsageError(msg)
    return IuTracksError(msg)


@dataclass
class Result:
    """One statement's result: column names, DuckDB type names, Arrow schema, batches (read once)."""

    names: list
    types: list
    schema: object
    batches: object

    def table(self):
        import pyarrow as pa

        return pa.Table.from_batches(list(self.batches), schema=self.schema)


def execute(session: Session, stmt: Checked, params: dict | None = None) -> Result | None:
    """Run one checked statement (parse_statements); its Result, or None for one without."""
    con = session.con
    try:
        con.execute(stmt.sql, params) if params is not None else con.execute(stmt.sql)
        if con.description is None or stmt.kind == "TRANSACTION":  # BEGIN, COMMIT: an empty "Success"
            return None
        names = [d[0] for d in con.description]
        types = [str(d[1]) for d in con.description]
        reader = con.to_arrow_reader(BATCH_ROWS)
    except duckdb.Error as exc:
        raise sql_error(exc) from None
    return Result(names, types, reader.schema, _guarded(reader))


def _guarded(reader):
    import pyarrow as pa

    try:
        yield from reader
    except duckdb.Error as exc:
        raise sql_error(exc) from None
    except pa.ArrowException as exc:
        raise IuTracksError(str(exc)) from None


def add_output_args(p) -> None:
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="output format (default: table, or from -o's extension: .csv .json .parquet)")
    p.add_argument("-o", "--output", type=Path, default=None, metavar="FILE",
                   help="write the result to FILE (written completely or not at all)")
    p.add_argument("--as-of", default=None, metavar="SNAPSHOT|TIME",
                   help="query the store as it was: a snapshot number or an ISO 8601 time "
                        "(list them: FROM ducklake_snapshots('lake'))")
    p.add_argument("--max-rows", type=int, default=1000, metavar="N",
                   help="table format: rows shown (the count of all rows is always printed; default 1000)")


def options_anywhere(p):
    """Let `p`'s options come anywhere on the line (`sql STORE --as-of 12 "SELECT ..."`): plain
    argparse gives an optional positional its value, none, as soon as an option follows STORE,
    and then refuses the SQL after the option as an unrecognized argument."""
    plain = p.parse_known_args
    inside = []

    def parse_known_args(args=None, namespace=None):
        if inside:  # parse_known_intermixed_args calls parse_known_args itself
            return plain(args, namespace)
        inside.append(True)
        try:
            return p.parse_known_intermixed_args(args, namespace)
        finally:
            inside.pop()

    p.parse_known_args = parse_known_args
    return p


# ----------------------------------------------------------------------------------------------
# the command

def register(sub):
    p = command_parser(
        sub, "sql", "run read-only SQL on a store (no query: an interactive prompt)",
        "iu-tracks sql /tmp/site1 \"SELECT type, count(*) AS n FROM events GROUP BY type\"\n"
        "  iu-tracks sql /tmp/site1 \"FROM events\" -o events.parquet\n"
        "  iu-tracks sql /tmp/site1 --as-of 6 \"SELECT count(*) FROM tracks\"   # snapshot 6: FROM ducklake_snapshots('lake')\n"
        "  iu-tracks sql /tmp/site1 --print-attach   # lines for the DuckDB CLI",
        description="Run SQL on a store, read-only and pinned to one snapshot. Every statement is checked\n"
        "before any runs: SELECT (and DESCRIBE, SHOW, SUMMARIZE, EXPLAIN), CREATE TEMP TABLE|VIEW name\n"
        "AS SELECT and DROP of those, calling only functions and table functions of an allow list: none\n"
        "that reads a file or another database. CALL, SET, ATTACH, COPY, INSERT, ... are refused (exit\n"
        "status 2). Options may come before or after the SQL. Tables and what is allowed: docs/sql.md\n"
        "(or .schema in the prompt).",
    )
    p.add_argument("store", type=Path, help="the store directory")
    p.add_argument("query", nargs="?", default=None,
                   help="SQL (one or more statements); '-' reads it from stdin; omit for the prompt")
    add_output_args(p)
    p.add_argument("--print-attach", action="store_true",
                   help="print the INSTALL/LOAD/ATTACH lines that open this store from the DuckDB CLI")
    return options_anywhere(p)


def run(args) -> int:
    fmt = resolve_format(args.format, args.output)
    if args.max_rows < 1:
        raise UsageError(f"--max-rows {args.max_rows}: expected a positive number of rows")
    if args.print_attach:
        _refuse_stored_password(args.store)
    session = open_session(args.store, args.as_of)
    try:
        if args.print_attach:
            sys.stdout.write(attach_lines(session))
            return 0
        if args.query is None:
            from .sql_prompt import prompt

            return prompt(session, fmt, args.max_rows, lambda: open_session(args.store, None))
        text = sys.stdin.read() if args.query == "-" else args.query
        return run_text(session, text, fmt, args.output, args.max_rows)
    finally:
        session.close()


def run_text(session: Session, text: str, fmt: str, out: Path | None, max_rows: int, stream=None) -> int:
    """Run every statement of `text` in order (all are checked before any runs); print each result."""
    stmts = parse_statements(session, text)
    if not stmts:
        raise UsageError("no SQL statement given")
    if (out is not None or (fmt != "table" and stream is None)) and len(stmts) > 1:
        raise UsageError(f"--format {fmt} / -o write one result: give one statement, not {len(stmts)}")
    for st in stmts:
        if st.named_parameters:
            names = ", ".join(f"${n}" for n in sorted(st.named_parameters))
            raise UsageError(f"the SQL has parameters ({names}) but iu-tracks sql binds none: "
                             "save it as a named query (queries/*.sql) and run it with iu-tracks query")
    for st in stmts:
        result = execute(session, st)
        if result is None:
            continue
        n = write_result(result, fmt, out, max_rows, stream)
        if out is not None:
            log.info("%d rows written to %s", n, out)
    return 0


def _refuse_stored_password(store) -> None:
    """UsageError if the store's description holds a catalog password (written by an iu-tracks that
    let one through): --print-attach would print it."""
    from ..store.core import Location, check_store
    from .init import has_password

    dsn = Location.from_meta(check_store(Path(store))).catalog_dsn
    if dsn and has_password(dsn):
        raise UsageError(f"the catalog connection string in {Path(store) / 'store.json'} holds a password, which "
                         "--print-attach does not print: remove it there and give it in PGPASSWORD or ~/.pgpass")


def attach_lines(session: Session) -> str:
    """SQL that opens the store from any DuckDB 1.5.5 client (e.g. the DuckDB CLI), read-only."""
    from ..store import attach_statement, extensions

    lines = [f"-- open the store {Path(session.store).resolve()} with DuckDB {duckdb.__version__} (read-only)"]
    for name in extensions.REQUIRED:
        _, load_name = extensions.EXTENSIONS[name]
        lines.append(f"INSTALL {_literal(str(extensions.extension_file(name)))};")
        lines.append(f"LOAD {load_name};")
    lines.append("SET TimeZone = 'UTC';")
    pinned = session.snapshot if session.as_of is not None else None
    lines.append(attach_statement(session.store, read_only=True,
                                  as_of=None if pinned is None else f"SNAPSHOT_VERSION {int(pinned)}") + ";")
    lines.append(f"USE {CATALOG};")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# the interactive prompt

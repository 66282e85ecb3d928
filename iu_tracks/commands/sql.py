"""iu-tracks sql STORE ["SELECT ..."] [--format table|csv|json|parquet] [-o FILE] [--as-of SNAPSHOT|TIME]

Read-only SQL on a store. The store is attached READ_ONLY (DuckLake refuses every write to it),
pinned to one snapshot (every statement of a session sees the same committed state), and the
connection is sandboxed: file access is limited to that snapshot's own data files and the
configuration is locked, so no statement can reach another file, re-attach the store for
writing, or write into its data folder. Statement kinds that act outside the database (ATTACH,
COPY, EXPORT, INSTALL/LOAD, PREPARE) are refused before anything runs.
"""

from __future__ import annotations

import base64
import contextlib
import json
import logging
import math
import os
import sys
from dataclasses import dataclass
from datetime import date, datetime, time, timedelta, timezone
from decimal import Decimal
from pathlib import Path

import duckdb

from ..errors import IuTracksError, StoreError, UsageError
from ._util import command_parser

log = logging.getLogger("iu_tracks")

FORMATS = ("table", "csv", "json", "parquet")
_EXT_FORMAT = {".csv": "csv", ".json": "json", ".parquet": "parquet", ".pq": "parquet"}
CATALOG = "lake"  # = iu_tracks.store.CATALOG (imported lazily with the store)
BATCH_ROWS = 65_536

# Statement kinds a read-only session runs. Writes to the store (INSERT, CREATE, DROP, ...) are
# let through on purpose: the read-only attach refuses them, and they work on scratch tables in
# the session's own memory. The rest act outside the database and are refused up front.
_ALLOWED = {
    "SELECT", "EXPLAIN", "SET", "VARIABLE_SET", "TRANSACTION", "PRAGMA", "CREATE", "CREATE_FUNC",
    "INSERT", "UPDATE", "DELETE", "DROP", "ALTER", "MERGE_INTO", "CALL", "ANALYZE", "VACUUM",
}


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
        files = _data_files(con)
        con.execute("SET allowed_paths = $p", {"p": files or [str(store.resolve() / "no-data-files")]})
        con.execute("SET enable_progress_bar = false")  # it would write into results sent to stdout
        con.execute("SET enable_external_access = false")
        con.execute("SET lock_configuration = true")
    except BaseException:
        con.close()
        raise
    return Session(con, store, int(snap), snap_time, as_of)


def parse_statements(session: Session, text: str) -> list:
    """The statements of `text` (DuckDB's own parser); UsageError for a syntax error or a refused kind."""
    try:
        stmts = session.con.extract_statements(text)
    except duckdb.Error as exc:
        raise UsageError(str(exc)) from None
    for st in stmts:
        kind = st.type.name if hasattr(st.type, "name") else str(st.type)
        if kind not in _ALLOWED:
            raise UsageError(
                f"iu-tracks sql is read-only: {kind} statements are refused (they act outside the "
                f"store's read-only snapshot). Nothing was run. Export with --format csv|json|parquet -o FILE; "
                "write through the store's commands (ingest, extract, ...)"
            )
    return stmts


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


def execute(session: Session, stmt, params: dict | None = None) -> Result | None:
    """Run one statement; its Result, or None for a statement without one."""
    con = session.con
    try:
        con.execute(stmt, params) if params is not None else con.execute(stmt)
        if con.description is None:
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


# ----------------------------------------------------------------------------------------------
# output: columnar conversion per Arrow column

def _is_geometry(field) -> bool:
    md = field.metadata or {}
    return md.get(b"ARROW:extension:name", b"") in (b"geoarrow.wkb", b"ogc.wkb")


def _storage(arr):
    import pyarrow as pa

    if isinstance(arr.type, pa.ExtensionType):
        return arr.storage
    return arr


def _json_default(v):
    if isinstance(v, datetime):
        if v.tzinfo is not None:
            v = v.astimezone(timezone.utc).replace(tzinfo=None)
            return v.isoformat() + "Z"
        return v.isoformat()
    if isinstance(v, (date, time)):
        return v.isoformat()
    if isinstance(v, timedelta):
        return v.total_seconds()
    if isinstance(v, Decimal):
        return float(v)
    if isinstance(v, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(v)).decode("ascii")
    return str(v)


def _finite(v):
    """JSON has no NaN or infinity: they are written as null (documented in docs/sql.md)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, list):
        return [_finite(x) for x in v]
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    return v


def _text_column(arr, field, duck_type: str, blob: str):
    """One result column as strings (None for NULL): ISO 8601 UTC times, lists joined by ';', WKT
    for geometry; BLOBs as base64 (blob='base64') or their size (blob='size')."""
    import pyarrow as pa
    import pyarrow.compute as pc

    arr = _storage(arr)
    t = arr.type
    if pa.types.is_timestamp(t):
        return pc.strftime(arr, format="%Y-%m-%dT%H:%M:%S" + ("Z" if t.tz else ""))
    if (pa.types.is_binary(t) or pa.types.is_large_binary(t)) and (_is_geometry(field) or duck_type == "GEOMETRY"):
        import shapely

        wkb = arr.to_numpy(zero_copy_only=False)
        return pa.array(shapely.to_wkt(shapely.from_wkb(wkb)), pa.string())
    if pa.types.is_binary(t) or pa.types.is_large_binary(t) or pa.types.is_fixed_size_binary(t):
        if blob == "size":
            n = pc.binary_length(arr)
            return pc.binary_join_element_wise("<", pc.cast(n, pa.string()), " bytes>", "")
        return pa.array([None if b is None else base64.b64encode(b).decode("ascii") for b in arr.to_pylist()], pa.string())
    if (pa.types.is_list(t) or pa.types.is_large_list(t)) and pa.types.is_string(_storage_type(t.value_type)):
        return pc.binary_join(arr, ";")
    if pa.types.is_nested(t) or pa.types.is_duration(t) or pa.types.is_interval(t):
        return pa.array(
            [None if v is None else json.dumps(_finite(v), default=_json_default) for v in arr.to_pylist()],
            pa.string(),
        )
    if pa.types.is_string(t) or pa.types.is_large_string(t):
        return arr
    try:
        return pc.cast(arr, pa.string())
    except pa.ArrowNotImplementedError:
        return pa.array([None if v is None else str(v) for v in arr.to_pylist()], pa.string())


def _storage_type(t):
    import pyarrow as pa

    return t.storage_type if isinstance(t, pa.ExtensionType) else t


def _is_plain_number(t) -> bool:
    import pyarrow as pa

    return pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t)


def _text_batch(batch, types, blob: str, keep_numbers: bool = False):
    """`batch` with every column as text (numbers and booleans kept as they are if `keep_numbers`)."""
    import pyarrow as pa

    cols = []
    for i in range(batch.num_columns):
        col = batch.column(i)
        if keep_numbers and _is_plain_number(col.type):
            cols.append(col)
        else:
            cols.append(_text_column(col, batch.schema.field(i), types[i], blob))
    return pa.RecordBatch.from_arrays(cols, names=[f.name for f in batch.schema])


def _json_rows(batch, types):
    """Rows of `batch` as JSON-ready dicts: JSON columns embedded as values, times as ISO 8601 UTC."""
    import pyarrow as pa
    import pyarrow.compute as pc

    cols = []
    for i, field in enumerate(batch.schema):
        arr = _storage(batch.column(i))
        t = arr.type
        if pa.types.is_timestamp(t):
            cols.append(pc.strftime(arr, format="%Y-%m-%dT%H:%M:%S" + ("Z" if t.tz else "")).to_pylist())
        elif types[i] == "JSON":
            cols.append([None if v is None else json.loads(v) for v in arr.to_pylist()])
        elif pa.types.is_binary(t) or pa.types.is_large_binary(t):
            cols.append(_text_column(arr, field, types[i], "base64").to_pylist())
        else:
            cols.append(arr.to_pylist())
    names = _unique([f.name for f in batch.schema])
    for values in zip(*cols):
        yield {n: _finite(v) for n, v in zip(names, values)}


def _unique(names: list[str]) -> list[str]:
    """Column names as JSON keys: a repeated name gets a suffix (_2, _3, ...) rather than hiding a column."""
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}_{seen[n]}")
    return out


class _Output:
    """Where a result goes: stdout, or FILE (written beside it, moved into place when complete)."""

    def __init__(self, path: Path | None, binary: bool):
        self.path = Path(path) if path else None
        self.binary = binary
        self.tmp = None
        self.fh = None

    def __enter__(self):
        if self.path is None:
            self.fh = sys.stdout.buffer if self.binary else sys.stdout
            return self.fh
        if not self.path.parent.is_dir():
            raise UsageError(f"-o {self.path}: the folder {self.path.parent} does not exist")
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.part")
        self.fh = open(self.tmp, "wb" if self.binary else "w", encoding=None if self.binary else "utf-8", newline="" if not self.binary else None)
        return self.fh

    def __exit__(self, exc_type, *_):
        if self.path is None:
            self.fh.flush()
            return
        self.fh.close()
        if exc_type is None:
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)


def write_result(result, fmt: str, out: Path | None = None, max_rows: int = 1000, stream=None) -> int:
    """Write one statement's result (names, types, batches) in `fmt`; returns the number of rows."""
    names, types, batches = result.names, result.types, result.batches
    if fmt == "table":
        return _write_table(names, types, batches, out, max_rows, stream)
    if fmt == "csv":
        return _write_csv(names, types, batches, out, stream)
    if fmt == "json":
        return _write_json(names, types, batches, out, stream)
    if fmt == "parquet":
        return _write_parquet(result.schema, batches, out)
    raise UsageError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")


def _write_table(names, types, batches, out, max_rows, stream=None) -> int:
    rows: list[list[str]] = []
    total = 0
    for batch in batches:
        total += batch.num_rows
        if len(rows) < max_rows:
            tb = _text_batch(batch.slice(0, max_rows - len(rows)), types, "size")
            cols = [c.to_pylist() for c in tb.columns]
            rows.extend([("NULL" if v is None else v) for v in r] for r in zip(*cols))
    widths = [max([len(n)] + [len(r[i]) for r in rows]) for i, n in enumerate(names)]
    lines = [" | ".join(n.ljust(w) for n, w in zip(names, widths)),
             "-+-".join("-" * w for w in widths)]
    lines += [" | ".join(v.ljust(w) for v, w in zip(r, widths)).rstrip() for r in rows]
    more = f"; showing the first {len(rows)} (--max-rows; --format csv -o FILE writes all)" if total > len(rows) else ""
    lines.append(f"({total} row{'s' if total != 1 else ''}{more})")
    text = "\n".join(lines) + "\n"
    if stream is not None:
        stream.write(text)
        return total
    with _Output(out, binary=False) as fh:
        fh.write(text)
    return total


def _write_csv(names, types, batches, out, stream=None) -> int:
    import io

    import pyarrow as pa
    import pyarrow.csv as pacsv

    total = 0
    schema = None
    with (contextlib.nullcontext(stream) if stream is not None else _Output(out, binary=False)) as fh:
        buf = io.BytesIO()
        writer = None
        wrote_any = False
        for batch in batches:
            total += batch.num_rows
            tb = _text_batch(batch, types, "base64", keep_numbers=True)
            if writer is None:
                schema = tb.schema
                writer = pacsv.CSVWriter(buf, schema)
            writer.write_batch(pa.RecordBatch.from_arrays(tb.columns, schema=schema))
            fh.write(buf.getvalue().decode("utf-8"))
            buf.seek(0)
            buf.truncate()
            wrote_any = True
        if writer is not None:
            writer.close()
        rest = buf.getvalue().decode("utf-8")
        if not wrote_any and not rest:
            rest = ",".join(json.dumps(n) for n in names) + "\n"
        fh.write(rest)
    return total


def _write_json(names, types, batches, out, stream=None) -> int:
    """A JSON array of objects, one per row, streamed one line per row."""
    total = 0
    with (contextlib.nullcontext(stream) if stream is not None else _Output(out, binary=False)) as fh:
        fh.write("[")
        for batch in batches:
            for row in _json_rows(batch, types):
                fh.write(("\n" if total == 0 else ",\n") + json.dumps(row, default=_json_default, allow_nan=False))
                total += 1
        fh.write("\n]\n" if total else "]\n")
    return total


def _write_parquet(schema, batches, out) -> int:
    import pyarrow.parquet as pq

    if out is None:
        raise UsageError("--format parquet writes a file: give -o FILE.parquet")
    total = 0
    with _Output(out, binary=True) as fh:
        writer = pq.ParquetWriter(fh, schema)
        try:
            for batch in batches:
                writer.write_batch(batch)
                total += batch.num_rows
        finally:
            writer.close()
    return total


def resolve_format(fmt: str | None, out: Path | None) -> str:
    """--format, else from -o's extension, else table; UsageError for parquet on a terminal."""
    if fmt is None:
        if out is None:
            fmt = "table"
        else:
            fmt = _EXT_FORMAT.get(out.suffix.lower())
            if fmt is None:
                raise UsageError(f"-o {out}: say which format with --format {'|'.join(FORMATS)}")
    if fmt == "parquet" and out is None:
        raise UsageError("--format parquet writes a file: give -o FILE.parquet")
    if out is not None and not Path(out).parent.is_dir():
        raise UsageError(f"-o {out}: the folder {Path(out).parent} does not exist")
    return fmt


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


# ----------------------------------------------------------------------------------------------
# the command

def register(sub):
    p = command_parser(
        sub, "sql", "run read-only SQL on a store (no query: an interactive prompt)",
        "iu-tracks sql /data/site1 \"SELECT type, count(*) AS n FROM events GROUP BY type\"\n"
        "  iu-tracks sql /data/site1 \"FROM events\" -o events.parquet\n"
        "  iu-tracks sql /data/site1 --as-of 12 \"SELECT count(*) FROM tracks\"\n"
        "  iu-tracks sql /data/site1 --print-attach   # lines for the DuckDB CLI",
        description="Run SQL on a store, read-only: the store is attached READ_ONLY and pinned to one "
        "snapshot; writes are refused by the connection. Tables: see docs/sql.md (or .schema in the prompt).",
    )
    p.add_argument("store", type=Path, help="the store directory")
    p.add_argument("query", nargs="?", default=None,
                   help="SQL (one or more statements); '-' reads it from stdin; omit for the prompt")
    add_output_args(p)
    p.add_argument("--print-attach", action="store_true",
                   help="print the INSTALL/LOAD/ATTACH lines that open this store from the DuckDB CLI")
    return p


def run(args) -> int:
    fmt = resolve_format(args.format, args.output)
    if args.max_rows < 1:
        raise UsageError(f"--max-rows {args.max_rows}: expected a positive number of rows")
    session = open_session(args.store, args.as_of)
    try:
        if args.print_attach:
            sys.stdout.write(attach_lines(session))
            return 0
        if args.query is None:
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

HISTORY = Path("~/.iu_tracks_sql_history")
_HELP = """Statements end with ';' and may span lines. Commands:
  .tables             the store's tables
  .schema [TABLE]     columns, types and meanings
  .format [FORMAT]    show or set the output format (table, csv, json)
  .snapshots          the store's snapshots (for --as-of)
  .refresh            reopen the store at its latest snapshot
  .help               this text
  .quit               leave (or Ctrl-D)
"""


def prompt(session: Session, fmt: str, max_rows: int, reopen, stdin=None, stdout=None) -> int:
    """Read statements until EOF. On a terminal: readline editing and history, errors reported and
    the prompt goes on. From a pipe: no prompts, and the first error stops with its exit status."""
    stdin = stdin or sys.stdin
    stdout = stdout or sys.stdout
    interactive = stdin.isatty()
    if fmt == "parquet":
        raise UsageError("the prompt prints results: use --format table, csv or json")
    state = {"session": session, "fmt": fmt, "reopen": reopen, "first": session}
    history = _setup_readline() if interactive else None
    if interactive:
        stdout.write(f"iu-tracks sql: {session.store} at snapshot {session.snapshot} (read-only); .help for help\n")
    buf: list[str] = []
    status = 0
    try:
        while True:
            ps = f"lake@{state['session'].snapshot}> " if not buf else "   ...> "
            try:
                if interactive:
                    line = input(ps)
                else:
                    line = stdin.readline()
                    if not line:
                        raise EOFError
                    line = line.rstrip("\n")
            except EOFError:
                break
            except KeyboardInterrupt:
                stdout.write("\n")
                buf.clear()
                continue
            if not buf and line.strip().startswith("."):
                try:
                    if _dot(line.strip(), state, stdout) == "quit":
                        break
                except IuTracksError as exc:
                    status = _report(exc)
                    if not interactive:
                        return status
                continue
            buf.append(line)
            text = "\n".join(buf).strip()
            if not text:
                buf.clear()
                continue
            if not text.endswith(";"):
                continue
            if history is not None and len(buf) > 1:
                _join_history(len(buf))
            buf.clear()
            try:
                run_text(state["session"], text, state["fmt"], None, max_rows, stream=stdout)
            except IuTracksError as exc:
                status = _report(exc)
                if not interactive:
                    return status
        if buf and "\n".join(buf).strip():
            try:
                run_text(state["session"], "\n".join(buf), state["fmt"], None, max_rows, stream=stdout)
            except IuTracksError as exc:
                return _report(exc)
    finally:
        if history is not None:
            _save_history(history)
        if state["session"] is not session:
            state["session"].close()
    return status if not interactive else 0


def _report(exc: IuTracksError) -> int:
    print(f"iu-tracks sql: error: {exc}", file=sys.stderr)
    return 2 if isinstance(exc, UsageError) else 1


def _dot(line: str, state: dict, out) -> str | None:
    from ..store.schema import TABLES

    cmd, _, arg = line.partition(" ")
    arg = arg.strip()
    session = state["session"]
    if cmd in (".quit", ".exit", ".q"):
        return "quit"
    if cmd == ".help":
        out.write(_HELP)
    elif cmd == ".tables":
        run_text(session, "SELECT table_name FROM duckdb_tables() WHERE database_name = 'lake' ORDER BY 1;",
                 "table", None, 10_000, stream=out)
    elif cmd == ".schema":
        names = [arg] if arg else list(TABLES)
        for t in names:
            if t not in TABLES:
                raise UsageError(f".schema {t}: no such table; tables: {', '.join(TABLES)}")
            out.write(f"{t}\n")
            for col, typ, meaning in TABLES[t]:
                out.write(f"  {col:<16} {typ:<12} {meaning}\n")
    elif cmd == ".format":
        if arg:
            if arg not in ("table", "csv", "json"):
                raise UsageError(f".format {arg}: expected table, csv or json")
            state["fmt"] = arg
        out.write(f"format: {state['fmt']}\n")
    elif cmd == ".snapshots":
        run_text(session, "SELECT snapshot_id, snapshot_time, changes FROM ducklake_snapshots('lake') ORDER BY 1;",
                 "table", None, 100_000, stream=out)
    elif cmd == ".refresh":
        new = state["reopen"]()
        if state["session"] is not state["first"]:
            state["session"].close()
        state["session"] = new
        out.write(f"now at snapshot {new.snapshot}\n")
    else:
        raise UsageError(f"unknown command {cmd!r}; .help lists them")
    return None


def _setup_readline():
    try:
        import readline
    except ImportError:  # no readline on this platform: plain input() still works
        return None
    path = HISTORY.expanduser()
    try:
        readline.read_history_file(path)
    except OSError:
        pass
    readline.set_history_length(5000)
    return path


def _join_history(n: int) -> None:
    """One history entry for a statement typed over `n` lines, so Up recalls it whole."""
    import readline

    last = readline.get_current_history_length()
    lines = [readline.get_history_item(i) for i in range(last - n + 1, last + 1)]
    for i in range(n):
        readline.remove_history_item(last - 1 - i)
    readline.add_history(" ".join(x.strip() for x in lines if x))


def _save_history(path: Path) -> None:
    import readline

    try:
        readline.write_history_file(path)
    except OSError as exc:
        log.debug("could not save the history to %s: %s", path, exc)

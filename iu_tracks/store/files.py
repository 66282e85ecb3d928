"""A table's Parquet files, read directly with pyarrow where that gives DuckDB's answer.

Why: every DuckLake query pays the catalog and the planner (~5-20 ms of CPU) whatever it reads,
and DuckDB copies each value into the Arrow result; a reader that pages through a table many
times (a replay's windows, a chip viewer's look-ups) reads the snapshot's file list and footers
once and then only the row groups it needs. Where DuckDB is needed for the right answer - a
file with deletions, a remote data path, rows inlined in the catalog, a file without one of the
columns - `table_files` says so (None) and the caller queries through SQL.

The file list itself comes from the store's SQLite catalog, read with sqlite3 as the DuckLake
specification describes ("all metadata is stored as SQL tables ... they can be queried in
whichever way is best for a client"): ~1 ms, against ~25 ms for the same answer through
DuckLake's functions. Only the catalog version this reader knows is read so; any other (or a
PostgreSQL catalog) is asked through DuckDB.
"""

from __future__ import annotations

import logging
import math
import os
import sqlite3
from pathlib import Path

from ..errors import StoreError
from .core import CATALOG, Location, check_store

log = logging.getLogger("iu_tracks")

# the DuckLake catalog format whose tables catalog_files reads (ducklake_metadata 'version'):
# what the pinned ducklake extension writes; another version is read through DuckDB instead
CATALOG_VERSIONS = ("1.0",)


def visible(alias: str = "") -> str:
    """A catalog row alive at snapshot :s (DuckLake's begin_snapshot / end_snapshot rule)."""
    a = f"{alias}." if alias else ""
    return f"{a}begin_snapshot <= :s AND ({a}end_snapshot IS NULL OR {a}end_snapshot > :s)"


class CannotTell(Exception):
    """The catalog is not one this reader knows (another version, no such table): ask DuckDB."""


def _listings(store, tables) -> dict[str, list[tuple[str, int]] | None] | None:
    """_files_in of each of `tables`, read from the store's SQLite catalog in one read transaction;
    None where this reader cannot tell (read_catalog)."""
    return read_catalog(store, lambda db: {t: _files_in(db, Path(store) / "data", t) for t in tables})


def read_catalog(store, read):
    """read(db) on the store's SQLite catalog (sqlite3, read-only), in one read transaction (WAL:
    it never blocks a writer), after checking the catalog version is one this reader knows; None
    where it cannot tell - not a local store, a PostgreSQL catalog, remote data, a catalog it
    cannot open or read, another catalog version, a table it does not have (`read` raises
    CannotTell) - and the caller asks DuckDB, which reports any real fault itself."""
    store = Path(store)
    try:
        loc = Location.from_meta(check_store(store))
    except StoreError:
        return None
    catalog = store / "catalog.sqlite"
    if loc.catalog_dsn or loc.data_path or not catalog.is_file():
        return None
    try:
        db = sqlite3.connect(f"file:{catalog}?mode=ro", uri=True, isolation_level=None, timeout=1.0)
    except sqlite3.Error as exc:
        log.debug("catalog %s not read directly: %s", catalog, exc)
        return None
    try:
        db.execute("BEGIN")  # one snapshot of the catalog for everything read
        version = db.execute("SELECT value FROM ducklake_metadata WHERE key = 'version' AND scope IS NULL").fetchone()
        if version is None or version[0] not in CATALOG_VERSIONS:
            raise CannotTell(f"catalog version {version and version[0]!r}")
        return read(db)
    except (sqlite3.Error, CannotTell) as exc:
        log.debug("catalog %s not read directly: %s", catalog, str(exc) or type(exc).__name__)
        return None
    finally:
        db.close()


def current_table(db: sqlite3.Connection, table: str) -> tuple[int, int, tuple]:
    """(snapshot id, table id, (schema path, relative?, table path, relative?)) of `table` (schema
    main) in the catalog's newest snapshot; CannotTell if there is no such table."""
    s = db.execute("SELECT max(snapshot_id) FROM ducklake_snapshot").fetchone()[0]
    row = db.execute(
        "SELECT t.table_id, s.path, s.path_is_relative, t.path, t.path_is_relative FROM ducklake_table t "
        "JOIN ducklake_schema s ON s.schema_id = t.schema_id "
        f"WHERE s.schema_name = 'main' AND t.table_name = :t AND {visible('t')} AND {visible('s')}",
        {"t": table, "s": s}).fetchone()
    if row is None:
        raise CannotTell(f"no table {table}")
    return s, row[0], tuple(row[1:])


def _listing(store, table: str) -> tuple[bool, list[tuple[str, int]] | None]:
    """(True, catalog_files' answer) where the catalog can tell, else (False, None)."""
    got = _listings(store, [table])
    return (False, None) if got is None else (True, got[table])


def catalog_files(store, table: str) -> list[tuple[str, int]] | None:
    """(path, row count) of each of the current snapshot's data files of `table` (schema main),
    read from the store's SQLite DuckLake catalog, when those files alone hold the table's rows;
    None when they do not (a delete file, deleted or inserted rows inlined in the catalog, a
    partial or encrypted file, a file that is not Parquet or not local) or when this reader cannot
    tell (_listings)."""
    return _listing(store, table)[1]


def empty_tables(store, tables) -> frozenset[str]:
    """Those of `tables` that the store's SQLite catalog says are empty in its current snapshot (no
    data file, no inlined row): a reader need not query them. None of them where it cannot tell."""
    got = _listings(store, list(tables))
    return frozenset() if got is None else frozenset(t for t, files in got.items() if files == [])


def _files_in(db: sqlite3.Connection, data: Path, table: str) -> list[tuple[str, int]] | None:
    s, tid, (schema_path, schema_rel, table_path, table_rel) = current_table(db, table)
    args = {"tid": tid, "s": s}
    if db.execute(f"SELECT count(*) FROM ducklake_delete_file WHERE table_id = :tid AND {visible()}", args).fetchone()[0]:
        return None
    for (name,) in db.execute("SELECT table_name FROM ducklake_inlined_data_tables WHERE table_id = :tid", args).fetchall():
        if db.execute(f'SELECT count(*) FROM "{name}" WHERE {visible()}', args).fetchone()[0]:
            return None  # rows kept in the catalog, not in files
    deletes = f"ducklake_inlined_delete_{int(tid)}"  # file rows deleted in the catalog, not by a delete file
    if db.execute("SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = ?", [deletes]).fetchone()[0]:
        if db.execute(f'SELECT count(*) FROM "{deletes}" WHERE begin_snapshot <= :s', args).fetchone()[0]:
            return None
    # the store's data/ folder wherever the store is now (attach_statement's OVERRIDE_DATA_PATH)
    base = str(data) + os.sep
    base = (base if schema_rel else "") + (schema_path or "")
    base = (base if table_rel else "") + (table_path or "")
    out = []
    for path, rel, fmt, key, partial, n in db.execute(
            "SELECT path, path_is_relative, file_format, encryption_key, partial_max, record_count FROM ducklake_data_file "
            f"WHERE table_id = :tid AND {visible()} ORDER BY file_order, data_file_id", args).fetchall():
        full = base + path if rel else path
        if fmt != "parquet" or key is not None or partial is not None or "://" in full:
            return None
        out.append((full, int(n)))
    return out


def table_files(con, table: str, columns: list[str], read_dictionary: tuple[str, ...] = (),
                store=None) -> list | None:
    """The current snapshot's data files of `table` as pyarrow ParquetFiles (footers read), when
    every row of the table is in them and each file is flat and has `columns`; else None. With
    `store` (the store's directory) the file list comes from its SQLite catalog (catalog_files),
    else, or where that cannot tell, from DuckDB on `con` (four DuckLake queries)."""
    known, listed = _listing(store, table) if store is not None else (False, None)
    if known:
        return _listed_files(listed, columns, read_dictionary)
    # the table's row count rides along with its file list (one catalog round instead of two)
    rows = con.execute(f"SELECT f.data_file, f.delete_file, (SELECT count(*) FROM {table}) "
                       f"FROM ducklake_list_files('{CATALOG}', '{table}') f").fetchall()
    total = rows[0][2] if rows else con.execute(f"SELECT count(*) FROM {table}").fetchone()[0]
    if any(deletes is not None for _, deletes, _ in rows):
        return None
    out = _parquet_files([path for path, _, _ in rows], columns, read_dictionary)
    # rows DuckLake keeps in its catalog rather than in files (inlined inserts, inlined deletions)
    # are invisible in the footers
    if out is None or total != sum(pf.metadata.num_rows for pf in out):
        return None
    snap = con.execute(f"SELECT * FROM {CATALOG}.current_snapshot()").fetchone()[0]
    deleted = con.execute(f"SELECT count(*) FROM ducklake_table_deletions('{CATALOG}', 'main', '{table}', 0, ?)",
                          [snap]).fetchone()[0]
    return None if deleted else out


def catalog_table_files(store, table: str, columns: list[str]) -> list | None:
    """table_files' answer from the store's SQLite catalog alone: None also where the catalog
    cannot tell (no DuckDB query: for a reader that then asks SQL for the rows themselves)."""
    known, listed = _listing(store, table)
    return _listed_files(listed, columns, ()) if known else None


def _listed_files(listed: list[tuple[str, int]] | None, columns: list[str], read_dictionary: tuple[str, ...]) -> list | None:
    """The catalog's listing as ParquetFiles; None for none (deletions or rows in the catalog: only
    DuckDB gives the answer) and where a footer disagrees with the catalog's row count."""
    if listed is None:
        return None
    files = _parquet_files([p for p, _ in listed], columns, read_dictionary)
    ok = files is not None and all(pf.metadata.num_rows == n for pf, (_, n) in zip(files, listed))
    return files if ok else None


def _parquet_files(paths: list[str], columns: list[str], read_dictionary: tuple[str, ...]) -> list | None:
    """The files as ParquetFiles, or None if one is remote, not flat or lacks one of `columns`."""
    import pyarrow.parquet as pq

    out = []
    for path in paths:
        if "://" in path:
            return None
        # read, not memory-mapped: mapping decodes ~15 % faster, but every page of the file read
        # then counts in the process's resident set (a 10 M window: 1.1 GB instead of 0.7)
        pf = pq.ParquetFile(path, read_dictionary=list(read_dictionary) or None)
        names = pf.schema_arrow.names
        # flat files only (a column's index in the schema is its chunk's index in a row group)
        if any(c not in names for c in columns) or pf.metadata.num_columns != len(names):
            return None
        out.append(pf)
    return out


def row_group_index(files: list, time_column: str, key_column: str | None = None) -> dict | None:
    """Every non-empty row group of `files` as numpy columns: file (position in `files`), group,
    t0_us / t1_us (the time column's statistics in microseconds, floor / ceil: a ns clock) and,
    with `key_column`, k0 / k1 (its min / max); None when a row group lacks those statistics."""
    import numpy as np

    out: dict[str, list] = {"file": [], "group": [], "t0_us": [], "t1_us": []}
    if key_column is not None:
        out |= {"k0": [], "k1": []}
    for i, pf in enumerate(files):
        names = pf.schema_arrow.names
        ti = names.index(time_column)
        ki = names.index(key_column) if key_column is not None else None
        per_us = {"s": 1e-6, "ms": 1e-3, "us": 1.0, "ns": 1e3}[pf.schema_arrow.field(time_column).type.unit]
        for g in range(pf.metadata.num_row_groups):
            rg = pf.metadata.row_group(g)
            if rg.num_rows == 0:
                continue
            stats = [rg.column(c).statistics for c in (ti, ki) if c is not None]
            if any(st is None or not st.has_min_max for st in stats):
                return None
            out["file"].append(i)
            out["group"].append(g)
            out["t0_us"].append(math.floor(int(stats[0].min_raw) / per_us))
            out["t1_us"].append(math.ceil(int(stats[0].max_raw) / per_us))
            if ki is not None:
                out["k0"].append(stats[1].min)
                out["k1"].append(stats[1].max)
    return {k: np.asarray(v, dtype=object if k in ("k0", "k1") else np.int64) for k, v in out.items()}

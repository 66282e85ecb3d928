"""A table's Parquet files, read directly with pyarrow where that gives DuckDB's answer.

Why: every DuckLake query pays the catalog and the planner (~5-20 ms of CPU) whatever it reads,
and DuckDB copies each value into the Arrow result; a reader that pages through a table many
times (a replay's windows, a chip viewer's look-ups) reads the snapshot's file list and footers
once and then only the row groups it needs. Where DuckDB is needed for the right answer - a
file with deletions, a remote data path, rows inlined in the catalog, a file without one of the
columns - `table_files` says so (None) and the caller queries through SQL.

The file list itself comes from the store's SQLite catalog, read with sqlite3 (store.catalog):
~1 ms, against ~25 ms for the same answer through DuckLake's functions; where that reader cannot
tell (another catalog version, a PostgreSQL catalog), DuckDB is asked.
"""

from __future__ import annotations

import math
from pathlib import Path

from .catalog import inlined_rows, read_catalog, table_parts
from .core import CATALOG


def _listings(store, tables, snapshot: int | None = None) -> dict[str, list[tuple[str, int]] | None] | None:
    """_files_in of each of `tables` at `snapshot` (or the newest), read from the store's SQLite
    catalog in one read transaction; None where this reader cannot tell (catalog.read_catalog)."""
    return read_catalog(store, lambda db, s: {t: _files_in(db, Path(store) / "data", t, s) for t in tables}, snapshot)


def _listing(store, table: str, snapshot: int | None = None) -> tuple[bool, list[tuple[str, int]] | None]:
    """(True, catalog_files' answer) where the catalog can tell, else (False, None)."""
    got = _listings(store, [table], snapshot)
    return (False, None) if got is None else (True, got[table])


def catalog_files(store, table: str, snapshot: int | None = None) -> list[tuple[str, int]] | None:
    """(path, row count) of each of the current snapshot's data files of `table` (schema main),
    read from the store's SQLite DuckLake catalog, when those files alone hold the table's rows;
    None when they do not (a delete file, deleted or inserted rows inlined in the catalog, a
    partial or encrypted file, a file that is not Parquet or not local) or when this reader cannot
    tell (_listings)."""
    return _listing(store, table, snapshot)[1]


def empty_tables(store, tables, snapshot: int | None = None) -> frozenset[str]:
    """Those of `tables` that the store's SQLite catalog says are empty in its current snapshot (no
    data file, no inlined row): a reader need not query them. None of them where it cannot tell."""
    got = _listings(store, list(tables), snapshot)
    return frozenset() if got is None else frozenset(t for t, files in got.items() if files == [])


def _files_in(db, data: Path, table: str, s: int) -> list[tuple[str, int]] | None:
    """(path, record count) of the table's data files at snapshot `s` when they alone hold its
    rows, else None."""
    parts = table_parts(db, data, table, s)
    if parts is None or not parts.files_only:
        return None
    return [(path, n) for path, n, _, _ in parts.files]


def table_files(con, table: str, columns: list[str], read_dictionary: tuple[str, ...] = (),
                store=None, snapshot: int | None = None) -> list | None:
    """The current snapshot's data files of `table` as pyarrow ParquetFiles (footers read), when
    every row of the table is in them and each file is flat and has `columns`; else None. With
    `store` (the store's directory) the file list comes from its SQLite catalog (catalog_files),
    else, or where that cannot tell, from DuckDB on `con` (four DuckLake queries)."""
    known, listed = _listing(store, table, snapshot) if store is not None else (False, None)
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
    return None if deleted or _renamed(con, table) else out


def _renamed(con, table: str) -> bool:
    """Whether a column of `table` has had two names, or a name two columns (catalog's
    _names_are_columns, asked through DuckDB): files are read here by column name."""
    meta = f"__ducklake_metadata_{CATALOG}"
    return con.execute(
        f"WITH c AS (SELECT c.column_id, c.column_name FROM {meta}.ducklake_column c JOIN {meta}.ducklake_table t "
        "ON t.table_id = c.table_id WHERE t.table_name = ? AND t.end_snapshot IS NULL AND c.parent_column IS NULL) "
        "SELECT (SELECT count(*) FROM (SELECT column_id FROM c GROUP BY 1 HAVING count(DISTINCT column_name) > 1)) "
        "+ (SELECT count(*) FROM (SELECT column_name FROM c GROUP BY 1 HAVING count(DISTINCT column_id) > 1))",
        [table]).fetchone()[0] > 0


# DuckLake column types -> the Arrow types DuckDB gives them (and writes them as in Parquet):
# the types catalog.CONVERT reads inlined, no other (tested)
_ARROW = {"varchar": "string", "json": "string", "int8": "int8", "int16": "int16", "int32": "int32", "int64": "int64",
          "uint8": "uint8", "uint16": "uint16", "uint32": "uint32", "float32": "float", "float64": "double",
          "timestamptz": "timestamp[us, tz=UTC]"}


def _arrow_type(kind: str):
    import pyarrow as pa

    return pa.timestamp("us", tz="UTC") if kind == "timestamptz" else pa.type_for_alias(_ARROW[kind])


def read_table(store, table: str, columns: list[str], snapshot: int | None = None):
    """Every current row of a small `table` as a pyarrow Table of `columns`, read without DuckDB:
    its Parquet files (store.catalog's data files, whole), each minus the positions its delete
    files list, then the rows inlined in the catalog, with the Arrow types DuckDB gives the
    columns' current types. None where this reader cannot give DuckDB's answer: the catalog cannot
    tell, a column's type is not one read here, a file is remote, not flat, lacks a column, stores
    a column in another type (the table's schema changed) or disagrees with the catalog's row
    count, rows are inlined under several schema versions."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    def plan(db, s):
        parts = table_parts(db, Path(store) / "data", table, s)
        if parts is None:
            return None
        got = inlined_rows(db, parts, columns)
        return None if got is None else (parts, *got)

    got = read_catalog(store, plan, snapshot)
    if got is None:
        return None
    parts, rows, kinds = got  # kinds: each a catalog.CONVERT key (inlined_rows checks), so one of _ARROW's
    schema = pa.schema([(c, _arrow_type(k)) for c, k in zip(columns, kinds)])
    files = _parquet_files([path for path, _, _, _ in parts.files], columns, ())
    if files is None:
        return None
    out = []
    for pf, (_, n, deletes, inline) in zip(files, parts.files):
        t = pf.read(columns=columns, use_threads=False)
        if pf.metadata.num_rows != n or t.schema.remove_metadata() != schema:
            return None
        if deletes or inline:  # positions in this data file (the catalog ties a delete file to its data file)
            pos = np.concatenate([np.asarray(inline, dtype=np.int64)]
                                 + [pq.read_table(d, columns=["pos"]).column("pos").to_numpy() for d in deletes])
            if len(pos) and (pos.min() < 0 or pos.max() >= n):
                return None
            keep = np.ones(n, dtype=bool)
            keep[pos] = False
            t = t.filter(pa.array(keep))
        out.append(t.replace_schema_metadata(None).cast(schema))
    if rows or not out:
        cols = list(zip(*rows)) if rows else [()] * len(columns)
        # an inlined TIMESTAMPTZ comes as UTC microseconds (catalog.CONVERT)
        out.append(pa.table({f.name: pa.array(list(v), type=pa.int64() if pa.types.is_timestamp(f.type) else f.type).cast(f.type)
                             for f, v in zip(schema, cols)}, schema=schema))
    return pa.concat_tables(out) if len(out) > 1 else out[0]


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

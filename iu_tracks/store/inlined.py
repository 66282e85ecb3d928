"""A small table's rows from the store's SQLite catalog, where DuckLake keeps them inlined.

Why: DuckLake keeps the rows of small inserts (a store's sensors, its site) in the catalog
itself (ducklake_inlined_data_<table>_<schema version>), not in Parquet files. A reader that needs
only those rows - a replay of a store whose observations and tracks it reads from their files -
then needs no DuckDB connection at all: opening one (loading the extensions, attaching the
catalog, the first query's catalog load) is ~70 ms of CPU. The catalog is read with sqlite3 as
store.files does, under the DuckLake specification's rules: a row is visible at snapshot s when
begin_snapshot <= s and (end_snapshot is null or end_snapshot > s).

The inlined table stores every value as SQLite text or integer (a DOUBLE as its text, e.g.
'48.137'); the column types of ducklake_column say what each is. Only a table whose rows are all
inlined (no data file, no delete file), in one inlined table with every asked column, of the
types read here, is read so; anything else is None, and the caller asks DuckDB.
"""

from __future__ import annotations

import sqlite3

from .files import CannotTell, current_table, read_catalog, visible

# DuckLake column types -> the Python value of SQLite's stored one (None stays None)
_AS = {"varchar": str, "json": str, "int8": int, "int16": int, "int32": int, "int64": int,
       "uint8": int, "uint16": int, "uint32": int, "float32": float, "float64": float}


def inlined_rows(store, table: str, columns: list[str]) -> list[tuple] | None:
    """The rows of `table` (schema main) in the store's current snapshot as tuples of `columns`
    (str / int / float / None, as DuckDB returns them), in row-id order, when all of them are
    inlined in the SQLite catalog; None where they are not, or this reader cannot tell."""
    return read_catalog(store, lambda db: _rows(db, table, columns))


def _rows(db: sqlite3.Connection, table: str, columns: list[str]) -> list[tuple] | None:
    s, tid, _ = current_table(db, table)
    args = {"tid": tid, "s": s}
    for catalog_table in ("ducklake_data_file", "ducklake_delete_file"):
        if db.execute(f"SELECT count(*) FROM {catalog_table} WHERE table_id = :tid AND {visible()}", args).fetchone()[0]:
            return None  # rows in files: DuckDB reads them
    names = [r[0] for r in db.execute("SELECT table_name FROM ducklake_inlined_data_tables WHERE table_id = :tid", args)]
    types = dict(db.execute(f"SELECT column_name, column_type FROM ducklake_column WHERE table_id = :tid "
                            f"AND parent_column IS NULL AND {visible()}", args).fetchall())
    if any(types.get(c) not in _AS for c in columns):
        raise CannotTell(f"{table}: a column of {columns} is missing or of a type not read here ({types})")
    if not names:
        return []
    if len(names) > 1:  # rows of several schema versions: DuckDB maps their columns
        return None
    present = {r[1] for r in db.execute(f'PRAGMA table_info("{names[0]}")')}
    if any(c not in present for c in columns):
        return None
    cols = ", ".join(f'"{c}"' for c in columns)
    rows = db.execute(f'SELECT {cols} FROM "{names[0]}" WHERE {visible()} ORDER BY row_id', args).fetchall()
    cast = [_AS[types[c]] for c in columns]
    return [tuple(None if v is None else f(v) for f, v in zip(cast, row)) for row in rows]  # a few rows

"""A small table's rows from the store's SQLite catalog, where DuckLake keeps them inlined.

Why: DuckLake keeps the rows of small inserts (up to 10 rows: a store's sensors, its site) in the
catalog itself, not in Parquet files. A reader that needs only those rows - a replay of a store
whose observations and tracks it reads from their files - then needs no DuckDB connection at all:
opening one (loading the extensions, attaching the catalog, the first query's catalog load) is
~70 ms of CPU. The inlined table stores every value as SQLite text or integer (a DOUBLE as its
text, e.g. '48.137'); store.catalog converts them by the catalog's column types.
"""

from __future__ import annotations

from pathlib import Path

from .catalog import inlined_rows as _rows_of
from .catalog import read_catalog, table_parts


def inlined_rows(store, table: str, columns: list[str], snapshot: int | None = None) -> list[tuple] | None:
    """The rows of `table` (schema main) at `snapshot` (or the newest) as tuples of `columns`
    (str / int / float / None, as DuckDB returns them; a TIMESTAMPTZ as UTC microseconds), in row-id
    order, when all of them are inlined in the SQLite catalog (no data file); None where they are
    not, or this reader cannot tell (store.catalog)."""
    def read(db, s):
        parts = table_parts(db, Path(store) / "data", table, s)
        if parts is None or parts.files:
            return None  # rows in files: DuckDB reads them
        got = _rows_of(db, parts, columns)
        return None if got is None else got[0]
    return read_catalog(store, read, snapshot)

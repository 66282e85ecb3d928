"""A table's Parquet files, read directly with pyarrow where that gives DuckDB's answer.

Why: every DuckLake query pays the catalog and the planner (~5-20 ms of CPU) whatever it reads,
and DuckDB copies each value into the Arrow result; a reader that pages through a table many
times (a replay's windows, a chip viewer's look-ups) reads the snapshot's file list and footers
once and then only the row groups it needs. Where DuckDB is needed for the right answer - a
file with deletions, a remote data path, rows inlined in the catalog, a file without one of the
columns - `table_files` says so (None) and the caller queries through SQL.
"""

from __future__ import annotations

from .core import CATALOG


def table_files(con, table: str, columns: list[str], read_dictionary: tuple[str, ...] = ()) -> list | None:
    """The current snapshot's data files of `table` as pyarrow ParquetFiles (footers read), when
    every row of the table is in them and each file is flat and has `columns`; else None."""
    import pyarrow.parquet as pq

    # the table's row count rides along with its file list (one catalog round instead of two)
    rows = con.execute(f"SELECT f.data_file, f.delete_file, (SELECT count(*) FROM {table}) "
                       f"FROM ducklake_list_files('{CATALOG}', '{table}') f").fetchall()
    total = rows[0][2] if rows else con.execute(f"SELECT count(*) FROM {table}").fetchone()[0]
    out = []
    for path, deletes, _ in rows:
        if deletes is not None or "://" in path:
            return None
        pf = pq.ParquetFile(path, read_dictionary=list(read_dictionary) or None)
        names = pf.schema_arrow.names
        # flat files only (a column's index in the schema is its chunk's index in a row group)
        if any(c not in names for c in columns) or pf.metadata.num_columns != len(names):
            return None
        out.append(pf)
    # rows DuckLake keeps in its catalog rather than in files (inlined inserts, inlined deletions)
    # are invisible in the footers
    in_files = sum(pf.metadata.num_rows for pf in out)
    if total != in_files:
        return None
    snap = con.execute(f"SELECT * FROM {CATALOG}.current_snapshot()").fetchone()[0]
    deleted = con.execute(f"SELECT count(*) FROM ducklake_table_deletions('{CATALOG}', 'main', '{table}', 0, ?)",
                          [snap]).fetchone()[0]
    return None if deleted else out


def time_unit_per_us(pf, column: str) -> float:
    """How many of the column's stored time units make a microsecond (its statistics' raw units)."""
    unit = pf.schema_arrow.field(column).type.unit
    return {"s": 1e-6, "ms": 1e-3, "us": 1.0, "ns": 1e3}[unit]

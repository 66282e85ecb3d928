"""A table's Parquet files, read directly with pyarrow where that gives DuckDB's answer.

Why: every DuckLake query pays the catalog and the planner (~5-20 ms of CPU) whatever it reads,
and DuckDB copies each value into the Arrow result; a reader that pages through a table many
times (a replay's windows, a chip viewer's look-ups) reads the snapshot's file list and footers
once and then only the row groups it needs. Where DuckDB is needed for the right answer - a
file with deletions, a remote data path, rows inlined in the catalog, a file without one of the
columns - `table_files` says so (None) and the caller queries through SQL.
"""

from __future__ import annotations

import math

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

"""Stores for the benchmarks written as ingest writes them: its Parquet writer, its layout."""

from __future__ import annotations

import pyarrow as pa

from iu_tracks.ingest.pipeline import OBS_COLUMNS, TS


def as_ingest_writes(rows: pa.Table) -> pa.Table:
    """Arrow rows in the observations' column order and types, as ingest hands them to its writer
    (absent columns as nulls, ids dictionary-encoded, times in microseconds)."""
    cols = {}
    for name in OBS_COLUMNS:
        if name not in rows.column_names:
            cols[name] = pa.nulls(rows.num_rows, pa.float64())
        elif name in ("track_id", "sensor", "ingest_id"):
            cols[name] = rows.column(name).combine_chunks().dictionary_encode()
        elif name == "t":
            cols[name] = rows.column(name).cast(TS)
        else:
            cols[name] = rows.column(name)
    return pa.table(cols)

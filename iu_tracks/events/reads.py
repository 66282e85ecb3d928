"""What an extract run reads from the store: linked tracks, site objects, and the observations of
a time range as numpy columns (only those the rules read), sorted by (linked track id, time).

pandas and pyarrow are imported where they are used, not with this module: `iu-tracks extract`
imports pandas on a thread of its own while this one opens the store (commands/extract.py)."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

NEG, POS = np.iinfo(np.int64).min, np.iinfo(np.int64).max
OBS_NUMBERS = ("x_m", "y_m", "x_smooth_m", "y_smooth_m")  # what the engine's position is made of
IMAGE_NUMBERS = ("vx_mps", "vy_mps", "u_px", "v_px")  # and the association (iu_tracks.site.site_events)


def ts_param(ns: int):
    """A bound TIMESTAMPTZ parameter from int64 ns (whole microseconds)."""
    return datetime.fromtimestamp(0, timezone.utc) + timedelta(microseconds=int(ns) // 1000)


def read_tracks(con) -> pd.DataFrame:
    """Linked tracks: fragments mapped onto their linked id, extent over all fragments, class the
    fragments' most common known one (a short fragment may have too little evidence for a class)."""
    return con.execute("""
        SELECT COALESCE(linked_id, track_id) AS track_id,
               min(sensor) AS sensor,
               COALESCE(mode(class) FILTER (WHERE class <> 'unknown'), 'unknown') AS class,
               epoch_ns(min(t_start)) AS t_start_ns,
               epoch_ns(max(t_end)) AS t_end_ns
        FROM tracks GROUP BY 1 ORDER BY 1
    """).fetch_df()


def catalog_rows(con) -> dict[str, int]:
    """{table: rows} as DuckLake's table statistics count them, without a scan: every row a
    commit inserted, inlined or in files (the count is not lowered by a delete, and grows only),
    so a table counted 0, or not at all, holds no row; a count above 0 may be stale. Committed
    rows only: what this transaction inserted is not counted yet."""
    from ..store import METADATA as meta

    return dict(con.execute(f"""
        SELECT t.table_name, s.record_count FROM {meta}.ducklake_table_stats s
        JOIN {meta}.ducklake_table t ON t.table_id = s.table_id WHERE t.end_snapshot IS NULL""").fetchall())


def read_objects(con, rows: dict | None = None) -> pd.DataFrame:
    """The site objects with a geometry (name, kind, shapely geometry); none read when `rows`
    (catalog_rows) says the table holds none (the query: 20-30 ms of an extract)."""
    import pandas as pd

    if rows is not None and not rows.get("objects"):
        return pd.DataFrame({"name": pd.Series([], dtype=object), "kind": pd.Series([], dtype=object),
                             "geometry": []})
    df = con.execute("SELECT name, kind, ST_AsWKB(geometry) AS wkb FROM objects WHERE geometry IS NOT NULL").fetch_df()
    geoms = np.zeros(0, object)
    if len(df):  # (shapely imported only then: 10-25 ms of a run on a site without objects)
        import shapely

        geoms = shapely.from_wkb([bytes(w) for w in df["wkb"]])
    return pd.DataFrame({"name": df["name"], "kind": df["kind"], "geometry": list(geoms)})


def without_position(con) -> int:
    """The number of observations without a ground position (x_m or y_m NULL), which take no part
    in events. None, without a scan of the observations, when the catalog's statistics of both
    columns say they hold no NULL (DuckLake keeps `contains_null` per table column over every
    insert, inlined or in files, and never clears it on a delete: a true there may be stale, a
    false is not); else counted (a scan of two columns: 0.03-0.05 s for 3 M rows)."""
    from ..store import METADATA as meta

    row = con.execute(f"""
        SELECT count(*), bool_or(s.contains_null IS DISTINCT FROM 0) FROM {meta}.ducklake_table_column_stats s
        JOIN {meta}.ducklake_column c ON c.table_id = s.table_id AND c.column_id = s.column_id
        JOIN {meta}.ducklake_table t ON t.table_id = s.table_id
        WHERE t.table_name = 'observations' AND t.end_snapshot IS NULL AND c.end_snapshot IS NULL
          AND c.column_name IN ('x_m', 'y_m')""").fetchone()
    if row is not None and row[0] == 2 and row[1] is False:
        return 0
    return con.execute("SELECT count(*) FROM observations WHERE x_m IS NULL OR y_m IS NULL").fetchone()[0]


def read_obs(con, lo_ns: int, hi_ns: int, image: bool = False) -> pd.DataFrame:
    """Observations with a ground position in [lo, hi], fragments mapped onto linked ids: track_id
    (a Categorical of the sorted ids), t_ns and the position the engine reads, x_m and y_m (the
    smoothed one where it is finite, else the measured one: engine._position). With `image`, the
    association's columns (iu_tracks.site.site_events): track_id as Arrow strings, x_m, y_m,
    x_smooth_m, y_smooth_m as stored, and the image points (its georegistration covariance)."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.compute as pc

    where, params = ["true"], []
    if lo_ns != NEG:
        where.append("o.t >= ?")
        params.append(ts_param(lo_ns))
    if hi_ns != POS:
        where.append("o.t <= ?")
        params.append(ts_param(hi_ns))
    # only the columns the engine reads (with `image`, the association's too), through Arrow and
    # numpy (no Python object per row); the sort is numpy's over integer codes of the linked ids:
    # DuckDB's ORDER BY of the id strings cost about three times the read itself (3 M rows:
    # 2.5-3 CPU s against 1.0 for all of this). Rows without a ground position are dropped here,
    # not by the query: its IS NOT NULL filter cost 0.05-0.1 CPU s over 3 M rows that have one
    numbers = OBS_NUMBERS + (IMAGE_NUMBERS if image else ())
    frags = con.execute("SELECT track_id, COALESCE(linked_id, track_id) AS lid FROM tracks").to_arrow_table()
    table = con.execute(f"""
        SELECT o.track_id, o.t, {", ".join(f"o.{c}" for c in numbers)}
        FROM observations o WHERE {" AND ".join(where)}
    """, params).to_arrow_table()
    lids = pc.unique(frags.column("lid"))
    lids = pc.take(lids, pc.sort_indices(lids))
    code = pc.take(pc.index_in(frags.column("lid"), value_set=lids),
                   pc.index_in(table.column("track_id"), value_set=frags.column("track_id")))
    # observations of no track take no part (as an inner join), nor those without a position
    keep = [pc.is_valid(a) for a in (code, table.column("x_m"), table.column("y_m")) if a.null_count]
    if keep:
        for k in keep[1:]:
            keep[0] = pc.and_(keep[0], k)
        table, code = table.filter(keep[0]), code.filter(keep[0])
    code = code.to_numpy()
    # (the timestamps as Arrow's, to ns in one cast: DuckDB's epoch_ns per row cost 0.02 s more)
    t = table.column("t").cast(pa.timestamp("ns", "UTC")).cast(pa.int64()).to_numpy()
    columns = [table.column(c) for c in numbers]
    if not image:  # the engine's positions, two columns to sort, not four
        numbers, columns = ("x_m", "y_m"), [_position(table, "x"), _position(table, "y")]
    code, t, values = _arranged(code, t, columns)
    if image:  # (the association factorizes the ids itself: iu_tracks.site.site_events)
        track_id = pd.arrays.ArrowExtensionArray(pc.take(lids, pa.array(code)))
    else:  # the sorted ids and each row's code, not a string per row (the engine compares codes)
        track_id = pd.Categorical.from_codes(code, pd.Index(lids.to_pylist(), dtype=object))
    cols = {"track_id": track_id, "t_ns": t}
    cols.update(zip(numbers, values))
    return pd.DataFrame(cols, copy=False)  # (copy=False: no block of all the float columns copied)


def _position(table, axis: str):
    """engine._position of an Arrow table's columns: {axis}_smooth_m where it is finite (not NULL,
    NaN or infinite), else {axis}_m; the same values, bit for bit."""
    import pyarrow.compute as pc

    smooth = table.column(f"{axis}_smooth_m")
    return pc.if_else(pc.fill_null(pc.is_finite(smooth), False), smooth, table.column(f"{axis}_m"))


def _arranged(code: np.ndarray, t: np.ndarray, columns: list) -> tuple[np.ndarray, np.ndarray, list]:
    """`code`, `t` and `columns` (Arrow columns of the same rows) as numpy arrays in (code, t)
    order. Rows already in that order are taken as they are; else each value is written to its
    place (numpy's scatter by the inverse of the order: rows in time order, every track's
    interleaved, are read in turn and written to one place per track, where the gather by the
    order read each track's rows far apart: 3 M rows in about 0.6 of the time), and the sorted
    codes are each code repeated by its count."""
    if _sorted_by(code, t):
        return code, t, [c.to_numpy(zero_copy_only=False) for c in columns]
    order = _order(code, t)
    place = np.empty(len(order), np.intp)
    place[order] = np.arange(len(order))
    out = []
    for col in [t] + columns:
        parts = [col] if isinstance(col, np.ndarray) else [c.to_numpy(zero_copy_only=False) for c in col.chunks]
        a = np.empty(len(place), np.result_type(*parts))
        start = 0
        for v in parts:  # (an Arrow column's chunks one by one: no copy of the whole column first)
            a[place[start:start + len(v)]] = v
            start += len(v)
        out.append(a)
    counts = np.bincount(code, minlength=int(code.max()) + 1)
    return np.repeat(np.arange(len(counts), dtype=code.dtype), counts), out[0], out[1:]


def _order(code: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The stable sort by (code, t). Rows in time order (a MOT file's rows are by frame, every
    track's interleaved) need only the stable sort by code, which for codes of 16 bits is numpy's
    radix sort: 3 M rows in about a third of the time of the lexsort."""
    if len(t) > 1 and int(code.max()) < 2**16 and int(code.min()) >= 0 and bool(np.all(t[1:] >= t[:-1])):
        return np.argsort(code.astype(np.uint16), kind="stable")
    return np.lexsort((t, code))


def _sorted_by(code: np.ndarray, t: np.ndarray) -> bool:
    """Whether rows are in (code, t) order already (the first rows looked at alone first: rows in
    time order are not, and are told by them)."""
    if len(code) < 2:
        return True
    if len(code) > 4096 and not _sorted_by(code[:4096], t[:4096]):
        return False
    dc = code[1:].astype(np.int64) - code[:-1]
    return bool(np.all((dc > 0) | ((dc == 0) & (t[1:] >= t[:-1]))))

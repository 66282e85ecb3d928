"""Observation windows read straight from the store's Parquet files (pyarrow), for the replay.

The rows and columns are source.read_observations' (whose SQL is the fallback when the files
alone do not give the answer: store.files.table_files). Why: a replay reads a window every
~200k rows, and each DuckLake query pays the catalog and the planner and copies every value
into Arrow; here the snapshot's file list and footers are read once, each row group overlapping
the replay is decoded once (the time edges of consecutive windows share one), and a window is a
slice of the decoded row groups (ingest writes each file in time order; a row group that is not
in time order is filtered instead). Track ids are looked up per dictionary entry, not per row.
"""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ..store.files import read_table, row_group_index, table_files

COLUMNS = ["track_id", "sensor", "t", "frame", "box_left_px", "box_top_px", "box_width_px", "box_height_px",
           "x_m", "y_m", "lat_deg", "lon_deg"]
PASSED = COLUMNS[3:]  # handed on as they are stored


class TimeIndexed:
    """A table's Parquet files (store.files.table_files) and each row group's time range (column
    t), read once; `ok` False where the files alone do not give the answer, or t is not DuckDB's
    TIMESTAMPTZ (microseconds, UTC: what the reads decode): then the reader goes through SQL."""

    def __init__(self, con, table: str, columns: list[str], read_dictionary: tuple[str, ...], store=None):
        self._files = table_files(con, table, columns, read_dictionary=read_dictionary, store=store)
        index = None
        if self._files is not None and all(pf.schema_arrow.field("t").type == pa.timestamp("us", tz="UTC")
                                           for pf in self._files):
            index = row_group_index(self._files, "t")
        self.ok = index is not None
        if index is not None:
            self._file, self._group, self._t0, self._t1 = index["file"], index["group"], index["t0_us"], index["t1_us"]


class DirectObservations(TimeIndexed):
    """Windows of observations from the Parquet files of one snapshot; `ok` False when the files
    alone cannot give the answer (then read through SQL). `sensors` None or the sensors to keep;
    `ids`, the window's track ids (source.track_codes), are needed by `read`, not by `scan`.
    `store`, the store's directory, lets the file list come from its catalog file (table_files)."""

    def __init__(self, con, sensors, ids: pa.Array | None = None, store=None):
        self.ids = ids
        self.sensors = None if sensors is None else pa.array(list(sensors), type=pa.utf8())
        self._cache: dict[int, tuple[np.ndarray, pa.Table, bool]] = {}  # decoded row groups, by index position
        super().__init__(con, "observations", COLUMNS, ("track_id", "sensor"), store)

    def bounds(self) -> tuple[int, int] | None:
        """(first, last) sample time, UTC ns, of the replayed sensors' observations, from the footers
        (what resolve_window's min / max query gives); None without such rows, or when a row group
        mixes sensors and only some are replayed (then the query answers)."""
        keep = np.ones(len(self._t0), dtype=bool)
        if self.sensors is not None:
            wanted = set(self.sensors.to_pylist())
            for k in range(len(keep)):  # over row groups
                pf = self._files[int(self._file[k])]
                st = pf.metadata.row_group(int(self._group[k])).column(pf.schema_arrow.names.index("sensor")).statistics
                if st is None or not st.has_min_max or not st.has_null_count or st.null_count or st.min != st.max:
                    return None
                keep[k] = (st.min if isinstance(st.min, str) else st.min.decode()) in wanted
        if not keep.any():
            return None
        return int(self._t0[keep].min()) * 1000, int(self._t1[keep].max()) * 1000

    def scan(self, lo_us: int, hi_us: int, bucket_us: int) -> tuple[pa.Table, pa.Table]:
        """The window scan of observations with lo_us <= t < hi_us: (sensor, b, n) per sensor and
        time bucket, and per sensor (sensor, n, n_boxes, n_frames, frame_min, frame_max, t_min_us,
        t_max_us), as source.scan_window's SQL counts them. A row group wholly inside the window
        and of one sensor is counted from its footer statistics and its time column alone; the
        others (the window's edges) are decoded. Memory: one row group."""
        hit = np.flatnonzero((self._t1 >= lo_us) & (self._t0 < hi_us))
        names: list[str] = []  # sensors, in order of appearance
        counts: list[dict] = []
        totals: list[dict] = []
        for k in hit.tolist():
            pf, g = self._files[int(self._file[k])], int(self._group[k])
            whole = self._t0[k] >= lo_us and self._t1[k] < hi_us
            from_footer = _footer_totals(pf, g, names, self.sensors) if whole else None
            if from_footer is not None:
                if from_footer["n"][0] == 0:  # its one sensor is not replayed
                    continue
                t = pc.cast(pf.read_row_group(g, columns=["t"], use_threads=False).column("t"), pa.int64())
                t = t.combine_chunks().to_numpy(zero_copy_only=False)
                from_footer["t_min_us"], from_footer["t_max_us"] = np.array([t.min()]), np.array([t.max()])
                counts.append(_bucket_counts_of(t, from_footer["sensor"][0], lo_us, bucket_us))
                totals.append(from_footer)
                continue
            raw = pf.read_row_group(g, columns=["sensor", "t", "frame", "box_left_px"], use_threads=False)
            t_us = pc.cast(raw.column("t"), pa.int64())
            keep = pc.and_(pc.greater_equal(t_us, lo_us), pc.less(t_us, hi_us))
            if self.sensors is not None:
                keep = pc.and_(keep, in_values(raw.column("sensor"), self.sensors))
            raw, t_us = raw.filter(keep), t_us.filter(keep)
            if raw.num_rows:
                part = _scan_part(raw, t_us, lo_us, bucket_us, names)
                counts.append({c: part[c] for c in ("sensor", "b", "n")})
                totals.append(_merge(part, by_bucket=False))
        if not counts:
            return _counts_table({}, names), _totals_table({}, names)
        both = {c: np.concatenate([p[c] for p in counts]) for c in counts[0]}
        all_totals = {c: np.concatenate([p[c] for p in totals]) for c in totals[0]}
        return _counts_table(_merge(both), names), _totals_table(_merge(all_totals, by_bucket=False), names)

    def read(self, lo_us: int, hi_us: int, lookback_s: float) -> pa.Table:
        """Observations with lo_us - lookback_s <= t < hi_us (read_observations' columns)."""
        first = lo_us - int(math.ceil(lookback_s * 1e6))
        hit = np.flatnonzero((self._t1 >= first) & (self._t0 < hi_us))
        parts = []
        for k in hit.tolist():  # the few row groups the window overlaps
            t_us, table, ordered = self._decoded(k)
            if ordered:
                a, b = np.searchsorted(t_us, [first, hi_us], side="left").tolist()
                if b > a:
                    parts.append(table.slice(a, b - a))
            else:
                keep = (t_us >= first) & (t_us < hi_us)
                if keep.any():
                    parts.append(table.filter(pa.array(keep)))
        # a later window starts at hi_us: row groups ending before its look-back are done
        for k in [k for k in self._cache if self._t1[k] < hi_us - (lo_us - first)]:
            del self._cache[k]
        if not parts:
            return self._empty()
        # the row groups' slices as the chunks of one table: the builder reads them chunk by chunk
        return pa.concat_tables(parts) if len(parts) > 1 else parts[0]

    def _decoded(self, k: int) -> tuple[np.ndarray, pa.Table, bool]:
        """Row group k of the index as (t in us, the table in read_observations' columns, whether in time order)."""
        if k not in self._cache:
            raw = self._files[int(self._file[k])].read_row_group(int(self._group[k]), columns=COLUMNS, use_threads=False)
            if self.sensors is not None:
                raw = raw.filter(in_values(raw.column("sensor"), self.sensors))
            t_us = pc.cast(raw.column("t"), pa.int64()).combine_chunks() if raw.num_rows else pa.array([], pa.int64())
            t_np = t_us.to_numpy(zero_copy_only=False)
            code = _per_entry(raw.column("track_id"), lambda ids: pc.index_in(ids, value_set=self.ids)).cast(pa.int32())
            orphan_track = orphan_sensor = pa.nulls(raw.num_rows, pa.utf8())
            if code.null_count:
                gone = pc.is_null(code)
                orphan_track = pc.if_else(gone, raw.column("track_id").cast(pa.utf8()), None)
                orphan_sensor = pc.if_else(gone, raw.column("sensor").cast(pa.utf8()), None)
            table = pa.table({"code": code, "orphan_track": orphan_track, "orphan_sensor": orphan_sensor,
                              "t_ns": pc.multiply(t_us, 1000),
                              **{name: _typed(raw.column(name), name) for name in PASSED}})
            ordered = len(t_np) < 2 or bool((t_np[1:] >= t_np[:-1]).all())
            self._cache[k] = (t_np, table, ordered)
        return self._cache[k]

    def _empty(self) -> pa.Table:
        cols = {"code": pa.array([], pa.int32()), "orphan_track": pa.array([], pa.utf8()),
                "orphan_sensor": pa.array([], pa.utf8()), "t_ns": pa.array([], pa.int64())}
        for name in PASSED:
            cols[name] = pa.array([], pa.int64() if name == "frame" else pa.float64())
        return pa.table(cols)


TRACK_COLUMNS = ["track_id", "sensor", "class", "t_start", "t_end", "n_obs", "x_min_m", "x_max_m", "y_min_m", "y_max_m"]
UTC_US = pa.timestamp("us", tz="UTC")


def read_tracks(store, lo_us: int, hi_us: int, sensors) -> pa.Table | None:
    """source.read_tracks' rows read without SQL (store.files.read_table: the tracks' Parquet
    files minus their delete files' positions, plus the rows inlined in the catalog): tracks with
    t_start < hi_us and t_end >= lo_us, of `sensors` or all; class null as 'unknown'; ordered by
    sensor, t_start, track_id. None where that reader cannot give the answer (then SQL does)."""
    t = read_table(store, "tracks", TRACK_COLUMNS)
    if t is None or any(t.schema.field(c).type != UTC_US for c in ("t_start", "t_end")):
        return None
    t0, t1 = (pc.cast(t.column(c), pa.int64()) for c in ("t_start", "t_end"))
    keep = pc.and_(pc.less(t0, hi_us), pc.greater_equal(t1, lo_us))
    if sensors is not None:
        keep = pc.and_(keep, in_values(t.column("sensor"), pa.array(list(sensors), type=pa.utf8())))
    out = pa.table({"track_id": t.column("track_id"), "sensor": t.column("sensor"),
                    "class": pc.coalesce(t.column("class"), pa.scalar("unknown", t.schema.field("class").type)),
                    "t_start_ns": pc.multiply(t0, 1000), "t_end_ns": pc.multiply(t1, 1000),
                    **{c: t.column(c) for c in TRACK_COLUMNS[5:]}}).filter(keep)
    return out.sort_by([("sensor", "ascending"), ("t_start_ns", "ascending"), ("track_id", "ascending")])


BIG, SMALL = np.iinfo(np.int64).max, np.iinfo(np.int64).min  # "no frame" in the min / max reductions
SUMS, MINS, MAXES = ("n", "n_boxes", "n_frames"), ("frame_min", "t_min_us"), ("frame_max", "t_max_us")


def _counts_table(cols: dict, names: list[str]) -> pa.Table:
    if not cols:
        return pa.table({"sensor": pa.array([], pa.utf8()), "b": pa.array([], pa.int64()), "n": pa.array([], pa.int64())})
    return pa.table({"sensor": pa.array(names, pa.utf8()).take(pa.array(cols["sensor"])),
                     "b": pa.array(cols["b"], pa.int64()), "n": pa.array(cols["n"], pa.int64())})


def _totals_table(cols: dict, names: list[str]) -> pa.Table:
    """Per-sensor totals (frame min / max without a frame: BIG / SMALL -> null, as SQL's min / max)."""
    if not cols:
        return pa.table({"sensor": pa.array([], pa.utf8()), **{c: pa.array([], pa.int64()) for c in SUMS + MINS + MAXES}})
    none = cols["n_frames"] == 0
    return pa.table({"sensor": pa.array(names, pa.utf8()).take(pa.array(cols["sensor"])),
                     **{c: pa.array(cols[c], pa.int64()) for c in SUMS + ("t_min_us",)},
                     "frame_min": pa.array(cols["frame_min"], pa.int64(), mask=none),
                     "frame_max": pa.array(cols["frame_max"], pa.int64(), mask=none),
                     "t_max_us": pa.array(cols["t_max_us"], pa.int64())})


def _runs(key: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """(the order that groups equal keys or None when they already are in non-decreasing runs, run starts)."""
    order = None
    if len(key) > 1 and not bool((key[1:] >= key[:-1]).all()):
        order = np.argsort(key, kind="stable")
        key = key[order]
    return order, np.flatnonzero(np.r_[True, key[1:] != key[:-1]])


def _bucket_counts(sensor: np.ndarray, b: np.ndarray) -> dict:
    order, starts = _runs(sensor * (int(b.max()) + 1) + b)
    sensor, b = (sensor, b) if order is None else (sensor[order], b[order])
    return {"sensor": sensor[starts], "b": b[starts], "n": np.diff(np.r_[starts, len(b)])}


def _bucket_counts_of(t: np.ndarray, sensor: int, lo_us: int, bucket_us: int) -> dict:
    """_bucket_counts of one sensor's times (us): a search per bucket edge when they are in time
    order (what ingest writes), not a pass per row."""
    if len(t) < 2 or not bool((t[1:] >= t[:-1]).all()):
        return _bucket_counts(np.full(len(t), sensor), (t - lo_us) // bucket_us)
    b0, b1 = (int(t[0]) - lo_us) // bucket_us, (int(t[-1]) - lo_us) // bucket_us
    b = np.arange(b0, b1 + 1, dtype=np.int64)
    cuts = np.searchsorted(t, lo_us + b[1:] * bucket_us, side="left")  # first row of each later bucket
    n = np.diff(np.concatenate([[0], cuts, [len(t)]]))
    keep = n > 0
    return {"sensor": np.full(int(keep.sum()), sensor), "b": b[keep], "n": n[keep]}


def _footer_totals(pf, g: int, names: list[str], sensors: pa.Array | None) -> dict | None:
    """A row group's per-sensor totals from its footer, when it holds one sensor and has the
    statistics (n = 0 when that sensor is not wanted); else None. t min / max are left to the caller."""
    rg = pf.metadata.row_group(g)
    cols = pf.schema_arrow.names
    st = {c: rg.column(cols.index(c)).statistics for c in ("sensor", "frame", "box_left_px")}
    if any(v is None or not v.has_null_count for v in st.values()):
        return None
    sensor, frame = st["sensor"], st["frame"]
    if sensor.null_count or not sensor.has_min_max or sensor.min != sensor.max:
        return None
    n = rg.num_rows
    n_frames = n - frame.null_count
    if n_frames and not frame.has_min_max:
        return None
    name = sensor.min if isinstance(sensor.min, str) else sensor.min.decode()
    if name not in names:
        names.append(name)
    wanted = sensors is None or name in sensors.to_pylist()
    return {"sensor": np.array([names.index(name)]), "n": np.array([n if wanted else 0]),
            "n_boxes": np.array([n - st["box_left_px"].null_count]), "n_frames": np.array([n_frames]),
            "frame_min": np.array([int(frame.min) if n_frames else BIG]),
            "frame_max": np.array([int(frame.max) if n_frames else SMALL])}


def _scan_part(raw: pa.Table, t_us: pa.ChunkedArray, lo_us: int, bucket_us: int, names: list[str]) -> dict:
    """One row group's aggregates per (sensor, bucket); sensor codes index `names` (extended here)."""
    t = t_us.combine_chunks().to_numpy(zero_copy_only=False)
    s_code = _sensor_codes(raw.column("sensor"), names)
    b = (t - lo_us) // bucket_us
    order, starts = _runs(s_code * (int(b.max()) + 1) + b)

    def arranged(a: np.ndarray) -> np.ndarray:
        return a if order is None else a[order]

    frame_col = raw.column("frame").combine_chunks()
    frame_ok = arranged(frame_col.is_valid().to_numpy(zero_copy_only=False))
    box_ok = arranged(raw.column("box_left_px").combine_chunks().is_valid().to_numpy(zero_copy_only=False))
    frame = arranged(pc.fill_null(frame_col, 0).to_numpy(zero_copy_only=False).astype(np.int64))
    t = arranged(t)
    return {"sensor": arranged(s_code)[starts], "b": arranged(b)[starts],
            "n": np.diff(np.r_[starts, len(t)]), "n_boxes": np.add.reduceat(box_ok.astype(np.int64), starts),
            "n_frames": np.add.reduceat(frame_ok.astype(np.int64), starts),
            "frame_min": np.minimum.reduceat(np.where(frame_ok, frame, BIG), starts),
            "frame_max": np.maximum.reduceat(np.where(frame_ok, frame, SMALL), starts),
            "t_min_us": np.minimum.reduceat(t, starts), "t_max_us": np.maximum.reduceat(t, starts)}


def _merge(cols: dict, by_bucket: bool = True) -> dict:
    """Aggregates of several row groups -> one row per (sensor, bucket), or per sensor."""
    key = cols["sensor"] * (int(cols["b"].max()) + 1) + cols["b"] if by_bucket else cols["sensor"]
    order, starts = _runs(key)
    c = cols if order is None else {k: v[order] for k, v in cols.items()}
    out = {"sensor": c["sensor"][starts]}
    if by_bucket:
        out["b"] = c["b"][starts]
    for names, ufunc in ((SUMS, np.add), (MINS, np.minimum), (MAXES, np.maximum)):
        out.update({k: ufunc.reduceat(c[k], starts) for k in names if k in c})
    return out


def _sensor_codes(column: pa.ChunkedArray, names: list[str]) -> np.ndarray:
    """Each row's sensor as its position in `names` (appending new ones), per dictionary entry."""
    def codes(entries: pa.Array) -> pa.Array:  # a sensor or two per row group
        for e in entries.to_pylist():
            if e not in names:
                names.append(e)
        return pa.array([names.index(e) for e in entries.to_pylist()], type=pa.int64())

    return _per_entry(pc.fill_null(column.cast(pa.utf8()), "") if column.null_count else column, codes
                      ).to_numpy()


def _typed(column: pa.ChunkedArray, name: str) -> pa.ChunkedArray:
    """A column in the table's type (BIGINT frame, DOUBLE otherwise): a file may hold a column
    that was all missing in another type (e.g. a ground tracker's frames as double nulls), as
    DuckDB would cast it; no copy when the type is already right."""
    want = pa.int64() if name == "frame" else pa.float64()
    return column if column.type == want else pc.cast(column, want)


def _per_entry(column: pa.ChunkedArray, fn) -> pa.ChunkedArray:
    """fn over a string column's distinct values (its dictionary's entries), spread back to its rows
    by the dictionary indices: a track id or sensor is looked up once per row group, not per row."""
    out = []
    for c in column.chunks:
        if not isinstance(c, pa.DictionaryArray):
            c = pc.dictionary_encode(c)
        out.append(pc.take(fn(c.dictionary.cast(pa.utf8())), c.indices))
    return pa.chunked_array(out) if out else pa.chunked_array([fn(pa.array([], pa.utf8()))])


def in_values(column: pa.ChunkedArray, values: pa.Array) -> pa.ChunkedArray:
    """Rows whose (dictionary) string is among `values`."""
    return pc.fill_null(_per_entry(column, lambda entries: pc.is_in(entries, value_set=values)), False)

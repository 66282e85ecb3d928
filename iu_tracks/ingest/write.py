"""Writing an ingest's observations: time-ordered batches of Arrow tables (one data file each)
while the smoother still runs, and the refresh of the tracks they touch (see pipeline.py)."""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from .. import geo
from ..parallel import Tasks
from ..store.schema import add_missing_columns
from . import table_layout
from .parquet import TableWriter

if TYPE_CHECKING:
    from .pipeline import Obs

WRITE_BATCH_ROWS = 1_000_000  # rows per data file (~100 MB): a short time span each
TS = pa.timestamp("us", tz="UTC")
ALL = np.iinfo(np.int64).max  # ObservationWriter.smoothed: every track is final


OBS_COLUMNS = ["track_id", "sensor", "t", "frame", "u_px", "v_px", "box_left_px", "box_top_px", "box_width_px",
               "box_height_px", "x_m", "y_m", "z_m", "lat_deg", "lon_deg", "h_m", "x_smooth_m", "y_smooth_m",
               "vx_mps", "vy_mps", "speed_mps", "heading_deg", "quality", "ingest_id"]


def _float(a: np.ndarray | None, n: int) -> pa.Array:
    """float64 column -> Arrow, NaN as NULL (the store has no NaN); the values are not copied."""
    if a is None:
        return pa.nulls(n, pa.float64())
    a = np.ascontiguousarray(a, dtype=np.float64)
    nan = np.isnan(a)
    k = int(np.count_nonzero(nan))
    if k == 0:
        return pa.array(a)
    if k == n:
        return pa.nulls(n, pa.float64())
    valid = pa.py_buffer(np.packbits(~nan, bitorder="little"))
    return pa.Array.from_buffers(pa.float64(), n, [valid, pa.py_buffer(a)], null_count=k)


def _wgs84(obs: Obs, idx, to_geo) -> np.ndarray:
    """(N, 3) lat, lon, h of rows `idx` (a slice or an index array), from their LVCS position."""
    c = obs.cols
    return to_geo.apply(np.column_stack([c["x_m"][idx], c["y_m"][idx], c["z_m"][idx]]))


def _batch_table(obs: Obs, idx, sensor: str, ingest_id: str, to_geo, llh=None) -> pa.Table:
    """Rows `idx` (a slice or an index array) as an Arrow table in the observations' column order
    (`llh`: their `_wgs84`, or a Future of it, if already under way)."""
    c = obs.cols
    take = (lambda a: a[idx]) if not isinstance(idx, slice) else (lambda a: a[idx])
    track = take(obs.track)
    n = len(track)
    names = pa.array(obs.names, pa.string())
    if "lat_deg" in c:
        lat, lon, h = take(c["lat_deg"]), take(c["lon_deg"]), take(c["h_m"])
    else:
        llh = llh.result() if hasattr(llh, "result") else llh if llh is not None else _wgs84(obs, idx, to_geo)
        lat, lon, h = llh[:, 0], llh[:, 1], llh[:, 2]
    at = []  # the rows' positions in the smoother's (track, time) order, when first needed

    def get(k):
        if k in c:
            return take(c[k])
        if obs.motion is None or k not in obs.motion:
            return None
        if not at:
            at.append(take(obs.from_track))
        return obs.motion[k][at[0]]
    t_us = take(c["t_ns"]) // 1000
    frame = get("frame")
    arrays = {
        "track_id": pa.DictionaryArray.from_arrays(pa.array(track, pa.int32()), names),
        "sensor": pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, np.int32)), pa.array([sensor])),
        "t": pa.array(t_us, pa.int64()).cast(TS),
        "frame": pa.array(frame, pa.int64()) if frame is not None else pa.nulls(n, pa.int64()),
    }
    for k in OBS_COLUMNS[4:-1]:
        if k == "lat_deg":
            arrays[k] = _float(lat, n)
        elif k == "lon_deg":
            arrays[k] = _float(lon, n)
        elif k == "h_m":
            arrays[k] = _float(h, n)
        else:
            arrays[k] = _float(get(k), n)
    arrays["ingest_id"] = pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, np.int32)), pa.array([ingest_id]))
    return pa.table(arrays)


def write_observations(con, obs: Obs, sensor: str, origin, ingest_id: str,
                       batch_rows: int = WRITE_BATCH_ROWS) -> tuple[int, int]:
    """Insert the observations not already in the store, in time order and batches; refresh
    their tracks. Returns (rows written, tracks touched)."""
    out = ObservationWriter(con, obs, sensor, origin, ingest_id, batch_rows)
    try:
        out.smoothed(ALL)
        return out.close()
    except BaseException:
        out.abort()
        raise


class ObservationWriter:
    """Writes an ingest's observations not already in the store, in time order, in batches of
    `batch_rows` (one data file each, a short time span), while the smoother still runs:
    `smoothed(code)` says every track with a code <= `code` has its final motion columns, and
    queues each batch whose tracks are all done; `close()` writes the rest, registers the files
    and refreshes the tracks table. Returns (rows written, tracks touched)."""

    def __init__(self, con, obs: Obs, sensor: str, origin, ingest_id: str, batch_rows: int | None = None):
        self.con, self.obs, self.sensor, self.ingest_id = con, obs, sensor, ingest_id
        batch_rows = batch_rows or WRITE_BATCH_ROWS
        fresh, self.moved, self.moved_m = self._fresh(con, obs, sensor)
        self.fresh = fresh
        self.n_fresh = n_fresh = int(fresh.sum())
        self.to_geo = geo.lvcs_to_geodetic(origin.lat0_deg, origin.lon0_deg, origin.h0_m)
        self.next = 0
        self.out = None
        self.registered = False
        self.track_key = None  # per track, the first batch holding a row of it (the smoothing order)
        self.geo_pool, self.geo = None, None  # the batches' WGS84 positions, under way
        if n_fresh == 0:
            self.batches, self.need = [], np.zeros(0, np.int64)
            return
        t_ns = obs.cols["t_ns"]
        sorted_t = bool((np.diff(t_ns) >= 0).all())
        if sorted_t and fresh.all():
            order = None
        else:
            order = np.flatnonzero(fresh)
            if not sorted_t:
                order = order[np.argsort(t_ns[order], kind="stable")]
        self.batches = [slice(lo, min(lo + batch_rows, n_fresh)) if order is None else order[lo:lo + batch_rows]
                        for lo in range(0, n_fresh, batch_rows)]
        # the tracks are smoothed in the order of the first batch holding them (then by code); a
        # batch can go once every track with a key up to its highest is smoothed
        track = obs.track if order is None else obs.track[order]
        first = np.arange(0, n_fresh, batch_rows)
        key = np.zeros(len(obs.names), np.int64)  # tracks without fresh rows: smoothed first
        for b in range(len(first) - 1, -1, -1):  # the earliest batch of a track writes last
            key[track[first[b]:first[b] + batch_rows]] = b
        self.track_key = key
        self.need = np.maximum.reduceat(key[track], first)
        self.out = TableWriter(con, "observations", row_group_rows=table_layout.OBS_ROW_GROUP_ROWS)
        # the WGS84 positions need no smoothed value: worked out while the smoother runs (one
        # thread; numpy's trigonometry releases the GIL), each batch's as the batch will ask
        if "lat_deg" not in obs.cols:
            self.geo_pool = Tasks(1, name="ingest-wgs84")
            self.geo = [self.geo_pool.submit(_wgs84, obs, idx, self.to_geo) for idx in self.batches]

    @staticmethod
    def _fresh(con, obs: Obs, sensor: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows whose (track, time) the store does not hold yet; the rows of the others that the
        store holds at another place, over 1 cm away; how far away, m). A row the store holds at its
        place is the same observation sent again; at another place it is not (a file whose ids
        restart, given the sensor of another): the pipeline rejects those."""
        fresh = np.ones(len(obs), dtype=bool)
        none = (fresh, np.zeros(0, np.int64), np.zeros(0))
        if len(obs) == 0:
            return none
        t_ns = obs.cols["t_ns"]
        t0, t1 = int(t_ns.min()) // 1000, int(t_ns.max()) // 1000
        overlap = con.execute("SELECT count(*) FROM observations WHERE sensor = ? AND t BETWEEN make_timestamptz(?) "
                              "AND make_timestamptz(?)", [sensor, t0, t1]).fetchone()[0]
        if not overlap:
            return none
        keys = pa.table({"track_id": pa.DictionaryArray.from_arrays(pa.array(obs.track, pa.int32()),
                                                                     pa.array(obs.names, pa.string())),
                         "t": pa.array(t_ns // 1000, pa.int64()).cast(TS),
                         "row": pa.array(np.arange(len(obs), dtype=np.int64))})
        con.register("iu_new_keys", keys)
        stored = con.execute("""
            SELECT n.row, o.x_m, o.y_m FROM iu_new_keys n JOIN (
                SELECT track_id, t, x_m, y_m FROM observations
                WHERE sensor = ? AND t BETWEEN make_timestamptz(?) AND make_timestamptz(?)) o
            ON o.track_id = n.track_id AND o.t = n.t""", [sensor, t0, t1]).to_arrow_table()
        con.unregister("iu_new_keys")
        row = stored.column("row").to_numpy()
        fresh[row] = False
        x, y = (stored.column(k).to_numpy(zero_copy_only=False).astype(float) for k in ("x_m", "y_m"))
        with np.errstate(invalid="ignore"):
            d = np.hypot(obs.cols["x_m"][row] - x, obs.cols["y_m"][row] - y)
        far = d > 0.01
        return fresh, row[far], d[far]

    def smoothed(self, key: int) -> None:
        """The tracks of `track_key` <= `key` are final: queue the batches that hold no other
        track (without waiting: a queued batch is built only when a writer thread takes it)."""
        while self.next < len(self.batches) and self.need[self.next] <= key:
            idx = self.batches[self.next]
            n = (idx.stop - idx.start) if isinstance(idx, slice) else len(idx)
            llh = None
            if self.geo is not None:
                llh, self.geo[self.next] = self.geo[self.next], None  # held by the batch only
            self.out.write(functools.partial(_batch_table, self.obs, idx, self.sensor, self.ingest_id, self.to_geo,
                                             llh), n_rows=n, wait=False)
            self.next += 1

    def close(self, register: bool = True) -> tuple[int, int]:
        """Queue the remaining batches, refresh the tracks table; with `register`, wait for the
        files and register them (else `register()` does, later)."""
        if self.n_fresh == 0:
            return 0, 0
        self.smoothed(ALL)  # every track is final now
        n_tracks = _refresh_tracks(self.con, self.obs, self.fresh, self.ingest_id)
        if register:
            self.register()
        return self.n_fresh, n_tracks

    def register(self) -> None:
        """Wait for the data files and register them in the transaction (once)."""
        if self.out is not None and not self.registered:
            self.registered = True
            try:
                self.out.close()
            finally:
                if self.geo_pool is not None:
                    self.geo_pool.close()

    def abort(self) -> None:
        if self.geo_pool is not None:
            self.geo_pool.cancel()
        if self.out is not None:
            self.out.abort()


def _refresh_tracks(con, obs: Obs, fresh: np.ndarray, ingest_id: str) -> int:
    """Track rows of the tracks that got rows: this file's aggregates merged with what the store
    held for them (an earlier file of the same track)."""
    if obs.track_aggs is not None and fresh.all():  # every row written: the smoother's extents
        g = obs.track_aggs
        touched = np.flatnonzero(g["n"] > 0)
        cnt, t0, t1 = g["n"][touched], g["t0"][touched], g["t1"][touched]
        x0, x1, y0, y1 = (g[k][touched] for k in ("x0", "x1", "y0", "y1"))
    else:
        order = obs.by_track if obs.by_track is not None else np.argsort(obs.track, kind="stable")
        if not fresh.all():
            order = order[fresh[order]]
        track = obs.track[order]
        starts = np.flatnonzero(np.r_[True, track[1:] != track[:-1]])  # rows sorted by (track, t)
        touched = track[starts]
        cnt = np.diff(np.r_[starts, len(order)])
        c = obs.cols
        t = c["t_ns"][order]
        x, y = c["x_m"][order], c["y_m"][order]
        t0, t1 = np.minimum.reduceat(t, starts), np.maximum.reduceat(t, starts)
        x0, x1 = np.fmin.reduceat(x, starts), np.fmax.reduceat(x, starts)
        y0, y1 = np.fmin.reduceat(y, starts), np.fmax.reduceat(y, starts)
        del t, x, y
    new = pa.table({
        "track_id": pa.array(obs.names[touched], pa.string()),
        "source_id": pa.array(obs.source_ids[touched], pa.string()),
        "class": pa.array(obs.track_class[touched], pa.string()),
        "class_source": pa.array([None] * len(touched) if obs.track_class_source is None
                                 else obs.track_class_source[touched], pa.string()),
        "t_start": pa.array(t0 // 1000, pa.int64()).cast(TS),
        "t_end": pa.array(t1 // 1000, pa.int64()).cast(TS),
        "n_obs": pa.array(cnt, pa.int64()),
        "x_min_m": _float(x0, len(touched)), "x_max_m": _float(x1, len(touched)),
        "y_min_m": _float(y0, len(touched)), "y_max_m": _float(y1, len(touched)),
    })
    sensor = obs.names[0].split(":", 1)[0] if len(obs.names) else ""
    add_missing_columns(con, "tracks")  # a store made before tracks.class_source
    con.register("iu_touched", new)
    if not con.execute("SELECT count(*) FROM tracks WHERE sensor = ?", [sensor]).fetchone()[0]:
        # the sensor's first tracks: nothing to merge with (what the merge below gives then,
        # without its join, delete and temporary table)
        con.execute("""
            INSERT INTO tracks BY NAME
            SELECT n.track_id, ? AS sensor, n.source_id, n.class, n.t_start, n.t_end, n.n_obs,
                   n.x_min_m, n.x_max_m, n.y_min_m, n.y_max_m, n.track_id AS linked_id,
                   ?::VARCHAR AS ingest_id, n.class_source
            FROM iu_touched n""", [sensor, ingest_id])
        con.unregister("iu_touched")
        return int(touched.size)
    con.execute("""
        CREATE OR REPLACE TEMP TABLE iu_tracks_new AS
        SELECT n.track_id, ? AS sensor, n.source_id, coalesce(k.class, n.class) AS class,
               least(n.t_start, k.t_start) AS t_start, greatest(n.t_end, k.t_end) AS t_end,
               n.n_obs + coalesce(k.n_obs, 0) AS n_obs,
               least(n.x_min_m, k.x_min_m) AS x_min_m, greatest(n.x_max_m, k.x_max_m) AS x_max_m,
               least(n.y_min_m, k.y_min_m) AS y_min_m, greatest(n.y_max_m, k.y_max_m) AS y_max_m,
               coalesce(k.linked_id, n.track_id) AS linked_id, ?::VARCHAR AS ingest_id,
               CASE WHEN k.track_id IS NULL THEN n.class_source ELSE k.class_source END AS class_source
        FROM iu_touched n LEFT JOIN tracks k ON k.track_id = n.track_id""", [sensor, ingest_id])
    con.unregister("iu_touched")
    con.execute("DELETE FROM tracks WHERE track_id IN (SELECT track_id FROM temp.iu_tracks_new)")
    con.execute("INSERT INTO tracks BY NAME SELECT * FROM temp.iu_tracks_new")
    con.execute("DROP TABLE temp.iu_tracks_new")
    return int(touched.size)

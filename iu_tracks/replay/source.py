"""What a replay reads from the store: the window, the selection, the scene, observations by window.

Everything is read columnar (DuckDB -> Arrow -> numpy). Store times are TIMESTAMPTZ (whole
microseconds); here they are int64 UTC nanoseconds (`*_ns`), bound to SQL as microseconds.
Observations are read one streamed window at a time, cut at time boundaries so one instant is
never split across two windows (one instant is one row per entity in the recording).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import duckdb
import numpy as np
import pyarrow as pa

from ..errors import InputError, StoreError
from ..timetext import iso_ns, iso_ns_array

if TYPE_CHECKING:
    from .windows import WindowScan

NS_PER_US = 1000
NS_PER_S = 1_000_000_000


def _us_ceil(t_ns: int) -> int:
    return -((-int(t_ns)) // NS_PER_US)


def _us_floor(t_ns: int) -> int:
    return int(t_ns) // NS_PER_US


@dataclass(frozen=True)
class Window:
    """The replayed interval [start_ns, end_ns], both ends included."""

    start_ns: int
    end_ns: int

    @property
    def lo_us(self) -> int:
        return _us_ceil(self.start_ns)

    @property
    def hi_us(self) -> int:
        """Exclusive upper bound in store microseconds."""
        return _us_floor(self.end_ns) + 1


@dataclass(frozen=True)
class Selection:
    """What the replay opens on: an event and its actors, or tracks; empty if nothing was asked."""

    event: dict | None = None
    tracks: tuple[str, ...] = ()
    interval_ns: tuple[int, int] | None = None

    @property
    def active(self) -> bool:
        return bool(self.tracks) or self.event is not None


@dataclass(frozen=True)
class SensorInfo:
    name: str
    kind: str | None
    model: dict | None
    width_px: int | None
    height_px: int | None
    n_obs: int = 0
    n_boxes: int = 0
    frame_per_s: float | None = None  # estimated frame rate, None for ground trackers
    median_interval_s: float | None = None  # typical sampling interval of its tracks
    classes: tuple[str, ...] = ()

    @property
    def is_camera(self) -> bool:
        from ..geo.sensors import is_camera_kind  # the model class's `is_camera`

        return self.n_boxes > 0 or is_camera_kind(self.kind)


@dataclass
class ReplayScene:
    """The small, whole-window part of a replay, read once before the observations stream."""

    window: Window | None
    selection: Selection
    sensors: dict[str, SensorInfo]
    tracks: pa.Table  # track_id, sensor, class, t_start_ns, t_end_ns, n_obs, bounds
    events: pa.Table
    n_obs: int
    site: tuple[float, float, float] | None  # the LVCS origin; None until read (before the static scene)
    messages: list[str] = field(default_factory=list)


def connect_replay(store) -> tuple[duckdb.DuckDBPyConnection, int]:
    """The replay's read-only connection, attached at the store's newest snapshot (every query of
    the replay, on it or its cursors, reads that one committed state), and the snapshot's id."""
    from ..store.snapshot import connect_pinned

    con, snapshot = connect_pinned(store, spatial=False)  # the replay's SQL needs no spatial function
    # The replay is its own pipeline (a reader thread, the builder, rerun's sink): DuckDB's
    # intra-query threads only oversubscribe the cores (measured on 2 cores: ~15 % more CPU for no
    # gain in wall time), and one thread reads a window faster than the sink writes it.
    con.execute("SET threads = 1")
    con.execute("BEGIN TRANSACTION")  # as each cursor's (cursor)
    return con, snapshot


def arrow(con, sql: str, params=None) -> pa.Table:
    """A query's result, streamed from DuckDB as Arrow record batches (one Table of their chunks)."""
    reader = con.execute(sql, params).to_arrow_reader(BATCH_ROWS)
    return pa.Table.from_batches(list(reader), schema=reader.schema)


BATCH_ROWS = 65_536  # rows per Arrow record batch streamed from a query


def _sensor_clause(sensors, column: str) -> tuple[str, list]:
    if sensors is None:
        return "", []
    return f" AND list_contains(?, {column})", [list(sensors)]


def known_sensors(con) -> list[str]:
    rows = con.execute(
        "SELECT name FROM sensors UNION SELECT DISTINCT sensor FROM tracks ORDER BY 1"
    ).fetchall()
    return [r[0] for r in rows if r[0] is not None]


def check_sensors(con, sensors) -> tuple[str, ...] | None:
    if sensors is None:
        return None
    sensors = tuple(dict.fromkeys(str(s) for s in sensors))
    known = known_sensors(con)
    missing = [s for s in sensors if s not in known]
    if missing:
        raise InputError(f"sensor {missing[0]!r} is not in the store (known: {', '.join(known) or 'none'})")
    return sensors


def event_id_of(con, given: str) -> str:
    """The id of the event whose id is `given`, or the one id that `given` begins (a prefix, as
    `iu-tracks events` lists them); InputError when there is none, or naming a few when the prefix
    begins several (replay --event and explain take ids so)."""
    if con.execute("SELECT 1 FROM events WHERE event_id = ?", [given]).fetchone():
        return given
    ids = [r[0] for r in con.execute("SELECT event_id FROM events WHERE starts_with(event_id, ?) "
                                     "ORDER BY event_id LIMIT 6", [given]).fetchall()]
    if not ids:
        n = con.execute("SELECT count(*) FROM events").fetchone()[0]
        hint = "the store has no events; run iu-tracks extract first" if n == 0 else f"the store has {n} events; list them with: iu-tracks sql STORE \"SELECT event_id, type, t_start FROM events\""
        raise InputError(f"event {given!r} is not in the store (no event id is or begins with it; {hint})")
    if len(ids) > 1:
        raise InputError(f"{given!r} begins the ids of {'more than 5' if len(ids) > 5 else len(ids)} events "
                         f"({', '.join(ids[:5])}); give more of the id")
    return ids[0]


def find_event(con, event_id: str) -> dict:
    """The event of that id, or of the one id it begins (`event_id_of`)."""
    row = con.execute(
        "SELECT event_id, type, epoch_ns(t_start), epoch_ns(t_end), track_a, track_b, object, members, "
        "CAST(attrs AS VARCHAR), sensor FROM events WHERE event_id = ?", [event_id_of(con, event_id)]).fetchone()
    keys = ("event_id", "type", "t_start_ns", "t_end_ns", "track_a", "track_b", "object", "members", "attrs", "sensor")
    return dict(zip(keys, row))


def event_actors(event: dict) -> tuple[str, ...]:
    actors = [event.get("track_a"), event.get("track_b"), *(event.get("members") or [])]
    # a site track 'cam1:12|cam2:40': its member tracks (docs/worldlines.md)
    return tuple(dict.fromkeys(m for a in actors if a for m in a.split("|")))


def sensor_tracks_of(con, tracks) -> tuple[str, ...]:
    """The sensor tracks the ids `tracks` name (a sensor, linked or site track each:
    iu_tracks.site.track_ids); InputError naming the first that names none."""
    from ..site.track_ids import not_in_store, sensor_tracks

    out: list[str] = []
    for t in dict.fromkeys(str(t) for t in tracks):
        named = sensor_tracks(con, t)
        if not named:
            raise not_in_store(con, t)
        out += named
    return tuple(dict.fromkeys(out))


def track_extent(con, tracks: tuple[str, ...]) -> tuple[int, int]:
    rows = con.execute(
        "SELECT track_id, epoch_ns(t_start), epoch_ns(t_end) FROM tracks WHERE list_contains(?, track_id)",
        [list(tracks)],
    ).fetchall()
    found = {r[0] for r in rows}
    missing = [t for t in tracks if t not in found]
    if missing:
        raise InputError(f"track {missing[0]!r} is not in the store (track ids are SENSOR:ID, e.g. cam:12)")
    return min(r[1] for r in rows), max(r[2] for r in rows)


def resolve_window(con, start_ns, end_ns, sensors, tracks, event_id, pad_s: float,
                   data_bounds=None) -> tuple[Window | None, Selection]:
    """The replay window and selection from the caller's arguments (explicit times win); without
    them, all the observations': `data_bounds()`, if given, may say where they are (first, last
    ns; None: ask the store)."""
    pad_ns = int(round(pad_s * NS_PER_S))
    selection = Selection()
    default: tuple[int, int] | None = None
    if event_id is not None:
        ev = find_event(con, str(event_id))
        actors = tuple(dict.fromkeys((*event_actors(ev), *(tracks or ()))))
        selection = Selection(event=ev, tracks=actors, interval_ns=(ev["t_start_ns"], ev["t_end_ns"]))
        default = (ev["t_start_ns"] - pad_ns, ev["t_end_ns"] + pad_ns)
    elif tracks:
        tracks = sensor_tracks_of(con, tracks)
        t0, t1 = track_extent(con, tracks)
        selection = Selection(tracks=tracks, interval_ns=(t0, t1))
        default = (t0 - pad_ns, t1 + pad_ns)
    if default is None and (start_ns is None or end_ns is None) and data_bounds is not None:
        default = data_bounds()
    if default is None and (start_ns is None or end_ns is None):
        clause, params = _sensor_clause(sensors, "sensor")
        lo, hi = con.execute(
            f"SELECT epoch_ns(min(t)), epoch_ns(max(t)) FROM observations WHERE true{clause}", params
        ).fetchone()
        if lo is None:
            ev_lo, ev_hi = con.execute("SELECT epoch_ns(min(t_start)), epoch_ns(max(t_end)) FROM events").fetchone()
            lo, hi = ev_lo, ev_hi
        default = None if lo is None else (int(lo), int(hi))
    if default is None and (start_ns is None or end_ns is None):
        if start_ns is None and end_ns is None:
            return None, selection
        default = (start_ns if start_ns is not None else end_ns, end_ns if end_ns is not None else start_ns)
    start = int(start_ns) if start_ns is not None else default[0]
    end = int(end_ns) if end_ns is not None else default[1]
    if end < start:
        from ..errors import UsageError

        raise UsageError(f"the window ends before it starts: --start {_iso(start)} is after --end {_iso(end)}")
    return Window(start, end), selection


def _iso(t_ns: int) -> str:
    return iso_ns(t_ns)


def _isos(t_ns) -> list[str]:
    """_iso of each time (int64 ns, no nulls), as one numpy conversion (the event log's times)."""
    return iso_ns_array(t_ns).tolist()


def _sensor_classes(tracks: pa.Table) -> dict[str, list[str]]:
    """Per sensor, its tracks' classes, sorted."""
    pairs = tracks.select(["sensor", "class"]).group_by(["sensor", "class"]).aggregate([])
    out: dict[str, list[str]] = {}
    for sensor, cls in sorted(zip(*(pairs.column(c).to_pylist() for c in ("sensor", "class")))):
        out.setdefault(sensor, []).append(cls)
    return out


def _median_intervals(tracks: pa.Table) -> dict[str, float]:
    """Per sensor, the median over its tracks of more than one sample of (t_end - t_start) /
    (n_obs - 1), seconds; tracks without both times are left out, sensors whose median is not > 0 too."""
    n = tracks.column("n_obs").to_numpy(zero_copy_only=False).astype(np.float64)
    t0, t1 = (tracks.column(c).to_numpy(zero_copy_only=False).astype(np.float64) for c in ("t_start_ns", "t_end_ns"))
    many = n > 1  # NaN (a null n_obs) is not
    step = (t1[many] - t0[many]) / 1e9 / (n[many] - 1)
    sensor = tracks.column("sensor").to_numpy(zero_copy_only=False)[many]
    ok = np.isfinite(step)
    out = {}
    for name in sorted(set(sensor[ok].tolist())):  # per sensor, a few
        med = float(np.median(step[ok & (sensor == name)]))
        if med > 0:
            out[name] = med
    return out


def read_sensor_rows(con, sensors) -> dict[str, tuple]:
    """The sensors table's rows (of `sensors`, or all), by name in name order: (name, kind,
    model_json text, width_px, height_px)."""
    clause, params = _sensor_clause(sensors, "name")
    rows = con.execute(
        f"SELECT name, kind, CAST(model_json AS VARCHAR), image_width_px, image_height_px FROM sensors WHERE true{clause} ORDER BY name",
        params,
    ).fetchall()
    return {r[0]: r for r in rows}


def sensor_infos(meta: dict[str, tuple], scan: "WindowScan | None", tracks: pa.Table | None) -> dict[str, SensorInfo]:
    """The replay's sensors with their observation counts in the window, from the sensors' rows
    (read_sensor_rows; {} gives what the observations alone say: what the streamed windows need,
    not the views), the window scan (None without a window; its counts) and the tracks (classes
    and typical sampling intervals)."""
    stats: dict[str, tuple] = {}
    classes: dict[str, list[str]] = {}
    interval: dict[str, float] = {}
    if scan is not None:
        stats = scan.per_sensor()
    if tracks is not None and tracks.num_rows:
        classes, interval = _sensor_classes(tracks), _median_intervals(tracks)
    out: dict[str, SensorInfo] = {}
    for name in sorted(set(meta) | set(stats) | set(classes)):
        m = meta.get(name)
        model = None
        if m is not None and m[2]:
            try:
                model = json.loads(m[2])
            except ValueError:
                raise StoreError(f"sensor {name!r} has a model_json that is not JSON: {m[2][:80]!r}") from None
        s = stats.get(name)
        fps = None
        if s is not None and s[3] and s[5] is not None and s[7] is not None and s[7] > s[6]:
            fps = (s[5] - s[4]) / ((s[7] - s[6]) / NS_PER_S)
            fps = fps if math.isfinite(fps) and fps > 0 else None
        out[name] = SensorInfo(
            name=name,
            kind=m[1] if m else None,
            model=model,
            width_px=m[3] if m else None,
            height_px=m[4] if m else None,
            n_obs=int(s[1]) if s else 0,
            n_boxes=int(s[2]) if s else 0,
            frame_per_s=fps,
            median_interval_s=interval.get(name),
            classes=tuple(classes.get(name, ())),
        )
    return out


def read_tracks(con, window: Window, sensors) -> pa.Table:
    """The tracks overlapping the window (class null as 'unknown'), by sensor, start and id, with
    their site track's label (`site_label`, `label_after_ns`: site.site_events.SITE_LABELS)."""
    from ..site.site_events import site_labels_sql

    clause, params = _sensor_clause(sensors, "sensor")
    return con.execute(
        f"WITH {site_labels_sql(con)} "
        "SELECT track_id, sensor, COALESCE(class, 'unknown') AS class, epoch_ns(t_start) AS t_start_ns, "
        "epoch_ns(t_end) AS t_end_ns, n_obs, x_min_m, x_max_m, y_min_m, y_max_m, "
        "COALESCE(lab.site_track_id, COALESCE(linked_id, track_id)) AS site_label, lab.label_after_ns "
        "FROM tracks LEFT JOIN lab ON lab.member = COALESCE(linked_id, track_id) "
        f"WHERE t_start < make_timestamptz(?) AND t_end >= make_timestamptz(?){clause} ORDER BY sensor, t_start, track_id",
        [window.hi_us, window.lo_us, *params],
    ).to_arrow_table()


def read_events(con, window: Window, sensors) -> pa.Table:
    clause = ""
    params: list = []
    if sensors is not None:
        clause = " AND (sensor IS NULL OR list_contains(?, sensor))"
        params = [list(sensors)]
    return con.execute(
        "SELECT event_id, type, epoch_ns(t_start) AS t_start_ns, epoch_ns(t_end) AS t_end_ns, track_a, track_b, "
        "object, members, CAST(attrs AS VARCHAR) AS attrs, score, sensor FROM events "
        f"WHERE t_start < make_timestamptz(?) AND t_end >= make_timestamptz(?){clause} ORDER BY t_start, event_id",
        [window.hi_us, window.lo_us, *params],
    ).to_arrow_table()


def read_objects(con) -> pa.Table:
    return con.execute(
        "SELECT name, kind, ST_AsWKB(geometry) AS wkb, ST_AsWKB(geometry_wgs84) AS wkb_wgs84 FROM objects ORDER BY name"
    ).to_arrow_table()


def read_backgrounds(con, sensors) -> pa.Table:
    clause, params = _sensor_clause(sensors, "sensor")
    return con.execute(
        "SELECT sensor, format, width_px, height_px, image, epoch_ns(t_from) AS t_from_ns FROM backgrounds "
        f"WHERE image IS NOT NULL{clause} ORDER BY sensor, t_from NULLS FIRST",
        params,
    ).to_arrow_table()


# What read_objects, read_backgrounds, read_events and tracks_with_chips give for an empty table
# (empty_tables): the replay skips their queries (each costs 15-40 ms of CPU on an empty table,
# one count of all four ~25 ms). Their schemas are the queries' own (tested).
_S, _I64 = pa.utf8(), pa.int64()
EMPTY_RESULTS = {
    "objects": pa.schema([("name", _S), ("kind", _S), ("wkb", pa.binary()), ("wkb_wgs84", pa.binary())]),
    "backgrounds": pa.schema([("sensor", _S), ("format", _S), ("width_px", pa.int32()), ("height_px", pa.int32()),
                              ("image", pa.binary()), ("t_from_ns", _I64)]),
    "events": pa.schema([("event_id", _S), ("type", _S), ("t_start_ns", _I64), ("t_end_ns", _I64), ("track_a", _S),
                         ("track_b", _S), ("object", _S), ("members", pa.list_(pa.field("l", _S))), ("attrs", _S),
                         ("score", pa.float64()), ("sensor", _S)]),
    "chips": pa.schema([("track_id", _S), ("sensor", _S), ("t_start_ns", _I64), ("t_end_ns", _I64),  # tracks_with_chips
                        ("chip_median_w", pa.int32()), ("chip_median_h", pa.int32()), ("chip_one_size", pa.bool_())]),
}


def empty_tables(con, tables) -> frozenset[str]:
    """Those of `tables` without a row (one query)."""
    counts = con.execute("SELECT " + ", ".join(f'(SELECT count(*) FROM "{t}")' for t in tables)).fetchone()
    return frozenset(t for t, n in zip(tables, counts) if n == 0)


def empty_result(table: str) -> pa.Table:
    """The replay's query of `table` (a key of EMPTY_RESULTS) when the table is empty."""
    return EMPTY_RESULTS[table].empty_table()


def cursor(con):
    """A new cursor on the store's connection, on the store's catalog (for another thread), in a
    read transaction of its own (DuckLake keeps what it read of the catalog for the transaction:
    ~2 ms less per query)."""
    cur = con.cursor()
    cur.execute(f"USE {_catalog()}")
    cur.execute("BEGIN TRANSACTION")
    return cur


def _catalog() -> str:
    from ..store import CATALOG

    return CATALOG


def read_site(con) -> tuple[float, float, float]:
    """The site's LVCS origin (lat, lon degrees, height m)."""
    row = con.execute("SELECT lat0_deg, lon0_deg, h0_m FROM sites LIMIT 1").fetchone()
    if row is None:
        raise StoreError("the store has no site row (was it made with iu-tracks init?)")
    return tuple(float(v) for v in row)

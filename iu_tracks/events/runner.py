"""`run_extract`: events from the store's tracks, incremental and idempotent, in one transaction.

A run covers a window per sensor. An event belongs to the window that holds its t_start (and the
sensor of its track_a); the run reads `margin` seconds of data on both sides of the window, and
more on the right while an event it owns might still go on, so events straddling an edge come out
whole, once. It then deletes the stored events of its window and inserts the new ones, so a
re-run gives the same events with the same ids.

Without --since/--until the window of each sensor starts at its watermark (the point up to which
earlier runs' events are final, in `extract_watermarks`) or at the earliest track ingested since
the last extract, and runs to the end of the data. Events near the end of the data are provisional
(a track may go on in the next ingest): the watermark stays before them, so the next run redoes
them. A change of rule set restarts a sensor from the beginning (watermarks.py). A run is three
stages: `_plan_run` (rule set, tracks, windows), `_events_of` (site tracks, events) and
`_store_events` (events replaced, watermarks, the run's row).

pandas, pyarrow and the engine are imported where they are used: `iu-tracks extract` imports
pandas on a thread of its own while this one opens the store (commands/extract.py).
"""

from __future__ import annotations

import hashlib
import json
import logging
import sys
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import TYPE_CHECKING

import numpy as np

from ..errors import UsageError
from ..store import CATALOG, transact
from ..timetext import iso_ns
from . import in_pixels, ruleset
from .partitions import extract_partitioned, extract_windows  # noqa: F401 (extract_windows: the Dask tasks')
from .partitions import owned as _owned
from .reads import NEG, POS
from .reads import read_obs as _read_obs
from .reads import catalog_rows as _catalog_rows
from .reads import read_objects as _read_objects
from .reads import read_tracks as _read_tracks
from .reads import ts_param as _ts
from .reads import without_position as _without_position
from .rules import load_rules
from .watermarks import WATERMARK_COLUMNS, WATERMARK_TABLE  # noqa: F401 (the runner's table: tests')
from .watermarks import _watermarks, _windows, ensure_tables

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger("iu_tracks")

NS = 1_000_000_000
# an event's attrs as stored: json.dumps(attrs, sort_keys=True), by one encoder for all (json.dumps
# makes a new one per call: a third of the encoding's time)
_ATTRS_JSON = json.JSONEncoder(sort_keys=True).encode


def event_ids(df: pd.DataFrame) -> list[str]:
    """Stable ids: a hash of type, actors, object and t_start (microseconds, as stored)."""
    out, seen = [], {}
    # (the columns as lists: an Arrow-backed column iterated value by value costs ~6 us a value)
    cols = (df["type"].tolist(), df["members"].tolist(), df["object"].tolist(), df["t_start_ns"].tolist())
    for typ, members, obj, t0 in zip(*cols):
        key = f"{typ}|{';'.join(members)}|{obj if obj is not None else ''}|{int(t0) // 1000}"
        h = hashlib.sha256(key.encode()).hexdigest()[:24]
        n = seen.get(h, 0)
        seen[h] = n + 1
        out.append(h if n == 0 else f"{h}-{n + 1}")  # same start, same actors: ordered by t_end
    return out


def _iso(ns) -> str | None:
    if ns is None or ns in (NEG, POS):
        return None
    return iso_ns(ns)


def _sensor_extents(tracks: pd.DataFrame) -> dict[str, tuple[int, int]]:
    """{sensor: (first t_start, last t_end)} of the linked tracks (`_read_tracks`: a linked track's
    fragments are of one sensor, so these are its fragments' too), sensors in order. From the
    tracks read once, not a second scan of the table (its DuckLake files grow with every ingest)."""
    import pandas as pd

    t = tracks[tracks["sensor"].notna()]
    if not len(t):
        return {}
    g = pd.DataFrame({"sensor": t["sensor"].to_numpy(object), "a": t["t_start_ns"].to_numpy(np.int64),
                      "b": t["t_end_ns"].to_numpy(np.int64)}).groupby("sensor", sort=True)
    a, b = g["a"].min(), g["b"].max()
    return {s: (int(x), int(y)) for s, x, y in zip(a.index, a.to_numpy(), b.to_numpy())}


def run_extract(store, rules_path=None, since_ns=None, until_ns=None, progress=None, executor=None,
                per_sensor: bool = False, partition_s: float | None = None) -> dict:
    """Extract the events of a window of the store (all of it by default, incrementally) and store them.

    `since_ns` / `until_ns` (int64 UTC ns) give an explicit window [since, until) for every
    sensor; with neither, each sensor resumes from its watermark. `progress(stage, done, total)`
    is called as the run goes. `executor` (a `distributed.DaskExecutor`) computes the windows'
    events on a Dask cluster instead of in this process; the run still commits once, here. Here,
    time partitions of `partition_s` (default: partitions.PARTITION_S) run two at a time.
    A store with more than one sensor has its events made on site tracks (iu_tracks.site.site_events),
    unless `per_sensor`. Returns a summary: run_id, window, counts by type, and more.
    """
    run = _Run(store=store, rules_path=rules_path, since_ns=since_ns, until_ns=until_ns, progress=progress,
               executor=executor, per_sensor=per_sensor, partition_s=partition_s,
               run_id="extract-" + datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:8],
               started=datetime.now(timezone.utc))

    def body(con):
        # a shared catalog may make this run again (commit conflict): everything is read here,
        # the rule set too (on this connection: attaching the store again costs 0.1-0.3 s)
        plan = _plan_run(con, run)
        ev, n_obs, sensor_of = _events_of(con, run, plan)
        return _store_events(con, run, plan, ev, n_obs, sensor_of)

    # (no spatial extension: GEOMETRY columns and ST_AsWKB, all a run uses, are DuckDB's own)
    win_lo, win_hi, counts, details, n_sensors, rules = transact(
        store, body, " ".join(["iu-tracks", *sys.argv[1:]]) or "run_extract", scope="extract", spatial=False)
    run.step(2)
    return {"run_id": run.run_id, "window": (_iso(win_lo), _iso(win_hi)), "counts": counts, "rules": rules.sha256,
            "rules_file": rules.source,
            "n_sensors": n_sensors,  # sensors with tracks in the store (site tracks need two)
            **{k: details[k] for k in ("n_events", "n_obs", "deleted", "incremental", "sensors", "obs_without_position",
                                "site", "per_sensor")}}


STAGES = ("read", "extract", "write")


@dataclass
class _Run:
    """What a `run_extract` call was asked for (its arguments, id and start)."""

    store: object
    rules_path: object
    since_ns: int | None
    until_ns: int | None
    progress: object
    executor: object
    per_sensor: bool
    partition_s: float | None
    run_id: str
    started: datetime

    @property
    def incremental(self) -> bool:
        return self.since_ns is None and self.until_ns is None

    def step(self, i: int, name: str | None = None) -> None:
        if self.progress:
            self.progress(name or STAGES[i], i, len(STAGES))


@dataclass
class _Plan:
    """What a run read before extracting: the rule set, the store's state and the windows."""

    rules_file: object
    rules: object
    M: int                 # the rules' margin, ns
    runs_seen: object      # the last row of `runs` when the run read
    snapshot_read: int     # the DuckLake snapshot the run read
    tracks: pd.DataFrame   # the linked tracks (_read_tracks)
    extents: dict          # {sensor: (first t_start, last t_end)} of the tracks
    site: bool             # events on site tracks
    sha: str               # the rule set's hash (with ':site' for site tracks)
    windows: dict          # {sensor: (lo, hi)} to extract
    no_pos: int            # observations without a ground position
    watermarked: set | None  # the sensors with a watermark row (an incremental run's; else None)
    rows: dict             # the tables' committed rows as the catalog counts them (reads.catalog_rows)
    models: dict           # {sensor: model_json} of the store's sensors (read once: the rules' and site tracks')
    # set by _events_of:
    active: dict = field(default_factory=dict)  # the windows extracted (those with data)
    data_end: int = NEG    # the last t_end of the store's tracks
    site_counts: dict | None = None  # the site tables' counts (SiteView.counts)


def _plan_run(con, run: _Run) -> _Plan:
    """The rule set, the store's extents and the run's windows (the run's "read" stage)."""
    rules_file, rules, models = _rules_for(run.store, run.rules_path, run.executor, con)
    ensure_tables(con)
    run.step(0)
    runs_seen = con.execute("SELECT max(rowid) FROM runs").fetchone()[0]
    snapshot_read = con.execute(f"SELECT id FROM ducklake_current_snapshot('{CATALOG}')").fetchone()[0]
    tracks = _read_tracks(con)
    rows = _catalog_rows(con)
    extents = _sensor_extents(tracks)
    site = not run.per_sensor and len(extents) > 1
    if site and run.executor is not None:
        raise UsageError("--executor dask makes events per sensor track: add --per-sensor on a store of "
                         f"{len(extents)} sensors")
    sha = hashlib.sha256((rules.sha256 + ":site").encode()).hexdigest() if site else rules.sha256
    watermarked = set() if run.incremental else None
    windows = _windows(con, extents, sha, run.since_ns, run.until_ns, watermarked, rows)
    no_pos = _without_position(con)
    if no_pos:
        log.warning("%d observations have no ground position (x_m, y_m NULL) and take no part in events", no_pos)
    return _Plan(rules_file, rules, int(rules.margin_s() * NS), runs_seen, snapshot_read, tracks, extents, site,
                 sha, windows, no_pos, watermarked, rows, models)


def _events_of(con, run: _Run, plan: _Plan):
    """The run's events (its "extract" stage): (events, observations read, track -> sensor); the
    windows extracted, the end of the data and the site counts are set on `plan`."""
    tracks = plan.tracks
    objects = _read_objects(con, plan.rows)
    extents, M = plan.extents, plan.M
    sensor_of = {} if plan.site else dict(zip(tracks["track_id"], tracks["sensor"]))  # (site: the site tracks')
    plan.data_end = max((e for _, e in extents.values()), default=NEG)
    active = {s: w for s, w in plan.windows.items() if w[0] <= extents[s][1] and w[1] > extents[s][0] - M}
    read, plan.site_counts, run_rules = [], None, plan.rules
    reader = (lambda lo, hi: _read_obs(con, lo, hi))
    if plan.site and active:
        run.step(1, "site tracks")  # the association: a phase of its own
        active, tracks, reader, plan.site_counts = _site_plan(con, tracks, plan.windows, M, run.incremental,
                                                              run.run_id, plan.models, plan.snapshot_read)
        sensor_of = dict(zip(tracks["track_id"], tracks["sensor"]))
        run_rules = _site_events().site_rules(plan.rules)
    if run.executor is None:
        phase = (lambda name: run.step(1, name)) if run.progress else None
        ev, n_obs = extract_partitioned(reader, tracks, objects, run_rules, active, extents, sensor_of, plan.data_end,
                                        context=read, partition_s=run.partition_s, phase=phase)
    else:  # (extract_windows names its own phases: read observations, extract)
        run.step(1)
        from .distributed import dask_extract

        ev, n_obs = dask_extract(run.executor, run.store, plan.rules_file, active, extents, tracks, objects,
                                 sensor_of, plan.data_end)
    if plan.rules.composites and len(ev):
        ev = _with_composites(con, ev, read[0] if read else None, tracks, plan.rules, active, sensor_of)
    plan.active = active
    return ev, n_obs, sensor_of


def _store_events(con, run: _Run, plan: _Plan, ev, n_obs, sensor_of):
    """The run's "write" stage: its windows' events replaced, the watermarks and the run's row."""
    run.step(2)
    active, extents = plan.active, plan.extents
    deleted = _delete_windows(con, active, plan.rows)
    _insert(con, ev, run.run_id, sensor_of)
    safe = {}
    if run.incremental:
        ext = {k: (a, plan.data_end) for k, (a, _) in extents.items()} if plan.site else extents  # one window
        safe = _watermarks(con, ev, sensor_of, ext, active, plan.sha, run.run_id, plan.M, plan.watermarked)
    details = {  # counts and sensors: _record_run's
        "counts": None, "n_events": int(len(ev)), "n_obs": int(n_obs), "deleted": int(deleted),
        "incremental": run.incremental, "rules_source": plan.rules.source, "rules_name": plan.rules.name,
        "obs_without_position": int(plan.no_pos), "runs_seen": plan.runs_seen, "snapshot_read": plan.snapshot_read,
        "site": plan.site_counts, "per_sensor": not plan.site}
    win_lo, win_hi, counts = _record_run(con, run.run_id, run.started, plan.rules, ev, active, extents, safe, details)
    return win_lo, win_hi, counts, details, len(extents), plan.rules


def _rules_for(store, rules_path, executor, con):
    """(path, rule set, {sensor: model_json}) of a run: the file given, else the one the store's
    ingest profiles name (ruleset.py), else the default; in pixels for an image-only camera's
    store (in_pixels.py). `con`: the run's connection to the store. The sensors are read once
    here, for the rule set and the site tracks' covariance (a statement costs DuckLake 5-10 ms)."""
    if rules_path is None:
        rules_path = ruleset.named_by_store(store, con)
    sensors = con.execute("SELECT name, kind, model_json FROM sensors").fetchall()
    rules = in_pixels.for_store(store, load_rules(rules_path), executor, con, sensors)
    return rules_path, rules, {name: model for name, _, model in sensors}


def _record_run(con, run_id, started, rules, ev, active, extents, safe, details):
    """The run's row in `runs` (its window, counts and `details`, completed here with the counts
    and each sensor's window): (window start, window end, counts by type)."""
    incremental = details["incremental"]
    counts = {k: int(v) for k, v in ev["type"].value_counts().sort_index().items()}
    win_lo = min((w[0] for w in active.values()), default=None)
    win_hi = max((w[1] for w in active.values()), default=None)
    if incremental and active:
        win_hi = max(extents[s][1] for s in active)
    details["counts"] = counts
    details["sensors"] = {s: {"from": _iso(w[0]), "to": _iso(w[1]) if not incremental else _iso(extents[s][1]),
                              "final_until": _iso(safe.get(s)) if incremental else None}
                          for s, w in active.items()}
    con.execute(
        "INSERT INTO runs (run_id, kind, started, finished, window_start, window_end, rules, status, command, details) "
        "VALUES (?, 'extract', ?, ?, ?, ?, ?, 'ok', ?, ?)",
        [run_id, started, datetime.now(timezone.utc),
         None if win_lo in (None, NEG) else _ts(win_lo), None if win_hi in (None, POS) else _ts(win_hi),
         rules.sha256, " ".join(["iu-tracks", *sys.argv[1:]]), json.dumps(details)])
    return win_lo, win_hi, counts


def _site_events():
    """iu_tracks.site.site_events, imported when a run makes site tracks (a one-sensor extract
    never uses it; it no longer brings scipy's packages: iu_tracks.numeric)."""
    from ..site import site_events

    return site_events


def _site_plan(con, tracks, windows, M, incremental, run_id, models, snapshot):
    """Site tracks for this run (one read of the observations, iu_tracks.site.site_events): one
    window for every sensor (moved back to a site track whose membership changed), the engine's
    site tracks, the reader of the fused observations, and the site tables written. `models`:
    {sensor: model_json}; `snapshot`: the DuckLake snapshot the run read."""
    lo = min(w[0] for w in windows.values())
    hi = max(w[1] for w in windows.values())
    site_events = _site_events()
    lo, view, reader = site_events.plan(con, tracks, lo, hi, M, incremental,
                                        lambda a, b: _read_obs(con, a, b, image=True), models=models)
    counts = site_events.write(con, view, run_id, snapshot=snapshot)
    return {s: (lo, hi) for s in windows}, view.tracks, reader, counts


def _with_composites(con, ev, read, tracks, rules, windows, sensor_of) -> pd.DataFrame:
    """The run's primitive events plus the composites it owns, recognised over them, the
    primitive events of the run's margins (`read`, when extracted here) and the stored primitive
    events of earlier runs within the margin of the windows (a convoy that began in the previous
    window, or goes on into the next one already extracted)."""
    import pandas as pd

    from . import composite

    ctx = _stored_context(con, rules, windows)
    parts = [x for x in (ev, read, ctx) if x is not None and len(x)]
    base = pd.concat(parts, ignore_index=True) if len(parts) > 1 else ev
    if len(parts) > 1:  # an event both read again and stored once
        base = base.drop_duplicates(["type", "track_a", "track_b", "object", "t_start_ns"]).reset_index(drop=True)
    data = None
    if any(c.tracks for c in rules.composites):  # [[composite.X.tracks]] tests read the samples
        from .composite_tracks import from_store

        data = from_store(con)
    from .composite_lang import store_object_properties

    comp = composite.recognise(base, dict(zip(tracks["track_id"], tracks["class"])), rules, tracks=data,
                               objects=store_object_properties(con, rules))
    comp = _owned(comp, sensor_of, windows)
    if not len(comp):
        return ev
    return pd.concat([ev, comp], ignore_index=True)


def _stored_context(con, rules, windows) -> pd.DataFrame:
    """Stored primitive events outside the run's windows, within `margin` of them."""
    import pandas as pd

    from . import engine

    M = int(rules.margin_s() * NS)
    skip = [c.type for c in rules.composites]
    parts = []
    for s, (lo, hi) in windows.items():
        cond, params = ["sensor = ?", "NOT list_contains(?, type)"], [s, skip]
        inside = []
        if lo != NEG:
            cond.append("t_end >= ?")
            params.append(_ts(lo - M))
            inside.append("t_start >= ?")
            params_in = [_ts(lo)]
        else:
            params_in = []
        if hi != POS:
            cond.append("t_start <= ?")
            params.append(_ts(hi + M))
            inside.append("t_start < ?")
            params_in.append(_ts(hi))
        if not inside:
            continue  # the window is everything: nothing outside it
        q = (f"SELECT type, epoch_ns(t_start) AS t_start_ns, epoch_ns(t_end) AS t_end_ns, track_a, track_b, "
             f"object, members, CAST(attrs AS VARCHAR) AS attrs, score FROM events "
             f"WHERE {' AND '.join(cond)} AND NOT ({' AND '.join(inside)})")
        parts.append(con.execute(q, params + params_in).fetch_df())
    if not parts:
        return engine.empty_events()
    df = pd.concat(parts, ignore_index=True)
    if not len(df):
        return engine.empty_events()
    df["members"] = [list(m) for m in df["members"]]
    df["attrs"] = [json.loads(a) if a else {} for a in df["attrs"]]
    df["t_start_ns"] = df["t_start_ns"].astype(np.int64)
    df["t_end_ns"] = df["t_end_ns"].astype(np.int64)
    return df[engine.EVENT_COLUMNS]


def _window_condition(windows: dict) -> tuple[str, list]:
    """A WHERE condition (and its parameters) of the events whose sensor and t_start are in their
    sensor's window: one term per distinct window, its sensors in a list (a run of site tracks
    has one window for every sensor)."""
    by = {}
    for s, w in sorted(windows.items()):
        by.setdefault(w, []).append(s)
    terms, params = [], []
    for (lo, hi), sensors in by.items():
        cond = ["list_contains(?, sensor)"]
        params.append(sensors)
        if lo != NEG:
            cond.append("t_start >= ?")
            params.append(_ts(lo))
        if hi != POS:
            cond.append("t_start < ?")
            params.append(_ts(hi))
        terms.append("(" + " AND ".join(cond) + ")")
    return " OR ".join(terms), params


def _delete_windows(con, windows: dict, rows: dict | None = None) -> int:
    """Delete the stored events of the windows (and their members): the number deleted. One
    statement for every sensor (each costs DuckLake a look at the table's files and snapshots);
    none when `rows` (reads.catalog_rows) says the store holds no event."""
    if not windows or rows is not None and not rows.get("events"):
        return 0
    where, params = _window_condition(windows)
    n = con.execute(f"SELECT count(*) FROM events WHERE {where}", params).fetchone()[0]
    if n:  # (a DELETE that finds nothing still costs a scan of both tables)
        con.execute(f"DELETE FROM event_members WHERE event_id IN (SELECT event_id FROM events WHERE {where})", params)
        con.execute(f"DELETE FROM events WHERE {where}", params)
    return int(n)


def _insert(con, ev: pd.DataFrame, run_id: str, sensor_of: dict) -> None:
    if not len(ev):
        return
    import pyarrow as pa

    ids = event_ids(ev)
    members_, attrs_, track_a = [list(m) for m in ev["members"].tolist()], ev["attrs"].tolist(), ev["track_a"].tolist()
    ts = pa.timestamp("us", tz="UTC")
    table = pa.table({
        "event_id": pa.array(ids, pa.string()),
        "type": pa.array(ev["type"].tolist(), pa.string()),
        "t_start": pa.array((ev["t_start_ns"].to_numpy(np.int64) // 1000), pa.int64()).cast(ts),
        "t_end": pa.array((ev["t_end_ns"].to_numpy(np.int64) // 1000), pa.int64()).cast(ts),
        "track_a": pa.array(track_a, pa.string()),
        "track_b": pa.array(ev["track_b"].tolist(), pa.string()),
        "object": pa.array(ev["object"].tolist(), pa.string()),
        "members": pa.array(members_, pa.list_(pa.string())),
        "attrs": pa.array([_ATTRS_JSON(a) for a in attrs_], pa.string()),
        "score": pa.array(ev["score"].to_numpy(np.float64), pa.float64()),
        "sensor": pa.array([sensor_of.get(a) for a in track_a], pa.string()),
        "run_id": pa.array([run_id] * len(ev), pa.string()),
    })
    con.register("_new_events", table)
    con.execute("INSERT INTO events (event_id, type, t_start, t_end, track_a, track_b, object, members, attrs, "
                "score, sensor, run_id) SELECT event_id, type, t_start, t_end, track_a, track_b, object, members, "
                "attrs::JSON, score, sensor, run_id FROM _new_events")
    con.unregister("_new_events")
    eids, tids, roles, ords = [], [], [], []
    for eid, members, attrs in zip(ids, members_, attrs_):
        named = attrs.get("roles") if isinstance(attrs, dict) else None  # composites name their roles
        for k, m in enumerate(members):
            eids.append(eid)
            tids.append(m)
            roles.append(named[k] if named and k < len(named) else ("a" if k == 0 else ("b" if k == 1 else "member")))
            ords.append(k)
        support = attrs.get("support") if isinstance(attrs, dict) and named else None
        for k, sid in enumerate(support or (), start=len(members)):
            eids.append(eid)
            tids.append(sid)  # a supporting primitive event's id (role 'support')
            roles.append("support")
            ords.append(k)
    mem = pa.table({"event_id": pa.array(eids, pa.string()), "track_id": pa.array(tids, pa.string()),
                    "role": pa.array(roles, pa.string()), "ord": pa.array(ords, pa.int32())})
    con.register("_new_members", mem)
    con.execute("INSERT INTO event_members SELECT event_id, track_id, role, ord FROM _new_members")
    con.unregister("_new_members")

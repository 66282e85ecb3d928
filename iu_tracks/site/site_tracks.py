"""`compute_site_tracks`: the store's tracks of several sensors associated into `site_tracks`.

Reads the smoothed states per (linked) sensor track and whole second, propagates each sensor's
pixel noise through its model (iu_tracks.site.worldlines), associates, and replaces the
`site_tracks` and `site_track_links` tables in one transaction. The whole store is associated
each time (not incremental yet); the same store gives the same ids.
"""

from __future__ import annotations

import functools
import json
import logging
from datetime import datetime, timezone

import numpy as np
import pandas as pd

from ..errors import InputError
from ..store import transact
from ..store.schema import TABLES
from .worldlines import AssociationParams, associate, position_covariance

log = logging.getLogger("iu_tracks")
NS = 1_000_000_000


def ensure_tables(con) -> None:
    """Create the site-track tables in a store made before they existed (inside a writer transaction)."""
    for table in ("site_tracks", "site_track_links"):
        body = ", ".join(f'"{c}" {t}' for c, t, _ in TABLES[table])
        con.execute(f'CREATE TABLE IF NOT EXISTS "{table}" ({body})')


def read_per_second(con) -> pd.DataFrame:
    """One row per (linked sensor track, whole UTC second): mean smoothed position (raw where no
    smoothed one), velocity and image point."""
    return con.execute("""
        SELECT COALESCE(tr.linked_id, o.track_id) AS track, any_value(o.sensor) AS sensor,
               any_value(COALESCE(tr.class, 'unknown')) AS cls,
               CAST(floor(epoch_ns(o.t) / 1e9) AS BIGINT) AS s,
               avg(COALESCE(o.x_smooth_m, o.x_m)) AS x, avg(COALESCE(o.y_smooth_m, o.y_m)) AS y,
               avg(COALESCE(o.vx_mps, 0)) AS vx, avg(COALESCE(o.vy_mps, 0)) AS vy,
               avg(o.u_px) AS u, avg(o.v_px) AS v
        FROM observations o JOIN tracks tr ON tr.track_id = o.track_id
        WHERE o.x_m IS NOT NULL AND o.y_m IS NOT NULL
        GROUP BY 1, 4 ORDER BY 1, 4
    """).fetch_df()


def add_covariance(con, sec: pd.DataFrame, params: AssociationParams, models: dict | None = None) -> pd.DataFrame:
    """sec with cxx, cxy, cyy (m^2): each sensor's model Jacobian at the image point, or
    ground_sigma_m for a sensor without one (or a second without an image point). `models`:
    {sensor: model_json} of the store's sensors where the caller has them (None: read on `con`)."""
    stored = models if models is not None else (
        dict(con.execute("SELECT name, model_json FROM sensors").fetchall()) if len(sec) else {})
    cov = np.full((len(sec), 3), np.nan)
    uv_all, s_all = sec[["u", "v"]].to_numpy(float), sec["s"].to_numpy(np.int64)
    for name, idx in sec.groupby("sensor").indices.items():
        uv = uv_all[idx]
        has = np.isfinite(uv).all(axis=1)
        try:
            model = _model_of(name, stored.get(name))
            t = (s_all[idx][has] * NS + NS // 2).astype(np.int64)
            cov[idx[has]] = position_covariance(model, uv[has], t, params)
        except InputError:  # a ground sensor: no image model
            pass
    g2, f2 = params.ground_sigma_m ** 2, params.floor_m ** 2
    bad = ~np.isfinite(cov).all(axis=1)
    cov[bad] = [g2 + f2, 0.0, g2 + f2]
    return sec.assign(cxx=cov[:, 0], cxy=cov[:, 1], cyy=cov[:, 2])


@functools.lru_cache(maxsize=64)
def _model_of(name: str, model_json: str | None):
    """A sensor's model from its stored definition, built once per definition (a process that
    extracts hour after hour rebuilds none): the same definition gives the same model."""
    if model_json is None:
        raise InputError(f"sensor {name!r} is not in the store")
    from ..ingest.sensors import model_from_dict

    return model_from_dict(json.loads(model_json))


def appearance_of(con):
    """The hand-offs' appearance term: the tracks' chip histograms, or None when the store has no chips."""
    from .appearance import track_histograms

    if con.execute("SELECT count(*) FROM (SELECT 1 FROM chips LIMIT 1)").fetchone()[0] == 0:
        return None
    return lambda tracks: track_histograms(con, tracks)


def _track_intervals(con, only: list | None = None) -> pd.DataFrame:
    """Per linked track (of `only`; None: every one): sensor, first and last sample."""
    q = """SELECT COALESCE(linked_id, track_id) AS track, min(sensor) AS sensor,
               min(t_start) AS t_start, max(t_end) AS t_end, epoch_ns(min(t_start)) AS first_ns
        FROM tracks {} GROUP BY 1"""
    if only is None:
        return con.execute(q.format("")).fetch_df()
    con.register("_only", pd.DataFrame({"track": pd.Series(only, dtype=object)}))
    try:
        return con.execute(q.format("WHERE COALESCE(linked_id, track_id) IN (SELECT track FROM _only)")).fetch_df()
    finally:
        con.unregister("_only")


def site_track_rows(mem: pd.DataFrame, links: pd.DataFrame, intervals: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The site_tracks rows (and the links, named by their site track) from the association."""
    from .groups import group_bounds, group_classes

    m = _with_intervals(mem, intervals)
    # each site track's members in order (g, first sample, id): one lexsort of integer keys
    order = np.lexsort((pd.factorize(m["track"], sort=True)[0], m["first_ns"].to_numpy(np.int64), m["g"].to_numpy()))
    m = m.take(order).reset_index(drop=True)
    start, end = group_bounds(m["g"].to_numpy())
    track, sensor = m["track"].tolist(), m["sensor"].tolist()
    ids = ["|".join(track[a:b]) for a, b in zip(start, end)]  # (site_track_names)
    gi = np.repeat(np.arange(len(ids)), end - start)  # each member's site track, by position
    at = pd.Index(track).get_indexer(links["track_a"])  # each link's track_a's member row (-1: none)
    lk = links.assign(site_track_id=pd.Series(np.asarray(ids + [np.nan], dtype=object)[np.where(at >= 0, gi[at], -1)],
                                              index=links.index, dtype=m["track"].dtype))
    best = np.full(len(ids), np.inf)  # the least score of each site track's links (NaN skipped; none: 1)
    np.fmin.at(best, gi[at[at >= 0]], links["score"].to_numpy(float)[at >= 0])
    member = [{"track_id": a, "sensor": b, "t_start": c, "t_end": d}
              for a, b, c, d in zip(track, sensor, m["t_start"], m["t_end"])]
    last = np.lexsort((m["t_end"].array.asi8, gi))[end - 1] if len(ids) else end  # the latest end of each
    rows = pd.DataFrame({
        "site_track_id": pd.Series(ids, dtype=m["track"].dtype if len(ids) else object),
        "class": group_classes(m).reindex(m["g"].to_numpy()[start]).to_numpy(),
        "t_start": m["t_start"].iloc[start].reset_index(drop=True),  # (the first member's: sorted by start)
        "t_end": m["t_end"].iloc[last].reset_index(drop=True),
        "n_members": end - start,
        "sensors": [sorted(set(sensor[a:b])) for a, b in zip(start, end)],
        "members": [member[a:b] for a, b in zip(start, end)],
    })
    rows["score"] = np.where(np.isinf(best), 1.0, best)
    return rows, lk


def _with_intervals(mem: pd.DataFrame, intervals: pd.DataFrame) -> pd.DataFrame:
    """mem with its tracks' t_start, t_end and first_ns (`intervals`, one row per track): side by
    side where both list the same tracks in the same order (extract's), else by a merge."""
    iv = intervals[["track", "t_start", "t_end", "first_ns"]]
    if len(iv) == len(mem) and bool((iv["track"].to_numpy(object) == mem["track"].to_numpy(object)).all()):
        return mem.assign(**{c: iv[c].to_numpy() if c == "first_ns" else iv[c].set_axis(mem.index)
                             for c in ("t_start", "t_end", "first_ns")})
    return mem.merge(iv, on="track")


def _fingerprint(con, params: AssociationParams, snap: int | None = None) -> str:
    """What the association reads, in short: the store's snapshot it reads (`snap` where the
    caller read it) and the parameters (not a hash of every track: that grows with the store's
    history)."""
    from ..store import CATALOG

    if snap is None:
        snap = con.execute(f"SELECT id FROM ducklake_current_snapshot('{CATALOG}')").fetchone()[0]
    return f"snapshot:{snap}:{params!r}"


def _last_fingerprint(con) -> str | None:
    row = con.execute("SELECT details->>'fingerprint' FROM runs WHERE kind = 'associate' "
                      "ORDER BY started DESC LIMIT 1").fetchone()
    return row[0] if row else None


def _unchanged(con, params: AssociationParams) -> bool:
    """Whether the last association read the tracks as they are, with these parameters: no
    commit after the snapshot it read changed the tracks (nor observations, site objects; a
    compaction does not count)."""
    last = _last_fingerprint(con) or ""
    snap, _, p = last.removeprefix("snapshot:").partition(":")
    if not last.startswith("snapshot:") or p != repr(params) or not snap.isdigit():
        return False  # (a fingerprint of an earlier version: associated again, once)
    from ..events.watermarks import _input_changed_since

    return not _input_changed_since(con, int(snap))


def compute_site_tracks(store, params: AssociationParams = AssociationParams(), if_changed: bool = False) -> dict:
    """Associate the store's tracks across sensors and replace its site tracks; returns counts.
    `if_changed`: do nothing (and say `skipped`) when neither the tracks nor the parameters have
    changed since the last association run."""
    from ..store import connect

    run_id = "associate-" + datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
    if if_changed:
        con = connect(store)
        try:
            same = _unchanged(con, params)
        finally:
            con.close()
        if same:
            return {"skipped": True}

    def body(con):
        ensure_tables(con)
        fingerprint = _fingerprint(con, params)
        sec = read_per_second(con)
        if sec.empty:
            mem = pd.DataFrame(columns=["track", "sensor", "cls", "t0", "t1", "g"])
            links = pd.DataFrame(columns=["kind", "track_a", "track_b", "t0_s", "t1_s", "gap_s", "distance_m", "score"])
        else:
            mem, links = associate(add_covariance(con, sec, params), params, appearance_of(con))
        rows, lk = site_track_rows(mem, links, _track_intervals(con))
        rows["run_id"] = run_id
        lk = lk.assign(run_id=run_id,
                       t_start=pd.to_datetime(lk["t0_s"].astype("int64"), unit="s", utc=True),
                       t_end=pd.to_datetime(lk["t1_s"].astype("int64"), unit="s", utc=True))
        con.execute("DELETE FROM site_tracks")
        con.execute("DELETE FROM site_track_links")
        cols = [c for c, _, _ in TABLES["site_tracks"]]
        con.register("_st", rows[cols])
        con.execute(f"INSERT INTO site_tracks SELECT {', '.join(cols)} FROM _st")
        lcols = [c for c, _, _ in TABLES["site_track_links"]]
        con.register("_stl", lk[lcols])
        con.execute(f"INSERT INTO site_track_links SELECT {', '.join(lcols)} FROM _stl")
        kinds = lk["kind"].value_counts()
        details = {"site_tracks": int(len(rows)), "multi_member": int((rows["n_members"] > 1).sum()),
                   "overlaps": int(kinds.get("overlap", 0)), "handoffs": int(kinds.get("handoff", 0)),
                   "fingerprint": fingerprint}
        now = datetime.now(timezone.utc)
        con.execute("INSERT INTO runs (run_id, kind, started, finished, status, command, details) "
                    "VALUES (?, 'associate', ?, ?, 'ok', 'associate', ?)", [run_id, now, now, json.dumps(details)])
        return details

    return transact(store, body, "associate", scope="extract")


def sensor_count(con) -> int:
    return int(con.execute("SELECT count(DISTINCT sensor) FROM tracks").fetchone()[0])

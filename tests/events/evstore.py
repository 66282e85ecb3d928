"""Write a generated scene into a real store (init_store + writer, rows inserted directly)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa

from iu_tracks.store import Site, init_store, writer


def scene_store(path, scene, rng, **obs_kw):
    """A store holding the scene's fragments (tracks.linked_id set as the linker would), and objects.

    Returns (store path, obs, tracks) where obs/tracks are the linked view the engine sees.
    """
    obs, tracks = scene.observations(rng, **obs_kw)
    store = init_store(path, Site(48.0, 11.0, 500.0))
    write_rows(store, obs, scene)
    return store, obs, tracks


def split_by_start(obs, t_split_ns):
    """Two ingests: the fragments (rows of `obs`) whose linked track starts before / after t_split."""
    start = obs.groupby("track_id")["t_ns"].transform("min")
    first = obs[start < t_split_ns]
    return first, obs[start >= t_split_ns]


def _ts(ns):
    return pa.array(np.asarray(ns, np.int64) // 1000, pa.int64()).cast(pa.timestamp("us", tz="UTC"))


def write_rows(store, obs, scene, ingest_id=None, objects=True):
    cls = {m.track_id: m.cls for m in scene.movers}
    frag = obs.groupby("fragment", sort=True)
    tr = pd.DataFrame({"track_id": frag["t_ns"].min().index})
    tr["t_start"] = frag["t_ns"].min().to_numpy()
    tr["t_end"] = frag["t_ns"].max().to_numpy()
    tr["n_obs"] = frag.size().to_numpy()
    tr["linked_id"] = frag["track_id"].first().to_numpy()
    tracks = pa.table({
        "track_id": pa.array(tr["track_id"].tolist()), "sensor": pa.array([scene.sensor] * len(tr)),
        "source_id": pa.array([t.split(":")[1] for t in tr["track_id"]]),
        "class": pa.array([cls[l] for l in tr["linked_id"]]), "t_start": _ts(tr["t_start"]), "t_end": _ts(tr["t_end"]),
        "n_obs": pa.array(tr["n_obs"].to_numpy(np.int64)), "linked_id": pa.array(tr["linked_id"].tolist()),
        "ingest_id": pa.array([ingest_id] * len(tr), pa.string()),
    })
    o = pa.table({
        "track_id": pa.array(obs["fragment"].tolist()), "sensor": pa.array([scene.sensor] * len(obs)),
        "t": _ts(obs["t_ns"]), "x_m": pa.array(obs["x_m"].to_numpy()), "y_m": pa.array(obs["y_m"].to_numpy()),
        "ingest_id": pa.array([ingest_id] * len(obs), pa.string()),
    })
    with writer(store, "test: write scene") as con:
        if ingest_id is not None:
            con.execute("INSERT INTO runs (run_id, kind, started, finished, status) VALUES (?, 'ingest', now(), now(), 'ok')",
                        [ingest_id])
        con.register("_tr", tracks)
        con.execute("INSERT INTO tracks (track_id, sensor, source_id, class, t_start, t_end, n_obs, linked_id, ingest_id) "
                    "SELECT * FROM _tr")
        con.register("_o", o)
        con.execute("INSERT INTO observations (track_id, sensor, t, x_m, y_m, ingest_id) SELECT * FROM _o")
        for name, kind, g in (scene.objects if objects else []):
            con.execute("INSERT INTO objects (name, kind, geometry) VALUES (?, ?, ST_GeomFromText(?))", [name, kind, g.wkt])
    return store

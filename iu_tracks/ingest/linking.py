"""Fragment linking wired into ingest: after an ingest writes a sensor's tracks, the sensor's
fragments in the ingested time range (widened by the link gap) are linked again and
`tracks.linked_id` is set for every fragment whose chain changed.

A linked track's id is its fragments' ids joined with '+' in time order; fragments stay rows of
`tracks` and keep their observations, so both the fragments and the linked track are queryable
(`GROUP BY linked_id`). Chains that reach outside the window keep their links there: only links
with both ends in the window are decided again, so ingesting a day hour by hour gives the
same chains as ingesting it at once (up to links across the hour edges, which the later ingest
decides with both ends in its window).
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd
import pyarrow as pa

from ..link import LinkParams, fragment_summaries, link_fragments
from ..smooth import SmoothParams, smooth_tracks

log = logging.getLogger("iu_tracks")
NS_PER_S = 1_000_000_000
EDGE_S = 10.0  # stored fragments are re-smoothed from this much of each end (the end states need no more)


def relink(con, sensor: str, t0_ns: int, t1_ns: int, new: pd.DataFrame | None, params: LinkParams,
           smooth: SmoothParams, border_px: float = 0.0, new_edges: pd.DataFrame | None = None,
           observations_ready=None, image_size=...) -> int:
    """Link the sensor's fragments overlapping [t0 - max_gap, t1 + max_gap]; `new` are the
    fragment summaries the ingest computed for its own tracks. With `border_px` (and the
    sensor's image size) a fragment whose last box ends within border_px of the image edge left
    the view and continues into nothing; one whose first box starts there entered it (`new_edges`:
    track_id, first_edge_px, last_edge_px of the ingest's tracks). Returns how many fragments of
    the window belong to a linked track (a chain of two or more).

    `observations_ready`: called before the first read of `observations` (the ingest links while
    its own rows are still being written, and registers them first if linking needs them).
    `image_size`: the sensor's (W, H) px or None, if the caller has it (else it is looked up)."""
    gap = int(params.max_gap_s * NS_PER_S)
    lo_us, hi_us = (t0_ns - gap) // 1000, (t1_ns + gap) // 1000
    stored = con.execute("""
        SELECT track_id, class, epoch_ns(t_start) AS t_start_ns, epoch_ns(t_end) AS t_end_ns, linked_id
        FROM tracks WHERE sensor = ? AND t_end >= make_timestamptz(?) AND t_start <= make_timestamptz(?)""",
                         [sensor, lo_us, hi_us]).fetch_df()
    if stored.empty:
        return 0
    ready = observations_ready or (lambda: None)
    frags = _summaries(con, sensor, stored, new, smooth, params.velocity_window_s, ready)
    if border_px > 0:
        _leave_the_view(con, sensor, frags, border_px, new_edges, ready, image_size)
    links = link_fragments(frags, params)
    in_window = set(frags["fragment_id"].tolist())  # lists: iterating an Arrow-backed column is slow
    new_edges = [(p, f) for p, f in zip(links["prev_fragment_id"].tolist(), links["fragment_id"].tolist()) if isinstance(p, str)]
    # chains the window's fragments already belong to (members may lie outside the window)
    chains = [c.split("+") for c in stored["linked_id"].dropna().unique() if "+" in c]
    kept = [(a, b) for c in chains for a, b in zip(c[:-1], c[1:]) if not (a in in_window and b in in_window)]
    used_a = {a for a, _ in new_edges}
    used_b = {b for _, b in new_edges}
    kept = [(a, b) for a, b in kept if a not in used_a and b not in used_b]
    edges = new_edges + kept
    nodes = sorted(in_window | {m for c in chains for m in c})
    start = _starts(con, nodes, stored)
    linked_id = _chains(nodes, edges, start)
    old = dict(zip(stored["track_id"].tolist(), stored["linked_id"].tolist()))
    outside = [n for n in nodes if n not in old]
    if outside:
        old.update(dict(con.execute("SELECT track_id, linked_id FROM tracks WHERE track_id IN "
                                    "(SELECT unnest(?::VARCHAR[]))", [outside]).fetchall()))
    changed = {k: v for k, v in linked_id.items() if old.get(k) != v}
    if changed:
        con.register("iu_links", pa.table({"track_id": pa.array(list(changed), pa.string()),
                                           "linked_id": pa.array(list(changed.values()), pa.string())}))
        con.execute("""UPDATE tracks SET linked_id = m.linked_id FROM iu_links m
                       WHERE tracks.track_id = m.track_id""")
        con.unregister("iu_links")
    n_linked = sum(1 for f in in_window if "+" in linked_id.get(f, ""))
    log.debug("linking %s: %d fragments in the window, %d links, %d fragments in linked tracks",
              sensor, len(in_window), len(edges), n_linked)
    return n_linked


def _summaries(con, sensor: str, stored: pd.DataFrame, new: pd.DataFrame | None, smooth: SmoothParams,
               window_s: float = 2.0, ready=lambda: None) -> pd.DataFrame:
    """Fragment summaries of every stored fragment in the window: the ingest's own where they
    describe the whole track, else re-smoothed from the stored observations near its ends."""
    ok_new = pd.DataFrame()
    if new is not None and len(new):
        ext = stored.set_index("track_id")[["t_start_ns", "t_end_ns"]]
        m = new.merge(ext, left_on="fragment_id", right_index=True, how="inner", suffixes=("", "_stored"))
        whole = (m["t_start_ns"].astype("Int64") == m["t_start_ns_stored"]) & \
            (m["t_end_ns"].astype("Int64") == m["t_end_ns_stored"])
        ok_new = m.loc[whole.fillna(False).to_numpy(), list(new.columns)]
    have = set(ok_new["fragment_id"].tolist()) if len(ok_new) else set()
    # (a list of the ids: an Arrow-backed column's isin makes an Arrow scalar of every value asked for)
    need = stored[[t not in have for t in stored["track_id"].tolist()]]
    parts = [ok_new] if len(ok_new) else []
    if len(need):
        ready()
        con.register("iu_need", pa.Table.from_pandas(need[["track_id", "t_start_ns", "t_end_ns"]], preserve_index=False))
        edge = int(max(EDGE_S, 2.0 * window_s) * NS_PER_S)  # the mean velocities need a window of each end
        rows = con.execute(f"""
            SELECT o.track_id, epoch_ns(o.t) AS t_ns, o.x_m, o.y_m
            FROM observations o JOIN iu_need f ON f.track_id = o.track_id
            WHERE o.sensor = ? AND (epoch_ns(o.t) <= f.t_start_ns + {edge} OR epoch_ns(o.t) >= f.t_end_ns - {edge})
            ORDER BY o.track_id, o.t""", [sensor]).fetch_df()
        con.unregister("iu_need")
        if len(rows):
            code, ids = pd.factorize(rows["track_id"], sort=False)
            s = smooth_tracks(code, rows["t_ns"].to_numpy(np.int64), rows["x_m"].to_numpy(), rows["y_m"].to_numpy(), smooth)
            cls = need.set_index("track_id")["class"].reindex(ids).fillna("unknown").to_numpy(dtype=object)
            parts.append(fragment_summaries(np.asarray(ids, dtype=object), np.full(len(ids), sensor, dtype=object),
                                            cls, code, rows["t_ns"].to_numpy(np.int64), s, window_s))
    frags = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    for c in ("t_start_ns", "t_end_ns"):
        frags[c] = frags[c].astype("Int64")
    return frags


def _leave_the_view(con, sensor: str, frags: pd.DataFrame, border_px: float, new_edges: pd.DataFrame | None,
                    ready=lambda: None, size=...) -> None:
    """Fragments that end (start) at the image edge: no successor (predecessor) across that end."""
    if size is ...:
        size = con.execute("SELECT image_width_px, image_height_px FROM sensors WHERE name = ?", [sensor]).fetchone()
    if not size or not size[0] or not size[1]:
        return
    w, h = size
    edges = new_edges if new_edges is not None else pd.DataFrame(columns=["track_id", "first_edge_px", "last_edge_px"])
    have = set(edges["track_id"].tolist())
    missing = [f for f in frags["fragment_id"].tolist() if f not in have]
    if missing:
        ready()
        more = con.execute(f"""
            SELECT track_id,
                   arg_min(least(box_left_px, box_top_px, {w} - box_left_px - box_width_px,
                                 {h} - box_top_px - box_height_px), t) AS first_edge_px,
                   arg_max(least(box_left_px, box_top_px, {w} - box_left_px - box_width_px,
                                 {h} - box_top_px - box_height_px), t) AS last_edge_px
            FROM observations WHERE sensor = ? AND track_id IN (SELECT unnest(?::VARCHAR[])) GROUP BY track_id""",
                           [sensor, missing]).fetch_df()
        edges = pd.concat([edges, more], ignore_index=True)
    e = edges.set_index("track_id").reindex(frags["fragment_id"])
    gone = (e["last_edge_px"] <= border_px).fillna(False).to_numpy(bool)
    came = (e["first_edge_px"] <= border_px).fillna(False).to_numpy(bool)
    for c in ("end_x_m", "end_y_m", "end_vx_mps", "end_vy_mps"):
        frags.loc[gone, c] = np.nan
    for c in ("start_x_m", "start_y_m"):
        frags.loc[came, c] = np.nan


def _starts(con, nodes: list[str], stored: pd.DataFrame) -> dict[str, int]:
    start = dict(zip(stored["track_id"].tolist(), stored["t_start_ns"].tolist()))
    missing = [n for n in nodes if n not in start]
    if missing:
        start.update(dict(con.execute("SELECT track_id, epoch_ns(t_start) FROM tracks WHERE track_id IN "
                                      "(SELECT unnest(?::VARCHAR[]))", [missing]).fetchall()))
    return start


def _chains(nodes: list[str], edges: list[tuple[str, str]], start: dict[str, int]) -> dict[str, str]:
    """Connected chains of `edges` over `nodes` -> {fragment: ids joined by '+' in time order}."""
    index = {n: i for i, n in enumerate(nodes)}
    parent = np.arange(len(nodes))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in edges:  # one per link: a few per hundred fragments
        if a in index and b in index:
            ra, rb = find(index[a]), find(index[b])
            if ra != rb:
                parent[rb] = ra
    groups: dict[int, list[str]] = {}
    for n in nodes:
        groups.setdefault(find(index[n]), []).append(n)
    out = {}
    for members in groups.values():
        members.sort(key=lambda m: (start.get(m, 0), m))
        joined = "+".join(members)
        for m in members:
            out[m] = joined
    return out

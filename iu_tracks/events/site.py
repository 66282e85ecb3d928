"""Type I events (a track against a site object): ENTER, EXIT, DWELL, APPROACH, DEPART.

Candidates come from an STRtree of the objects (grown by the widest band any rule uses), queried
with the bounding boxes of short chunks of each track, so only samples near an object are tested
(shapely 2 `contains_xy`, vectorised). Each (track, object) pair then runs a two-threshold state
machine: "in" needs the point inside an inner zone, "out" outside an outer zone, and between the
two the state holds, so a foot point jittering on an edge does not flicker ENTER/EXIT.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import shapely

from ..errors import InputError
from . import arrays as A

NS = A.NS
CHUNK = 64  # samples per bounding box queried against the objects' STRtree
AREA_TYPES = {"Polygon", "MultiPolygon"}


def _geometries(objects):
    g = objects["geometry"].to_numpy(dtype=object)
    out = np.empty(len(g), dtype=object)
    for i, v in enumerate(g):  # one per site object, not per observation
        if isinstance(v, shapely.Geometry):
            out[i] = v
        elif isinstance(v, (bytes, bytearray, memoryview)):
            out[i] = shapely.from_wkb(bytes(v))
        elif isinstance(v, str):
            out[i] = shapely.from_wkt(v)
        else:
            raise InputError(f"site object {objects['name'].iloc[i]!r}: geometry {v!r} is not a shapely geometry, WKB or WKT")
        if out[i] is None or out[i].is_empty:
            raise InputError(f"site object {objects['name'].iloc[i]!r} has an empty geometry")
    return out


def extract(b, objects, out) -> None:
    types = [t for t in ("ENTER", "EXIT", "DWELL", "APPROACH", "DEPART") if b.rules.enabled(t)]
    if not types or b.n == 0:
        return
    geoms = _geometries(objects)
    names = objects["name"].astype(str).to_numpy()
    dup = pd.Index(names)[pd.Index(names).duplicated()]
    if len(dup):
        raise InputError(f"site object names must be unique: {dup[0]!r} appears more than once")
    kinds = objects["kind"].astype(object).to_numpy()
    params = {(t, k, p): b.rules.params(t, *b.profiles[p], obj=names[k])
              for t in types for k in range(len(geoms)) for p in range(len(b.profiles))}
    reach = np.zeros(len(geoms))
    for (t, k, p), prm in params.items():
        r = getattr(prm, "depth_m", 0.0) if t in ("ENTER", "EXIT") else getattr(prm, "d_far_m", 0.0)
        reach[k] = max(reach[k], r)
    tree = shapely.STRtree(shapely.buffer(geoms, reach + 1e-6, quad_segs=4))
    m = b.motion
    xm, ym = m["xm"], m["ym"]
    # chunks: CHUNK consecutive samples of one track
    pos = np.arange(b.n) - b.first[b.code]
    cstart = b.track_start | (pos % CHUNK == 0)
    cs = np.flatnonzero(cstart)
    clen = np.diff(np.r_[cs, b.n])
    boxes = shapely.box(np.minimum.reduceat(xm, cs), np.minimum.reduceat(ym, cs),
                        np.maximum.reduceat(xm, cs), np.maximum.reduceat(ym, cs))
    chunk_i, obj_k = tree.query(boxes, predicate="intersects")
    order = np.lexsort((chunk_i, obj_k))
    chunk_i, obj_k = chunk_i[order], obj_k[order]
    bounds = np.flatnonzero(np.r_[True, obj_k[1:] != obj_k[:-1], True]) if len(obj_k) else np.zeros(1, np.int64)
    for g0, g1 in zip(bounds[:-1], bounds[1:]):
        k = int(obj_k[g0])
        ch = chunk_i[g0:g1]
        _, idx = A.expand_ranges(cs[ch], clen[ch])
        geom = geoms[k]
        is_area = shapely.get_type_id(geom) in (3, 6)
        shapely.prepare(geom)
        ctx = _Ctx(b, idx, names[k], kinds[k], geom, None)
        if is_area:
            ctx.inside = _contains(geom, ctx.x, ctx.y)
        if is_area and any(t in types for t in ("ENTER", "EXIT", "DWELL")):
            for key, tracks in _groups(b, params, ("ENTER", "EXIT", "DWELL"), types, k):
                d_in, d_out, t_dwell = key
                inner = ctx.zone(-d_in, 4) if d_in > 0 else geom
                if inner.is_empty:
                    inner = geom  # an object narrower than the band: the boundary itself decides
                _area(ctx, tracks, inner, ctx.zone(d_out, 4), t_dwell, types, out)
        for typ in ("APPROACH", "DEPART"):
            if typ not in types:
                continue
            for key, tracks in _groups(b, params, (typ,), types, k):
                d_near, d_far, t_max = key
                near = ctx.zone(d_near, 8) if d_near > 0 else geom
                _distance(ctx, tracks, typ, near, ctx.zone(d_far, 8), t_max, out)


class _Ctx:
    """One site object and the candidate samples near it; zones (buffers of the object) and zone
    runs are kept, as APPROACH and DEPART usually share theirs."""

    def __init__(self, b, idx, name, kind, geom, inside):
        self.b, self.idx, self.name, self.kind, self.geom, self.inside = b, idx, name, kind, geom, inside
        self.x, self.y = b.motion["xm"][idx], b.motion["ym"][idx]
        self.zones, self.runs = {}, {}

    def zone(self, d_m, quad_segs):
        key = (d_m, quad_segs)
        if key not in self.zones:
            z = shapely.buffer(self.geom, d_m, quad_segs=quad_segs)
            shapely.prepare(z)
            self.zones[key] = z
        return self.zones[key]


def _contains(geom, x, y):
    """shapely.contains_xy(geom, x, y), tested exactly only for the points within geom's bounding
    box (most candidates are not: nothing outside it can be inside)."""
    x0, y0, x1, y1 = shapely.bounds(geom)
    box = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    out = np.zeros(len(x), bool)
    j = np.flatnonzero(box)
    if len(j):
        out[j] = shapely.contains_xy(geom, x[j], y[j])
    return out


def _groups(b, params, sections, types, k):
    """Tracks grouped by the parameters that decide the zones of object k (usually one group):
    (key, mask of tracks), the mask None when the group has every track."""
    keys = {}
    for p in range(len(b.profiles)):
        vals = []
        for t in sections:
            prm = params.get((t, k, p)) or b.rules.params(t, *b.profiles[p])
            if t in ("ENTER", "EXIT"):
                vals.append(prm.depth_m)
            elif t == "DWELL":
                vals.append(prm.t_min_s)
            else:
                vals += [prm.d_near_m, prm.d_far_m, prm.t_max_s]
        keys.setdefault(tuple(vals), []).append(p)
    for key, profs in keys.items():
        if len(keys) == 1:
            yield key, None
        else:
            lut = np.zeros(len(b.profiles), bool)
            lut[profs] = True
            yield key, lut[b.profile]


def _zone_runs(ctx, track_mask, inner, outer, initial):
    """Runs of the "in" state over the candidate samples of tracks in `track_mask`.

    Returns a dict: idx (sample index of each candidate), sel (its position in ctx.idx), s, e (run
    starts / ends, positions in idx), bs (block start of each position), on / off (in the inner
    zone / beyond the outer one). Between blocks of candidates the track was beyond `outer`, so a
    block begins "out" unless it begins with the track's first sample.
    """
    b = ctx.b
    key = (id(inner), id(outer), None if track_mask is None else track_mask.tobytes(), initial is None)
    if key in ctx.runs:
        return ctx.runs[key]
    if track_mask is None:
        sel = np.arange(len(ctx.idx))
        idx, x, y = ctx.idx, ctx.x, ctx.y
    else:
        sel = np.flatnonzero(track_mask[b.code[ctx.idx]])
        idx, x, y = ctx.idx[sel], ctx.x[sel], ctx.y[sel]
    shapely.prepare(inner)
    shapely.prepare(outer)
    on = _contains(inner, x, y)
    off = ~_contains(outer, x, y)
    bstart = np.ones(len(idx), bool)
    if len(idx) > 1:
        bstart[1:] = (idx[1:] != idx[:-1] + 1) | (b.code[idx[1:]] != b.code[idx[:-1]])
    first_of_track = idx == b.first[b.code[idx]]
    if initial is not None:
        on = on | (bstart & ~off & first_of_track & initial[sel])
    state = A.hysteresis(on, off, bstart)
    s, e = A.runs(state, bstart)
    bs = np.maximum.accumulate(np.where(bstart, np.arange(len(idx)), 0)) if len(idx) else np.zeros(0, np.int64)
    ctx.runs[key] = z = {"sel": sel, "idx": idx, "s": s, "e": e, "bs": bs, "on": on, "off": off, "code": b.code[idx]}
    return z


def _area(ctx, track_mask, inner, outer, t_dwell, types, out):
    b = ctx.b
    z = _zone_runs(ctx, track_mask, inner, outer, ctx.inside)
    idx, s, e, bs, code = z["idx"], z["s"], z["e"], z["bs"], z["code"]
    if not len(s):
        return
    inside = ctx.inside[z["sel"]]
    started_inside = idx[s] == b.first[code[s]]
    ended_inside = idx[e] == b.last[code[e]]
    # the crossing: just after the last sample outside the boundary before the "in" state began
    lo = A.last_true_before(~inside)[s]
    enter_pos = np.maximum(lo + 1, bs[s])
    t_enter = _crossing_t(b, ctx.geom, idx[enter_pos] - 1, idx[enter_pos], code[s])
    # ... and just after the last sample inside the boundary before the "out" state
    li = A.last_true_before(inside)[e]
    exit_i = np.minimum(np.where(ended_inside, idx[e], idx[np.maximum(li, s)] + 1), b.n - 1)
    t_exit = np.where(ended_inside, b.t_first[exit_i], _crossing_t(b, ctx.geom, exit_i - 1, exit_i, code[s]))
    obj = ctx.name
    for typ, ok, t, where in (("ENTER", ~started_inside, t_enter, idx[enter_pos]),
                              ("EXIT", ~ended_inside, t_exit, exit_i)):
        if typ not in types:
            continue
        ok = ok & b.track_enabled(typ)[code[s]]
        j = np.flatnonzero(ok)
        attrs = [{"object": obj, "kind": ctx.kind, "x_m": float(px), "y_m": float(py)}
                 for px, py in zip(b.motion["xm"][where[j]], b.motion["ym"][where[j]])]
        out.add(typ, t[j], t[j], code[s][j], obj=[obj] * len(j), attrs=attrs)
    if "DWELL" in types:
        t0 = np.where(started_inside, b.t_first[idx[s]], t_enter)
        t1 = np.where(ended_inside, b.t_last[idx[e]], t_exit)
        ok = ((t1 - t0) >= int(round(t_dwell * NS))) & b.track_enabled("DWELL")[code[s]]
        j = np.flatnonzero(ok)
        ci = A.cumsum0(inside.astype(np.float64))
        score = (ci[e[j] + 1] - ci[s[j]]) / (e[j] - s[j] + 1)
        attrs = [{"object": obj, "kind": ctx.kind, "duration_s": float(d) / NS,
                  "entered": bool(not si), "exited": bool(not ei)}
                 for d, si, ei in zip(t1[j] - t0[j], started_inside[j], ended_inside[j])]
        out.add("DWELL", t0[j], t1[j], code[s][j], obj=[obj] * len(j), attrs=attrs, score=score)


def _crossing_t(b, geom, before, after, code):
    """When the track crossed the object's boundary between sample `before` and sample `after`
    (the next one): interpolated along the straight line between them by their distances to the
    boundary, from the end of `before` to the start of `after`. Where samples are regular this is
    within one step of `after`'s time; across a detection gap (a linked track's, or sparse
    sampling) it is the crossing's time, not the gap's end. No sample before (the track's first):
    `after`'s time."""
    after = np.asarray(after)
    t_after = b.t_first[after]
    ok = (before >= 0) & (before >= b.first[code])
    if not ok.any():
        return t_after
    bi, ai = before[ok], after[ok]
    edge = shapely.boundary(geom)
    xm, ym = b.motion["xm"], b.motion["ym"]
    d0 = shapely.distance(edge, shapely.points(xm[bi], ym[bi]))
    d1 = shapely.distance(edge, shapely.points(xm[ai], ym[ai]))
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(d0 + d1 > 0, d0 / (d0 + d1), 1.0)
    w = np.nan_to_num(w, nan=1.0)
    t0 = b.t_last[bi]
    out = t_after.copy()
    # whole microseconds (the store's resolution): the weight's last bits depend on how the
    # positions were summed, which differs between one run and windowed runs of the same data
    out[ok] = t0 + np.round(w * (t_after[ok] - t0) / 1000.0).astype(np.int64) * 1000
    return out


def _distance(ctx, track_mask, typ, near, far, t_max, out):
    b = ctx.b
    z = _zone_runs(ctx, track_mask, near, far, None)
    idx, s, e, bs, code = z["idx"], z["s"], z["e"], z["bs"], z["code"]
    if not len(s):
        return
    if typ == "APPROACH":
        # from the last sample beyond `far` before the "near" state began to its first sample;
        # before a block the track was beyond `far` (unless the block opens the track)
        lf = A.last_true_before(z["off"])[np.maximum(s - 1, 0)]
        in_block = (lf >= bs[s]) & (s > bs[s])
        block_opens_track = idx[bs[s]] == b.first[code[s]]
        ok = in_block | ~block_opens_track
        i0 = np.where(in_block, idx[np.maximum(lf, 0)], idx[bs[s]] - 1)
        i1 = idx[s]
    else:
        # from the last "near" sample to the first one beyond `far` after it
        ok = idx[e] != b.last[code[e]]
        ln = A.last_true_before(z["on"])[e]
        i0 = idx[np.maximum(ln, s)]
        i1 = idx[e] + 1
    i0 = np.minimum(np.maximum(i0, 0), b.n - 1)
    i1 = np.minimum(np.maximum(i1, 0), b.n - 1)
    ok &= (b.t_first[i1] - b.t_last[i0]) <= int(round(t_max * NS))
    ok &= b.track_enabled(typ)[code[s]]
    j = np.flatnonzero(ok)
    if not len(j):
        return
    i0, i1 = i0[j], i1[j]
    pts0 = shapely.points(b.motion["xm"][i0], b.motion["ym"][i0])
    pts1 = shapely.points(b.motion["xm"][i1], b.motion["ym"][i1])
    d0, d1 = shapely.distance(ctx.geom, pts0), shapely.distance(ctx.geom, pts1)
    attrs = [{"object": ctx.name, "kind": ctx.kind, "d_from_m": float(a), "d_to_m": float(c)} for a, c in zip(d0, d1)]
    out.add(typ, b.t_last[i0], b.t_first[i1], code[s][j], obj=[ctx.name] * len(j), attrs=attrs)

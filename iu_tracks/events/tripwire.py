"""Type I events at lines and at a track's ends: LINE_CROSS, APPEAR, VANISH.

LINE_CROSS (LineString objects, a tripwire): each candidate sample gets its signed distance to the
line, + on the left of the line's orientation (walking from its first vertex to its last), - on
the right. A side is decided only `band_m` away from the line; a crossing is one change of decided
side, timed where the foot point's path meets the line. A change of sign whose step does not meet
the line (the mover went round an end of it) is not a crossing and forgets the side.

APPEAR / VANISH: a track's first / last sample (its true one, not a window's edge) within `d_m` of
an object, or inside it: one event per (track, object). Both are vectorised over tracks and
samples; the only Python loop is over objects.
"""

from __future__ import annotations

import numpy as np
import shapely

from . import arrays as A
from .site import CHUNK, _geometries

NS = A.NS
LINE_TYPES = (1,)  # shapely type id of LineString


def extract(b, objects, out) -> None:
    if objects is None or b.n == 0:
        return
    geoms = _geometries(objects)
    names = objects["name"].astype(str).to_numpy()
    kinds = objects["kind"].astype(object).to_numpy()
    if b.rules.enabled("LINE_CROSS"):
        for k in np.flatnonzero(np.isin(shapely.get_type_id(geoms), LINE_TYPES)):
            _line_cross(b, geoms[k], names[k], kinds[k], out)
    for typ, idx, true_t, times in (("APPEAR", b.first, b.t_start_ns, b.t_first),
                                    ("VANISH", b.last, b.t_end_ns, b.t_last)):
        if b.rules.enabled(typ):
            _ends(b, typ, idx, true_t, times, geoms, names, kinds, out)


def _per_track(b, section, name, obj):
    """The parameter per track for object `obj` (overrides by sensor, class and object applied)."""
    v = np.array([getattr(b.rules.params(section, *b.profiles[p], obj=obj), name) for p in range(len(b.profiles))],
                 np.float64)
    return v[b.profile] if len(b.profile) else np.zeros(0)


def _enabled(b, section, obj):
    ok = []
    for p in range(len(b.profiles)):
        prm = b.rules.params(section, *b.profiles[p], obj=obj)
        ok.append(bool(prm.enabled) and (not prm.classes or b.profiles[p][1] in prm.classes))
    ok = np.array(ok, bool)
    return ok[b.profile] if len(b.profile) else np.zeros(0, bool)


def _candidates(b, zone):
    """Sample indices near `zone` (sorted, unique): chunks of CHUNK samples whose bounding box,
    grown to the next sample of the track, meets it; each chunk's next sample is kept too, so a
    step across the line is never cut in two."""
    xm, ym = b.motion["xm"], b.motion["ym"]
    nxt = np.minimum(np.arange(b.n) + 1, b.last[b.code])
    pos = np.arange(b.n) - b.first[b.code]
    cs = np.flatnonzero(b.track_start | (pos % CHUNK == 0))
    clen = np.diff(np.r_[cs, b.n])
    xn, yn = xm[nxt], ym[nxt]
    boxes = shapely.box(np.minimum(np.minimum.reduceat(xm, cs), np.minimum.reduceat(xn, cs)),
                        np.minimum(np.minimum.reduceat(ym, cs), np.minimum.reduceat(yn, cs)),
                        np.maximum(np.maximum.reduceat(xm, cs), np.maximum.reduceat(xn, cs)),
                        np.maximum(np.maximum.reduceat(ym, cs), np.maximum.reduceat(yn, cs)))
    hit = np.flatnonzero(shapely.intersects(boxes, zone))
    if not len(hit):
        return np.zeros(0, np.int64)
    _, idx = A.expand_ranges(cs[hit], clen[hit])
    return np.unique(np.r_[idx, nxt[cs[hit] + clen[hit] - 1]])


def signed_distance(line, x, y):
    """Distance of (x, y) to `line`, + on its left (seen along its orientation), - on its right."""
    pts = shapely.points(x, y)
    s = shapely.line_locate_point(line, pts)
    length = line.length
    eps = min(1e-3, length / 4)
    p0 = shapely.line_interpolate_point(line, np.clip(s - eps, 0, length))
    p1 = shapely.line_interpolate_point(line, np.clip(s + eps, 0, length))
    foot = shapely.line_interpolate_point(line, s)
    tx, ty = shapely.get_x(p1) - shapely.get_x(p0), shapely.get_y(p1) - shapely.get_y(p0)
    cross = tx * (y - shapely.get_y(foot)) - ty * (x - shapely.get_x(foot))
    return np.where(cross >= 0, 1.0, -1.0) * shapely.distance(line, pts)


def _line_cross(b, line, name, kind, out) -> None:
    band = _per_track(b, "LINE_CROSS", "band_m", name)
    zone = shapely.buffer(line, float(band.max(initial=0.0)) + 1e-6, quad_segs=4)
    idx = _candidates(b, zone)
    if len(idx) < 2:
        return
    xm, ym = b.motion["xm"], b.motion["ym"]
    x, y, code = xm[idx], ym[idx], b.code[idx]
    sd = signed_distance(line, x, y)
    sg = np.where(sd >= 0, 1, -1)
    cont = np.r_[False, (idx[1:] == idx[:-1] + 1) & (code[1:] == code[:-1])]
    change = cont & np.r_[False, sg[1:] != sg[:-1]]
    j = np.flatnonzero(change)
    # a change of sign counts only where the step meets the line
    steps = shapely.linestrings(np.stack([np.c_[x[j - 1], y[j - 1]], np.c_[x[j], y[j]]], axis=1))
    real = shapely.intersects(steps, line)
    bstart = ~cont
    bstart[j[~real]] = True
    change[j[~real]] = False
    block = A.group_ids(bstart)
    d = np.flatnonzero(np.abs(sd) >= band[code])
    if len(d) < 2:
        return
    side = sg[d]
    k = np.flatnonzero((block[d[1:]] == block[d[:-1]]) & (side[1:] != side[:-1]))
    if not len(k):
        return
    to = d[k + 1]
    cj = A.last_true_before(change)[to]  # the step where the foot point met the line
    ok = _enabled(b, "LINE_CROSS", name)[code[to]]
    cj, to = cj[ok], to[ok]
    if not len(cj):
        return
    i0, i1 = idx[cj - 1], idx[cj]
    a0, a1 = np.abs(sd[cj - 1]), np.abs(sd[cj])
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.nan_to_num(np.where(a0 + a1 > 0, a0 / (a0 + a1), 1.0), nan=1.0)
    t0 = b.t_last[i0]
    t = t0 + np.round(w * (b.t_first[i1] - t0)).astype(np.int64)
    px, py = xm[i0] + w * (xm[i1] - xm[i0]), ym[i0] + w * (ym[i1] - ym[i0])
    to_left = sg[to] > 0
    attrs = [{"object": name, "kind": kind, "to_side": "left" if tl else "right", "direction": 1 if tl else -1,
              "x_m": float(qx), "y_m": float(qy)} for tl, qx, qy in zip(to_left.tolist(), px.tolist(), py.tolist())]
    out.add("LINE_CROSS", t, t, code[to], obj=[name] * len(t), attrs=attrs)


def _ends(b, typ, idx, true_t, times, geoms, names, kinds, out) -> None:
    """APPEAR / VANISH: the track's true first / last sample within d_m of an object."""
    reach = np.array([_per_track(b, typ, "d_m", n).max(initial=0.0) for n in names])
    ok = times[idx] == true_t
    tr = np.flatnonzero(ok)
    if not len(tr):
        return
    i = idx[tr]
    pts = shapely.points(b.motion["xm"][i], b.motion["ym"][i])
    tree = shapely.STRtree(shapely.buffer(geoms, reach + 1e-6, quad_segs=8))
    pi, ok_k = tree.query(pts, predicate="intersects")
    if not len(pi):
        return
    dist = shapely.distance(geoms[ok_k], pts[pi])
    keep = np.zeros(len(pi), bool)
    for k in np.unique(ok_k):  # one pass per object
        m = ok_k == k
        trk = tr[pi[m]]
        keep[m] = (dist[m] <= _per_track(b, typ, "d_m", names[k])[trk] + 1e-9) & _enabled(b, typ, names[k])[trk]
    pi, ok_k, dist = pi[keep], ok_k[keep], dist[keep]
    order = np.lexsort((ok_k, pi))
    pi, ok_k, dist = pi[order], ok_k[order], dist[order]
    s = i[pi]
    attrs = [{"object": names[k], "kind": kinds[k], "d_m": float(dd), "x_m": float(qx), "y_m": float(qy)}
             for k, dd, qx, qy in zip(ok_k.tolist(), dist.tolist(), b.motion["xm"][s].tolist(),
                                      b.motion["ym"][s].tolist())]
    out.add(typ, times[s], times[s], tr[pi], obj=names[ok_k].tolist(), attrs=attrs)

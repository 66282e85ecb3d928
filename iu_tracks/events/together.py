"""ALONGSIDE (Type II): two tracks moving together: close, same velocity, distance kept.

On the Type II grid (`pairs.resample`), candidate pairs come from the same spatio-temporal hash
index as MEET (`pairs.same_tick_pairs`: samples at one tick within `d_leave_m`, neighbour cells
only, never all pairs). At a tick the pair is together when both move (speed >= v_min), they are
within d_on of each other, and their velocities differ by at most dv_on (same heading and the same
speed, so the distance is kept); the state holds until they are farther than d_leave or their
velocities differ by more than dv_leave (hysteresis), and a run lasts at least t_min. Side by side
and one just behind the other are both alongside; FOLLOW (a lag of a second or more along the
leader's path) and MEET (both standing) are the other two ways of being near.
"""

from __future__ import annotations

import numpy as np

from . import arrays as A
from .pairs import _hold, _pair_param, _pair_runs, _pairable, same_tick_pairs

NS = A.NS


def alongside(b, g, out) -> None:
    """ALONGSIDE events of the grid samples `g` (pairs.resample) into `out`."""
    dt = g["dt"]
    ok_track = b.track_enabled("ALONGSIDE")
    tp = lambda name: b.track_param("ALONGSIDE", name)  # noqa: E731
    v_min_lo = float(np.min(tp("v_min_mps")[ok_track], initial=np.inf))
    d_leave_max = float(np.max(tp("d_leave_m")[ok_track], initial=0.0))
    # an undecided speed (NaN, at a gap's or a fragment's edge) counts as moving: the velocity test applies
    moving = ok_track[g["track"]] & ~(g["sp"] < v_min_lo)
    si = np.flatnonzero(moving)
    if len(si) < 2 or d_leave_max <= 0:
        return
    i, j = same_tick_pairs(g["k"][si], g["x"][si], g["y"][si], d_leave_max)
    i, j = si[i], si[j]
    keep = _pairable(b, g["track"][i], g["track"][j])
    i, j = i[keep], j[keep]
    swap = g["track"][i] > g["track"][j]
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    if not len(i):
        return
    ta, tb = g["track"][i], g["track"][j]
    pk = ta * b.n_tracks + tb
    order = np.lexsort((g["k"][i], pk))
    i, j, ta, tb, pk = i[order], j[order], ta[order], tb[order], pk[order]
    k = g["k"][i]
    d = np.hypot(g["x"][i] - g["x"][j], g["y"][i] - g["y"][j])
    dv = np.hypot(g["vx"][i] - g["vx"][j], g["vy"][i] - g["vy"][j])
    pp = lambda name: _pair_param(b, "ALONGSIDE", name, ta, tb)  # noqa: E731
    spa, spb = g["sp"][i], g["sp"][j]
    v_min = pp("v_min_mps")
    slow = (spa < v_min) | (spb < v_min)
    # abreast: the offset between the two is mostly across their common heading, not along it
    hx, hy = g["vx"][i] + g["vx"][j], g["vy"][i] + g["vy"][j]
    hn = np.hypot(hx, hy)
    with np.errstate(invalid="ignore", divide="ignore"):
        along = np.abs(((g["x"][j] - g["x"][i]) * hx + (g["y"][j] - g["y"][i]) * hy) / hn)
    abreast = (along * along * 2 <= d * d) & (hn > 0)
    along = np.where(hn > 0, along, d)  # no common heading: the whole distance counts as along
    on = (d <= pp("d_on_m")) & ~(along > pp("d_along_on_m")) & (dv <= pp("dv_on_mps")) & ~slow
    off = (d > pp("d_leave_m")) | (dv > pp("dv_leave_mps")) | slow
    ticks = lambda name: np.ceil(pp(name) * NS / dt - 1e-9).astype(np.int64)  # noqa: E731
    t_cut = ticks("t_min_cut_s")
    s, e = _pair_runs(pk, k, on, off, np.floor(pp("merge_gap_s") * NS / dt + 1e-9).astype(np.int64),
                      np.minimum(t_cut, ticks("t_min_s")), _hold(b, g, ta, tb))
    # a run cut by a track's (segment's) first or last tick was ended by the tracker losing one of
    # the two, not by their parting: it needs only t_min_cut (fragmented tracks keep their walks)
    seg_first, seg_last = _segment_ticks(g)
    cut = ((k[s] - seg_first[g["seg"][i[s]]] <= 1) | (k[s] - seg_first[g["seg"][j[s]]] <= 1)
           | (seg_last[g["seg"][i[e]]] - k[e] <= 1) | (seg_last[g["seg"][j[e]]] - k[e] <= 1))
    ok = (k[e] - k[s] >= ticks("t_min_s")[s]) | cut
    s, e = s[ok], e[ok]
    if not len(s):
        return
    n_rows = e - s + 1
    cd, con = A.cumsum0(d), A.cumsum0(on.astype(np.float64))
    sp_mean = np.nan_to_num((np.hypot(g["vx"][i], g["vy"][i]) + np.hypot(g["vx"][j], g["vy"][j])) / 2)
    csp = A.cumsum0(sp_mean)
    cab = A.cumsum0(abreast.astype(np.float64))
    mid = (s + e) // 2
    xm = (g["x"][i] + g["x"][j]) / 2
    ym = (g["y"][i] + g["y"][j]) / 2
    attrs = [{"d_mean_m": float(dm), "speed_mean_mps": float(v), "abreast_share": float(ab),
              "x_m": float(xm[q]), "y_m": float(ym[q]), "duration_s": float((k[e_] - k[s_]) * dt) / NS}
             for dm, v, ab, q, s_, e_ in zip((cd[e + 1] - cd[s]) / n_rows, (csp[e + 1] - csp[s]) / n_rows,
                                             (cab[e + 1] - cab[s]) / n_rows, mid, s, e)]
    out.add("ALONGSIDE", k[s] * dt, k[e] * dt, ta[s], tb[s], attrs=attrs, score=(con[e + 1] - con[s]) / n_rows)


def _segment_ticks(g) -> tuple[np.ndarray, np.ndarray]:
    """First and last grid tick of each segment (grid samples are in segment, then tick, order)."""
    seg, k = g["seg"], g["k"]
    n_seg = int(seg.max()) + 1 if len(seg) else 0
    first = np.zeros(n_seg, np.int64)
    last = np.zeros(n_seg, np.int64)
    if len(seg):
        st = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
        en = np.r_[st[1:] - 1, len(seg) - 1]
        first[seg[st]], last[seg[st]] = k[st], k[en]
    return first, last

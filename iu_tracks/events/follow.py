"""FOLLOW (Type II): A on the path B drew earlier, behind B (the definition: pairs.py's docstring).

On the Type II grid (`pairs.resample`), candidates come from `pairs.lagged_pairs` (each follower
sample against the leader samples of its lag window, neighbour cells only, never all pairs). Each
follower sample's leader is the valid track with the smallest lag (the nearest one ahead); runs per
(follower, leader) hold through blind breaks (`pairs._hold`); a run that skips a leader through
its hole (`_skips_a_leader`) is dropped.
"""

from __future__ import annotations

import numpy as np

from . import arrays as A
from .pairs import NS, _hold, _pair_param, _pair_runs, _pairable, grid_lookup, lagged_pairs


def follow(b, g, out) -> None:
    """FOLLOW events of the grid samples `g` (pairs.resample) into `out`."""
    dt = g["dt"]
    ok_track = b.track_enabled("FOLLOW")
    tp = lambda name: b.track_param("FOLLOW", name)  # noqa: E731
    v_min_t = tp("v_min_mps")
    # an undecided speed (NaN, at a gap's edge) counts as moving: the heading test still applies
    moving = ok_track[g["track"]] & ~(g["sp"] < np.min(v_min_t[ok_track], initial=np.inf))
    if moving.sum() < 2:
        return
    lag_max_s = float(np.max(tp("lag_max_s")[ok_track]))
    d_path_max = float(np.max(tp("d_path_m")[ok_track]))
    # grid samples of a fast leader are far apart: reach covers half the spacing on top of d_path
    # (speeds all undecided: no spacing known, reach is d_path alone)
    sp = g["sp"][moving]
    sp = sp[np.isfinite(sp)]
    sp_hi = float(np.quantile(sp, 0.999)) if len(sp) else 0.0
    reach = d_path_max + 0.5 * min(sp_hi, 60.0) * dt / NS + 0.01
    lag_ticks = int(np.ceil(lag_max_s * NS / dt)) + 1
    # a track's own path is no leader's (`_pairable` drops those pairs): left out in the join
    f, l_ = lagged_pairs(g["k"], g["x"], g["y"], reach, lag_ticks, moving, moving, apart=g["track"])
    tf, tl = g["track"][f], g["track"][l_]
    # only the parts of B's path heading A's way can be followed (the loosest angle of any pair)
    cos_min = float(np.cos(np.radians(np.max(tp("angle_max_deg")[ok_track]))))
    vfx, vfy, vlx, vly = g["vx"][f], g["vy"][f], g["vx"][l_], g["vy"][l_]
    dot = vfx * vlx + vfy * vly
    spd = np.hypot(g["vx"], g["vy"])  # per grid sample, gathered per pair below (the same numbers)
    keep = _pairable(b, tf, tl) & ~(dot < cos_min * spd[f] * spd[l_])
    f, l_, tf, tl = f[keep], l_[keep], tf[keep], tl[keep]
    if not len(f):
        return
    sel = _nearest_of_each_path(g, f, l_, tl, b.n_tracks)
    f, l_, tf, tl = f[sel], l_[sel], tf[sel], tl[sel]
    # refine on the leader's path: project onto the grid segments before and after that sample
    lat, tau = _project(g, f, l_)
    lag_s = (g["k"][f] * dt - tau) / NS
    vfx, vfy, vlx, vly = g["vx"][f], g["vy"][f], g["vx"][l_], g["vy"][l_]
    with np.errstate(invalid="ignore", divide="ignore"):
        cosang = (vfx * vlx + vfy * vly) / (spd[f] * spd[l_])
    pp = lambda name: _pair_param(b, "FOLLOW", name, tf, tl)  # noqa: E731
    v_min = pp("v_min_mps")
    valid = ((lat <= pp("d_path_m")) & (lag_s >= pp("lag_min_s")) & (lag_s <= pp("lag_max_s"))
             & (cosang >= np.cos(np.radians(pp("angle_max_deg"))))
             & ~(g["sp"][f] < v_min) & ~(g["sp"][l_] < v_min))
    f, l_, tf, tl, lag_s, lat = f[valid], l_[valid], tf[valid], tl[valid], lag_s[valid], lat[valid]
    if not len(f):
        return
    # each follower sample's leader: the valid track with the smallest lag (nearest ahead)
    order = np.lexsort((lag_s, f))
    f, l_, tf, tl, lag_s, lat = f[order], l_[order], tf[order], tl[order], lag_s[order], lat[order]
    first = A.group_starts(f)
    f, l_, tf, tl, lag_s, lat = f[first], l_[first], tf[first], tl[first], lag_s[first], lat[first]
    # runs per (follower, leader) over ticks
    pk = tf * b.n_tracks + tl
    k = g["k"][f]
    order = np.lexsort((k, pk))
    f, tf, tl, lag_s, lat, pk, k = f[order], tf[order], tl[order], lag_s[order], lat[order], pk[order], k[order]
    on = np.ones(len(f), bool)
    pp = lambda name: _pair_param(b, "FOLLOW", name, tf, tl)  # noqa: E731
    s, e = _pair_runs(pk, k, on, ~on, np.floor(pp("merge_gap_s") * NS / dt + 1e-9).astype(np.int64),
                      np.ceil(pp("t_min_s") * NS / dt - 1e-9).astype(np.int64),
                      _hold(b, g, tf, tl, np.round(lag_s * NS / dt).astype(np.int64)))
    keep = ~_skips_a_leader(k, s, e, tf, tl)
    s, e = s[keep], e[keep]
    if not len(s):
        return
    attrs, score = _run_attrs(g, f, tl, k, s, e, lag_s, lat, spd[f])
    out.add("FOLLOW", k[s] * dt, k[e] * dt, tf[s], tl[s], attrs=attrs, score=score)


def _nearest_of_each_path(g, f, l_, tl, n_tracks) -> np.ndarray:
    """Of the candidate pairs (follower sample f, leader sample l_ of track tl), the one nearest
    sample of each leader's path to each follower sample: one sort on (f, leader), then the first
    minimum of each group. Returns the pairs' positions."""
    d = np.hypot(g["x"][f] - g["x"][l_], g["y"][f] - g["y"][l_])
    key = f * n_tracks + tl
    order = np.argsort(key, kind="stable")
    key, d = key[order], d[order]
    gs = np.flatnonzero(A.group_starts(key))
    dmin = np.minimum.reduceat(d, gs)
    gid = np.repeat(np.arange(len(gs)), np.diff(np.r_[gs, len(key)]))
    hit = np.flatnonzero(d == dmin[gid])
    hit = hit[A.group_starts(gid[hit])]  # the first of equal minima
    return order[hit]


def _run_attrs(g, f, tl, k, s, e, lag_s, lat, speed):
    """Per run (rows s..e of the follower samples f, leader tracks tl, ticks k): its attributes
    and score. gap: the distance to the leader at the same tick, where the leader has a sample then."""
    dt = g["dt"]
    gap = _same_tick_distance(g, f, tl)
    cl, cg, cn = A.cumsum0(lag_s), A.cumsum0(np.nan_to_num(gap)), A.cumsum0(np.isfinite(gap).astype(float))
    cd = A.cumsum0(lat)
    cs = A.cumsum0(speed)  # the follower's speed (finite: vx, vy are)
    n_rows = e - s + 1
    lag_mean = (cl[e + 1] - cl[s]) / n_rows
    ng = cn[e + 1] - cn[s]
    with np.errstate(invalid="ignore", divide="ignore"):
        gap_mean = np.where(ng > 0, (cg[e + 1] - cg[s]) / ng, np.nan)
    lat_mean = (cd[e + 1] - cd[s]) / n_rows
    score = n_rows / (k[e] - k[s] + 1)
    sp_mean = (cs[e + 1] - cs[s]) / n_rows
    attrs = [{"lag_mean_s": float(a), "gap_mean_m": None if not np.isfinite(c) else float(c),
              "path_offset_mean_m": float(o), "speed_mean_mps": float(v),
              "duration_s": float((k[e_] - k[s_]) * dt) / NS}
             for a, c, o, v, s_, e_ in zip(lag_mean, gap_mean, lat_mean, sp_mean, s, e)]
    return attrs, score


def _skips_a_leader(k, s, e, tf, tl, cover: float = 0.5) -> np.ndarray:
    """Per FOLLOW run (A, C): True where, for at least `cover` of it, A also follows some B that
    follows C. A column of n movers makes n - 1 FOLLOWs; A takes B's leader C for its own only
    while B's path has a hole (B lost by the tracker at the lag), and that is B's FOLLOW of C."""
    r = len(s)
    out = np.zeros(r, dtype=bool)
    if r < 3:
        return out
    import pandas as pd

    runs = pd.DataFrame({"i": np.arange(r), "a": tf[s], "c": tl[s], "k0": k[s], "k1": k[e]})
    x = runs.merge(runs.rename(columns={"i": "j", "c": "b", "k0": "k0_ab", "k1": "k1_ab"}), on="a")
    x = x[x["b"] != x["c"]].merge(runs.rename(columns={"i": "m", "a": "b", "k0": "k0_bc", "k1": "k1_bc"}),
                                  on=["b", "c"])
    if not len(x):
        return out
    lo = np.maximum(np.maximum(x["k0"], x["k0_ab"]), x["k0_bc"]).to_numpy()
    hi = np.minimum(np.minimum(x["k1"], x["k1_ab"]), x["k1_bc"]).to_numpy()
    skip = (hi - lo) >= cover * (x["k1"] - x["k0"]).to_numpy()
    out[x["i"].to_numpy()[skip]] = True
    return out


def _project(g, f, l_):
    """Distance from follower samples to the leader's path near sample l, and the time there (ns)."""
    n = len(g["k"])
    px, py = g["x"][f], g["y"][f]
    best_d = np.hypot(px - g["x"][l_], py - g["y"][l_])
    best_t = (g["k"][l_] * g["dt"]).astype(np.float64)
    for step in (-1, 1):
        o = l_ + step
        oc = np.clip(o, 0, n - 1)
        ok = (o >= 0) & (o < n) & (g["seg"][oc] == g["seg"][l_]) & (np.abs(g["k"][oc] - g["k"][l_]) == 1)
        ax, ay = g["x"][l_], g["y"][l_]
        bx, by = g["x"][oc], g["y"][oc]
        ux, uy = bx - ax, by - ay
        L2 = ux * ux + uy * uy
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.clip(((px - ax) * ux + (py - ay) * uy) / L2, 0.0, 1.0)
        u = np.where(ok & (L2 > 0), u, 0.0)
        d = np.hypot(px - (ax + u * ux), py - (ay + u * uy))
        t = g["k"][l_] * g["dt"] + step * u * g["dt"]
        better = ok & (d < best_d)
        best_d = np.where(better, d, best_d)
        best_t = np.where(better, t, best_t)
    return best_d, best_t


def _same_tick_distance(g, f, tl):
    """Distance from g-sample f to track tl's grid sample at the same tick (NaN if it has none)."""
    pc, hit = grid_lookup(g, tl, g["k"][f])
    d = np.hypot(g["x"][f] - g["x"][pc], g["y"][f] - g["y"][pc])
    return np.where(hit, d, np.nan)

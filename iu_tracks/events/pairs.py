"""Type II events (track x track): the grid, its index, MEET (FOLLOW: follow.py; ALONGSIDE: together.py).

Tracks are resampled onto one time grid (ticks of `motion.grid_dt_s`, aligned to the UTC epoch so
that every window of a run sees the same ticks). Candidate pairs come from a spatio-temporal hash
index, never from all pairs: grid samples are binned into (time bucket, cell x, cell y) keys,
sorted once, and each occupied cell is joined with its neighbour cells only.

MEET: both tracks slow and within d_meet at the same tick, until they part beyond d_leave or
either speeds up past v_leave (two thresholds: hysteresis), for at least t_min.

FOLLOW: at tick k, A is within d_path of the path B drew earlier, at a point B passed lag seconds
ago with lag in [lag_min, lag_max], heading the same way (within angle_max), both moving. Of all
such B, the one with the smallest lag is A's leader (the nearest track ahead on that path), so a
column of n movers gives n - 1 FOLLOWs, not every pair. How it differs from look-alikes:
- side by side: A is closest to B's path where B is now (lag ~ 0 < lag_min): not following;
- passing in opposite directions: the headings differ by ~180 deg > angle_max: not following;
- crossing paths: A is near B's path for an instant only, at a large angle: not following;
- overtaking: A follows B while it trails B within the bounds, and stops when it draws level.
"""

from __future__ import annotations

import numpy as np

from ..parallel import both, core_to_spare
from . import arrays as A

NS = A.NS
_MASK16 = 0xFFFF
# half neighbourhood for symmetric pairs (the cell itself is handled apart), full for directed ones
_HALF = ((1, -1), (1, 0), (1, 1), (0, 1))
_FULL = tuple((dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1))


def extract(b, out) -> None:
    want = [t for t in ("MEET", "FOLLOW", "ALONGSIDE") if b.rules.enabled(t)]
    if not want or b.n_tracks < 2:
        return
    enabled = np.zeros(b.n_tracks, bool)
    for t in want:
        enabled |= b.track_enabled(t)
    if enabled.sum() < 2:
        return
    g = resample(b, enabled)
    if len(g["k"]) == 0:
        return
    from .follow import follow
    from .together import alongside

    # FOLLOW (the most work) on the helper thread, MEET and ALONGSIDE here, where a core is free:
    # each reads the grid and the batch only, into its own collector; their events join `out` in
    # this order (the frame breaks ties by it), so the events are the same as one after the other
    parts = {t: type(out)(b) for t in want}
    run = {"MEET": _meet, "FOLLOW": follow, "ALONGSIDE": alongside}
    mine = [t for t in want if t != "FOLLOW"]
    both(lambda: [run[t](b, g, parts[t]) for t in mine],
         lambda: follow(b, g, parts["FOLLOW"]) if "FOLLOW" in want else None,
         threads=2 if mine and "FOLLOW" in want and core_to_spare() else 1)
    for t in want:
        out.parts.extend(parts[t].parts)


def resample(b, track_mask) -> dict:
    """Grid samples (tick k, position, velocity, speed, track) of every segment of the tracks in mask."""
    m = b.motion
    dt = int(round(b.rules.motion.grid_dt_s * NS))
    seg_start = m["seg_start"]
    sf = np.flatnonzero(seg_start)
    sl = np.r_[sf[1:] - 1, b.n - 1]
    use = track_mask[b.code[sf]]
    sf, sl = sf[use], sl[use]
    k0 = -((-b.t[sf]) // dt)  # ceil
    k1 = b.t[sl] // dt
    cnt = np.maximum(k1 - k0 + 1, 0)
    owner, off = A.expand_ranges(np.zeros(len(cnt), np.int64), cnt)
    k = k0[owner] + off
    T = k * dt
    # sample at or before each tick, inside the segment
    seg = A.group_ids(seg_start)
    first_t = b.t[np.flatnonzero(seg_start)]
    key = (seg << 40) + (b.t - first_t[seg]) // 1000
    sidx = seg[sf][owner]
    qkey = (sidx << 40) + (T - first_t[sidx]) // 1000
    j = np.searchsorted(key, qkey, side="right") - 1
    j = np.clip(j, sf[owner], sl[owner])
    j2 = np.minimum(j + 1, sl[owner])
    span = (b.t[j2] - b.t[j]).astype(np.float64)
    w = np.where(span > 0, (T - b.t[j]) / np.where(span > 0, span, 1.0), 0.0)

    def lerp(v):
        return v[j] + (v[j2] - v[j]) * w

    vx, vy = np.nan_to_num(lerp(m["vx"])), np.nan_to_num(lerp(m["vy"]))
    # observed: the tick is on a sample or between two samples closer than a data gap (of the
    # segment's own spacing: a sparse tracker's every spacing is no gap)
    n_seg = np.maximum(sl - sf, 1)
    gap_ns = np.maximum(b.rules.base("type2").data_gap_s * NS, 3.0 * (b.t[sl] - b.t[sf]) / n_seg)
    obs = (span < gap_ns[owner]) | (T == b.t[j])
    # speed NaN where either neighbour's speed is one-sided (rules then hold their state)
    return {"k": k, "x": lerp(m["xm"]), "y": lerp(m["ym"]), "vx": vx, "vy": vy,
            "sp": lerp(m["speed_q"]), "track": b.code[j], "seg": sidx, "dt": dt, "obs": obs}


def _pack(tb, cx, cy):
    """(time bucket, cell x, cell y) -> one int64 key; cells wrap at 2**16 (a wrapped neighbour is
    only an extra candidate, removed by the distance test)."""
    return (tb << 32) | ((cx & _MASK16) << 16) | (cy & _MASK16)


def _cells(x, y, cell):
    # cells a hair wider than the search distance: a pair at exactly `cell` metres (after
    # rounding) is always in neighbouring cells
    c = cell * (1 + 1e-9) + 1e-12
    return np.floor(x / c).astype(np.int64), np.floor(y / c).astype(np.int64)


def _join(src_keys_sorted, src_start, src_cnt, dst_unique, dst_start, dst_cnt, targets):
    """Member pairs (position in src order, position in dst order) of cells src x the dst cells
    whose keys are `targets` (one target key per src cell)."""
    pos = np.searchsorted(dst_unique, targets)
    pos_c = np.minimum(pos, len(dst_unique) - 1)
    hit = (pos < len(dst_unique)) & (dst_unique[pos_c] == targets)
    s = np.flatnonzero(hit)
    d = pos_c[hit]
    a, c = src_cnt[s], dst_cnt[d]
    n = a * c
    owner, off = A.expand_ranges(np.zeros(len(n), np.int64), n)
    q, r = np.divmod(off, c[owner])
    return src_start[s][owner] + q, dst_start[d][owner] + r


def _index(keys):
    order = np.argsort(keys, kind="stable")
    ks = keys[order]
    st = A.group_starts(ks)
    starts = np.flatnonzero(st)
    uniq = ks[starts]
    cnt = np.diff(np.r_[starts, len(ks)])
    return order, uniq, starts, cnt


def same_tick_pairs(k, x, y, cell):
    """Index pairs (i, j), i != j unordered, of samples at the same tick within `cell` metres."""
    if len(k) < 2:
        e = np.zeros(0, np.int64)
        return e, e
    fin = np.isfinite(x) & np.isfinite(y)
    if not fin.all():  # a sample without a position (NaN) pairs with nothing
        idx = np.flatnonzero(fin)
        i, j = same_tick_pairs(k[idx], x[idx], y[idx], cell)
        return idx[i], idx[j]
    kmin = k.min()
    cx, cy = _cells(x, y, cell)
    keys = _pack(k - kmin, cx, cy)
    order, uniq, starts, cnt = _index(keys)
    tb = (uniq >> 32)
    ucx = (uniq >> 16) & _MASK16
    ucy = uniq & _MASK16
    I, J = [], []
    # within a cell: i < j (only cells of two or more samples: no key lookup needed)
    many = np.flatnonzero(cnt > 1)
    c = cnt[many]
    owner, off = A.expand_ranges(np.zeros(len(many), np.int64), c * c)
    i = starts[many][owner] + off // c[owner]
    j = starts[many][owner] + off % c[owner]
    keep = i < j
    I.append(i[keep])
    J.append(j[keep])
    for dx, dy in _HALF:
        i, j = _join(uniq, starts, cnt, uniq, starts, cnt, _pack(tb, ucx + dx, ucy + dy))
        I.append(i)
        J.append(j)
    i = order[np.concatenate(I)]
    j = order[np.concatenate(J)]
    keep = _within(x[i] - x[j], y[j] - y[i], cell)
    return i[keep], j[keep]


def _within(dx, dy, r) -> np.ndarray:
    """np.hypot(dx, dy) <= r, exactly as that, at the cost of a square for most rows: hypot (a
    libm call per row) only for those whose square sum is within a hair of r squared (a sum of
    squares has an error far below 1e-9, and one that overflows is of a distance beyond any r)."""
    with np.errstate(over="ignore"):
        near = np.flatnonzero(dx * dx + dy * dy <= (r * (1 + 1e-9)) ** 2)
    out = np.zeros(len(dx), bool)
    out[near] = np.hypot(dx[near], dy[near]) <= r
    return out


def lagged_pairs(k, x, y, cell, lag_ticks, follower, leader, apart=None):
    """Directed pairs (f, l): f among `follower` samples, l among `leader` samples, within `cell`
    metres, with 0 <= k[f] - k[l] <= lag_ticks (and, with `apart`, a group code per sample, e.g.
    the track: apart[f] != apart[l], tested before the distance).

    The leaders are sorted once by (cell, tick); a follower's candidates in each of the nine cells
    around its own are then one range of them, found by two binary searches: the ticks within its
    lag window, and no others (a join of time buckets would gather twice as many and drop half by
    the lag test). Pairs come by neighbour cell, then follower, then the leader's tick.
    """
    fin = np.isfinite(x) & np.isfinite(y)  # a sample without a position (NaN) pairs with nothing
    fi = np.flatnonzero(np.asarray(follower, bool) & fin)
    li = np.flatnonzero(np.asarray(leader, bool) & fin)
    e = np.zeros(0, np.int64)
    if not len(fi) or not len(li):
        return e, e
    # ticks as ranks among the leaders' own (fewer than 2**32: they fit the key beside the cell)
    ticks = np.unique(k[li])
    ls, lks = _by_cell_and_tick(li, k, x, y, cell, ticks)
    # the followers in the same order: each neighbour cell's searches then run in increasing
    # order, and the gathers below through memory in it
    fs = ls if np.array_equal(fi, li) else _by_cell_and_tick(fi, k, x, y, cell, ticks)[0]
    kf = k[fs]
    lo = np.searchsorted(ticks, kf - int(lag_ticks)).astype(np.uint64)  # first leader tick >= k - lag
    hi = np.searchsorted(ticks, kf, side="right").astype(np.uint64)  # past the last one <= k
    xl, yl = x[ls], y[ls]
    xf, yf = x[fs], y[fs]
    af, al = (None, None) if apart is None else (apart[fs], apart[ls])
    cxf, cyf = _cells(xf, yf, cell)
    F, L = [], []
    for dx, dy in _FULL:
        base = _cell_id(cxf + dx, cyf + dy) << np.uint64(32)
        a = np.searchsorted(lks, base | lo)
        n = np.searchsorted(lks, base | hi) - a
        i, j = A.expand_ranges(a, n)  # (follower, leader in key order)
        if af is not None:
            keep = af[i] != al[j]
            i, j = i[keep], j[keep]
        keep = _within(xf[i] - xl[j], yf[i] - yl[j], cell)
        F.append(fs[i[keep]])
        L.append(ls[j[keep]])
    return np.concatenate(F), np.concatenate(L)


def _by_cell_and_tick(idx, k, x, y, cell, ticks):
    """Samples `idx` sorted by (cell, tick), and their keys: the cell id above 32 bits, the rank
    of the tick among `ticks` below."""
    cx, cy = _cells(x[idx], y[idx], cell)
    key = (_cell_id(cx, cy) << np.uint64(32)) | np.searchsorted(ticks, k[idx]).astype(np.uint64)
    order = np.argsort(key, kind="stable")
    return idx[order], key[order]


def _cell_id(cx, cy):
    """(cell x, cell y) -> one uint64 below 2**32 (wrapping at 2**16 as `_pack`)."""
    return (((cx & _MASK16) << 16) | (cy & _MASK16)).astype(np.uint64)


def _pairable(b, ta, tb):
    """Candidate pairs kept: two different tracks, of one sensor unless [type2] same_sensor_only is off
    (a mover seen by two cameras has a track in each at the same place: it would pair with itself)."""
    keep = ta != tb
    if b.rules.base("type2").same_sensor_only:
        _, code = np.unique(np.asarray(b.sensor, dtype=str), return_inverse=True)  # per track, small
        if code.max(initial=0) > 0:  # one sensor: every pair is of one sensor
            keep &= code[ta] == code[tb]
    return keep


def _pair_param(b, section, name, ta, tb):
    """A pair's parameter: the tracks' own when both resolve to the same profile, else the base set's."""
    per_track = b.track_param(section, name)
    base = getattr(b.rules.base(section), name)
    same = b.profile[ta] == b.profile[tb]
    return np.where(same, per_track[ta], base)


def _pair_runs(pair_key, k, on, off, merge_ticks, min_ticks, hold=None):
    """Runs of the hysteresis state of each pair over ticks (absent ticks are off).

    Inputs are sorted by (pair_key, k). Returns (start, end) positions of the runs kept.
    `hold` = (g, ta, tb): runs are also joined through a break of up to `[type2] hold_max_s`
    whose ticks where both tracks are observed number at most the merge gap (`_unobserved`).
    """
    gs = A.group_starts(pair_key)
    gs[1:] |= (k[1:] != k[:-1] + 1)
    state = A.hysteresis(on, off, gs)
    s, e = A.runs(state, gs)
    if not len(s):
        return s, e
    # merge runs of the same pair separated by a short gap (measured in ticks)
    pk = pair_key
    gap = k[s[1:]] - k[e[:-1]]
    if hold is not None:
        g, ta, tb, hold_ticks = hold[:4]
        lag = hold[4] if len(hold) > 4 else None  # FOLLOW: ticks by which tb's path is behind
        # a break's unobserved ticks (either track without data) do not count towards its length
        cand = np.flatnonzero((pk[s[1:]] == pk[e[:-1]]) & (gap > merge_ticks[s[1:]]) & (gap <= hold_ticks))
        if len(cand):
            gap = gap.copy()
            q = e[:-1][cand]
            gap[cand] -= _unobserved(g, ta[q], tb[q], k[q] + 1, gap[cand] - 1, None if lag is None else lag[q])
    join = (pk[s[1:]] == pk[e[:-1]]) & (gap <= merge_ticks[s[1:]])
    keep = np.r_[True, ~join]
    last = np.r_[np.flatnonzero(keep)[1:] - 1, len(s) - 1]
    s, e = s[keep], e[last]
    ok = (k[e] - k[s]) >= min_ticks[s]
    return s[ok], e[ok]


def _hold(b, g, ta, tb, lag_ticks=None):
    """The `hold` argument of `_pair_runs` for pairs (ta, tb) on grid `g` (None: off); `lag_ticks`
    (FOLLOW, per row): how far behind tb's path is (a tick is also blind where tb was unobserved
    that much earlier: the follower passes where the leader's path has a hole)."""
    hold_s = b.rules.base("type2").hold_max_s
    if hold_s <= 0:
        return None
    ticks = int(np.floor(hold_s * NS / g["dt"] + 1e-9))
    return (g, ta, tb, ticks) if lag_ticks is None else (g, ta, tb, ticks, lag_ticks)


def _unobserved(g, ta, tb, k0, n, lag=None):
    """Per break: how many of the ticks k0 .. k0 + n - 1 have track ta or track tb unobserved
    (no grid sample there, e.g. between two segments, or a tick inside a data gap), or, with
    `lag` (ticks per break), tb unobserved `lag` ticks earlier."""
    owner, off = A.expand_ranges(np.zeros(len(n), np.int64), np.maximum(n, 0))
    kk = k0[owner] + off
    pa, ha = grid_lookup(g, ta[owner], kk)
    pb, hb = grid_lookup(g, tb[owner], kk)
    blind = ~(ha & g["obs"][pa] & hb & g["obs"][pb])
    if lag is not None:  # the follower passes where the leader was that many ticks earlier
        pl, hl = grid_lookup(g, tb[owner], kk - lag[owner])
        blind |= ~(hl & g["obs"][pl])
    return np.bincount(owner, weights=blind, minlength=len(n)).astype(np.int64)


def grid_lookup(g, track, kk):
    """(position, found) of each track's grid sample at tick kk (grid samples are sorted by track,
    then tick); position is clipped into range where none is found."""
    kmin = min(int(g["k"].min()), int(kk.min(initial=g["k"].min())))
    key = g["track"].astype(np.int64) * (1 << 33) + (g["k"] - kmin)
    q = np.asarray(track).astype(np.int64) * (1 << 33) + (kk - kmin)
    pos = np.minimum(np.searchsorted(key, q), len(key) - 1)
    return pos, key[pos] == q


def _meet(b, g, out):
    dt = g["dt"]
    ok_track = b.track_enabled("MEET")
    v_leave_max = float(np.max(b.track_param("MEET", "v_leave_mps")[ok_track], initial=0.0))
    d_leave_max = float(np.max(b.track_param("MEET", "d_leave_m")[ok_track], initial=0.0))
    slow = ok_track[g["track"]] & ~(g["sp"] > v_leave_max)
    si = np.flatnonzero(slow)
    if len(si) < 2 or d_leave_max <= 0:
        return
    i, j = same_tick_pairs(g["k"][si], g["x"][si], g["y"][si], d_leave_max)
    i, j = si[i], si[j]
    ti, tj = g["track"][i], g["track"][j]
    keep = _pairable(b, ti, tj)
    i, j, ti, tj = i[keep], j[keep], ti[keep], tj[keep]
    swap = ti > tj
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    ta, tb = g["track"][i], g["track"][j]
    if not len(i):
        return
    pk = ta * b.n_tracks + tb
    order = np.lexsort((g["k"][i], pk))
    i, j, ta, tb, pk = i[order], j[order], ta[order], tb[order], pk[order]
    k = g["k"][i]
    d = np.hypot(g["x"][i] - g["x"][j], g["y"][i] - g["y"][j])
    pp = lambda name: _pair_param(b, "MEET", name, ta, tb)  # noqa: E731
    spa, spb = g["sp"][i], g["sp"][j]
    v_max, v_leave = pp("v_max_mps"), pp("v_leave_mps")
    on = (d <= pp("d_meet_m")) & (spa <= v_max) & (spb <= v_max)
    off = (d > pp("d_leave_m")) | (spa > v_leave) | (spb > v_leave)
    s, e = _pair_runs(pk, k, on, off, np.floor(pp("merge_gap_s") * NS / dt + 1e-9).astype(np.int64),
                      np.ceil(pp("t_min_s") * NS / dt - 1e-9).astype(np.int64), _hold(b, g, ta, tb))
    if not len(s):
        return
    # closest approach within each run
    n = len(k)
    run_of = np.full(n, -1)
    owner, idx = A.expand_ranges(s, e - s + 1)
    run_of[idx] = owner
    dd = np.where(run_of >= 0, d, np.inf)
    order = np.lexsort((dd, run_of))
    firsts = order[np.searchsorted(run_of[order], np.arange(len(s)))]
    con = A.cumsum0(on.astype(np.float64))
    score = (con[e + 1] - con[s]) / (e - s + 1)
    xm = (g["x"][i] + g["x"][j]) / 2
    ym = (g["y"][i] + g["y"][j]) / 2
    attrs = [{"d_min_m": float(d[f]), "x_m": float(xm[f]), "y_m": float(ym[f]),
              "duration_s": float((k[e_] - k[s_]) * dt) / NS}
             for f, s_, e_ in zip(firsts, s, e)]
    out.add("MEET", k[s] * dt, k[e] * dt, ta[s], tb[s], attrs=attrs, score=score)

"""Cross-sensor association: the tracks of several sensors joined into site tracks (world-lines).

Input: one row per (sensor track, whole second) with the smoothed ground state and its 2x2
covariance (`per_second`); the covariance is the pixel noise propagated through the sensor model
(first order: the image-to-ground Jacobian by central differences), so a far-field track of a
camera is metres wide and a near-field one decimetres.

- Overlapping views: candidate pairs of tracks of different sensors come from a spatio-temporal
  index (same second, neighbouring ground cells), never all pairs. A candidate is tested over the
  whole common time: the mean squared Mahalanobis distance of the two smoothed positions on the
  1 s grid, chi-square gated. Accepted pairs are assigned one-to-one per time (scipy
  `linear_sum_assignment` per connected group of a sensor pair, then again for the pairs whose
  tracks do not overlap in time with the partners already chosen).
- Hand-offs between views that do not overlap: the end of one (already associated) group to the
  start of a group of another sensor, within a gap that grows for slow movers (`gap_limit_s`:
  `gap_any_speed_s`, or the time to cross `blind_m` at the movers' speed, at most `max_gap_s`),
  gated by a constant-velocity
  prediction both ways (position covariance grown with the gap), plus an appearance term where
  both tracks have chips (colour histograms, `iu_tracks.site.appearance`), assigned globally per
  hand-off zone (a connected group of candidate hand-offs).

A site track is named by its members' ids joined with '|' in order of first appearance; a site
track with one member keeps that member's id.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..numeric import chebyshev_pairs, chi2_quantile, components, linear_sum_assignment
from .groups import connected_groups, group_ends
from .joins import cell_join, pairs_on


@dataclass(frozen=True)
class AssociationParams:
    """Parameters of the association, each with its unit."""

    sigma_px: float = 2.0  # pixel noise of the georegistered image point (foot point), pixels
    floor_m: float = 0.5  # least position standard deviation (model error, smoothing lag), metres
    ground_sigma_m: float = 3.0  # position standard deviation of a sensor that reports ground positions
    cell_m: float = 15.0  # ground cell of the spatio-temporal index; pairs farther apart at one second are not candidates
    min_overlap_s: int = 1  # fewest common seconds for an overlap association (1: a flicker track at a view's edge)
    p_gate: float = 0.999  # chi-square gate probability
    n_eff_max: int = 4  # most independent samples credited to an overlap (smoothed errors are correlated)
    # a hand-off's gap may be gap_any_speed_s, or longer for a slow mover: the time to cross
    # blind_m at the faster of its two end speeds, never more than max_gap_s (`gap_limit_s`)
    max_gap_s: float = 90.0  # longest hand-off gap at any speed, seconds (a 0.7 m/s walker across blind_m)
    gap_any_speed_s: float = 45.0  # a hand-off gap any mover may have, seconds (a vehicle that slowed in the blind stretch)
    blind_m: float = 60.0  # longest blind stretch bridged at the movers' own speed, metres
    max_gap_motion_s: float = 20.0  # longest gap of a hand-off that motion alone may decide (longer: appearance too)
    min_gap_s: float = -1.0  # hand-offs may start this much before the other track ends, seconds
    q0_mps: float = 0.15  # velocity uncertainty of a constant-velocity prediction, m/s
    q1: float = 0.05  # ... plus this fraction of the speed
    gap_cost_per_s: float = 0.05  # tie-break: prefer short gaps (cost units per second)
    # appearance (where both tracks of a hand-off have chips; iu_tracks.site.appearance): the
    # Bhattacharyya distance B of their colour histograms adds appearance_weight * B to the cost
    # (cost units are those of d2, whose gate is ~13.8), and a hand-off with B > appearance_gate
    # is not a candidate; appearance_weight 0 turns the term off
    appearance_weight: float = 10.0
    appearance_gate: float = 0.8
    # a hand-off outside the motion gate (a mover that turned in the blind stretch) is a candidate
    # when the travel is feasible -- distance <= travel_speed_factor * speed * gap + travel_slack_m
    # -- and its appearance distance is known and <= travel_gate
    travel_speed_factor: float = 1.5
    travel_slack_m: float = 5.0
    travel_gate: float = 0.4
    # a hand-off back into the same sensor (the mover left its view and came back, or the tracker
    # lost it for longer than the linker bridges) needs at least this gap, seconds, and appearance
    # within same_sensor_gate: one camera's lighting and white balance are the same at both ends,
    # so one mover's two tracks differ by noise and pose only (B <= 0.19 over the six-camera
    # site's true returns, seeds 1-2 08:00), while travel_gate allows for two cameras' lighting
    same_sensor_gap_s: float = 3.0
    same_sensor_gate: float = 0.2


def _inv2(a, b, c):
    """Inverse of [[a, b], [b, c]] as (a', b', c')."""
    det = a * c - b * b
    return c / det, -b / det, a / det


def _mahal2(dx, dy, sxx, sxy, syy):
    ia, ib, ic = _inv2(sxx, sxy, syy)
    return ia * dx * dx + 2 * ib * dx * dy + ic * dy * dy


def position_covariance(model, uv_px: np.ndarray, t_ns: np.ndarray | None, params: AssociationParams) -> np.ndarray:
    """(N, 3) covariance (xx, xy, yy) of ground points georegistered from pixels (N, 2): sigma_px
    propagated through the model's Jacobian (central differences, 1 px), plus floor_m^2."""
    n = len(uv_px)
    out = np.full((n, 3), np.nan)
    if n == 0:
        return out
    steps = (np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    cols = []
    for e in steps:
        hi = model.image_to_ground(uv_px + e, t_ns)[:, :2]
        lo = model.image_to_ground(uv_px - e, t_ns)[:, :2]
        cols.append((hi - lo) / 2.0)
    ju, jv = cols  # d(x, y)/du, d(x, y)/dv, metres per pixel
    s2, f2 = params.sigma_px ** 2, params.floor_m ** 2
    out[:, 0] = s2 * (ju[:, 0] ** 2 + jv[:, 0] ** 2) + f2
    out[:, 1] = s2 * (ju[:, 0] * ju[:, 1] + jv[:, 0] * jv[:, 1])
    out[:, 2] = s2 * (ju[:, 1] ** 2 + jv[:, 1] ** 2) + f2
    return out


def _assign(edges: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """One-to-one choice among weighted edges (columns a, b, cost): linear_sum_assignment per
    connected group (a group of one edge is taken as it is, without a solver call)."""
    if edges.empty:
        return edges
    ia, ua = pd.factorize(edges[a])
    ib, ub = pd.factorize(edges[b])
    n = len(ua) + len(ub)
    g = components(ia, len(ua) + ib, n)[ia]
    cost = edges["cost"].to_numpy(dtype=float)
    size = np.bincount(g, minlength=n)[g]
    keep = size == 1
    multi = np.flatnonzero(~keep)
    lsap = linear_sum_assignment() if multi.size else None
    for rows in pd.Series(multi).groupby(g[multi]).indices.values():
        pos = multi[rows]
        ra, ua_ = pd.factorize(ia[pos])
        rb, ub_ = pd.factorize(ib[pos])
        big = cost[pos].max() * 10 + 1e6  # a pair that is not a candidate is never chosen
        m = np.full((len(ua_), len(ub_)), big)
        m[ra, rb] = cost[pos]
        r, c = lsap(m)
        ok = m[r, c] < big
        chosen = np.isin(ra * len(ub_) + rb, r[ok] * len(ub_) + c[ok])
        keep[pos[chosen]] = True
    return edges[keep]


def overlap_candidates(sec: pd.DataFrame, params: AssociationParams) -> pd.DataFrame:
    """Pairs (track_a, track_b) of different sensors (sensor_a < sensor_b) within one cell of each
    other at some second (the same second and neighbouring cells of the ground grid) and, where
    the covariances are given, within the one-second chi-square gate there: the mean over the
    overlap can pass its gate only if some second passes this one. The join is on integer keys
    and row numbers only (the states are taken by row afterwards, not carried through the join)."""
    c = params.cell_m
    x, y = sec["x"].to_numpy(float), sec["y"].to_numpy(float)
    sensor = sec["sensor"].to_numpy()
    sv = sec["s"].to_numpy(np.int64)
    cx, cy = np.floor(x / c).astype(np.int64), np.floor(y / c).astype(np.int64)
    hi = np.flatnonzero(sensor != sensor.min()) if len(sec) else np.zeros(0, np.intp)  # sensor_b is never the first
    i, j = cell_join(sv, cx, cy, hi)
    i, j = i[sensor[i] < sensor[j]], j[sensor[i] < sensor[j]]
    if "cxx" in sec and len(i):
        # a pair is a candidate only where it is within the one-second gate at some second
        cxx, cxy, cyy = (sec[k].to_numpy(float) for k in ("cxx", "cxy", "cyy"))
        d2 = _mahal2(x[i] - x[j], y[i] - y[j], cxx[i] + cxx[j], cxy[i] + cxy[j], cyy[i] + cyy[j])
        i, j = i[d2 <= chi2_quantile(params.p_gate, 2)], j[d2 <= chi2_quantile(params.p_gate, 2)]
    track = sec["track"].to_numpy()
    return pd.DataFrame({"track_a": track[i], "track_b": track[j]}).drop_duplicates().reset_index(drop=True)


def overlap_tests(sec: pd.DataFrame, pairs: pd.DataFrame, params: AssociationParams) -> pd.DataFrame:
    """Each candidate pair tested over its whole common time: n common seconds, mean squared
    Mahalanobis distance, mean distance, gate and score (exp(-mean d2 / 2)); in the order of
    `pairs`, those with a common second. Row numbers and sorted (track, second) keys, no joins
    of the state columns (`sec` has one row per track and second)."""
    tc, tu = pd.factorize(sec["track"])
    pa, pb = pd.Index(tu).get_indexer(pairs["track_a"]), pd.Index(tu).get_indexer(pairs["track_b"])
    known = (pa >= 0) & (pb >= 0)
    pairs, pa, pb = pairs[known], pa[known], pb[known]
    order = np.argsort(tc, kind="stable")  # each track's rows, in sec order
    cnt = np.bincount(tc, minlength=len(tu))
    first = np.cumsum(cnt) - cnt
    na = cnt[pa]
    p = np.repeat(np.arange(len(pa)), na)
    ia = order[np.repeat(first[pa], na) + np.arange(int(na.sum())) - np.repeat(np.cumsum(na) - na, na)]
    sv = sec["s"].to_numpy(np.int64)
    s0 = int(sv.min()) if len(sv) else 0
    span = int(sv.max()) - s0 + 1 if len(sv) else 1
    key = tc.astype(np.int64) * span + (sv - s0)
    ko = np.argsort(key, kind="stable")
    ks = key[ko]
    q = pb[p].astype(np.int64) * span + (sv[ia] - s0)
    pos = np.minimum(np.searchsorted(ks, q), max(len(ks) - 1, 0))
    hit = (ks[pos] == q) if len(ks) else np.zeros(0, bool)
    p, ia, ib = p[hit], ia[hit], ko[pos[hit]]
    x, y = sec["x"].to_numpy(float), sec["y"].to_numpy(float)
    cxx, cxy, cyy = (sec[k].to_numpy(float) for k in ("cxx", "cxy", "cyy"))
    dx, dy = x[ia] - x[ib], y[ia] - y[ib]
    d2 = _mahal2(dx, dy, cxx[ia] + cxx[ib], cxy[ia] + cxy[ib], cyy[ia] + cyy[ib])
    m = len(pa)
    n = np.bincount(p, minlength=m)
    t0 = np.full(m, np.iinfo(np.int64).max)
    t1 = np.full(m, np.iinfo(np.int64).min)
    np.minimum.at(t0, p, sv[ia])
    np.maximum.at(t1, p, sv[ia])
    ok = n > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        t = pd.DataFrame({"track_a": pairs["track_a"].to_numpy()[ok], "track_b": pairs["track_b"].to_numpy()[ok],
                          "n": n[ok], "mean_d2": (np.bincount(p, weights=d2, minlength=m) / n)[ok],
                          "mean_d_m": (np.bincount(p, weights=np.hypot(dx, dy), minlength=m) / n)[ok],
                          "t0": t0[ok], "t1": t1[ok]})
    k = np.minimum(t["n"], params.n_eff_max)
    t["gate"] = chi2_quantile(params.p_gate, 2 * k.to_numpy()) / k
    t["ok"] = (t["n"] >= params.min_overlap_s) & (t["mean_d2"] <= t["gate"])
    t["score"] = np.exp(-0.5 * t["mean_d2"])
    return t


def _compatible(cand: pd.DataFrame, chosen: pd.DataFrame, spans: pd.DataFrame) -> pd.Series:
    """For each candidate (track_a, track_b): neither track overlaps in time a partner, of the
    other's sensor, already chosen for the other side. Positions in `spans` by track (an Index
    lookup per column, not a label lookup per row); the chosen partners by a sorted search."""
    where = pd.Index(spans["track"])
    sensor, t0, t1 = (spans[c].to_numpy() for c in ("sensor", "t0", "t1"))
    bad = np.zeros(len(cand), bool)
    for me, other in (("track_a", "track_b"), ("track_b", "track_a")):
        # partners already chosen for `me`, of the sensor of `other`
        i, p = pairs_on(where.get_indexer(cand[me].to_numpy()), where.get_indexer(chosen[me].to_numpy()))
        if not len(i):
            continue
        o, q = where.get_indexer(cand[other].to_numpy()[i]), where.get_indexer(chosen[other].to_numpy()[p])
        over = (sensor[o] == sensor[q]) & (t0[o] <= t1[q]) & (t0[q] <= t1[o])
        bad[i[over]] = True
    return pd.Series(~bad, index=cand.index)


def associate_overlaps(sec: pd.DataFrame, params: AssociationParams, rounds: int = 3,
                       spans: pd.DataFrame | None = None) -> pd.DataFrame:
    """Accepted overlap links (track_a, track_b, n, mean_d2, score, ...), one-to-one per time.
    `spans`: `track_spans(sec)` where the caller has it."""
    tests = overlap_tests(sec, overlap_candidates(sec, params), params)
    cand = tests[tests["ok"]].assign(cost=lambda d: d["mean_d2"])
    spans = track_spans(sec) if spans is None else spans
    chosen = cand.iloc[:0]
    for _ in range(rounds):
        if cand.empty:
            break
        cand = cand[_compatible(cand, chosen, spans)] if len(chosen) else cand
        pick = _assign(cand, "track_a", "track_b")
        if pick.empty:
            break
        chosen = pd.concat([chosen, pick])
        cand = cand.drop(pick.index)
    return chosen.reset_index(drop=True)


def track_spans(sec: pd.DataFrame) -> pd.DataFrame:
    """Per track: sensor, class, first and last second, and the state (x, y, vx, vy, cov) there.
    Tracks in order; the rows found by one sort of (track, second), taken by position."""
    tr, sv = sec["track"].to_numpy(), sec["s"].to_numpy()
    order = np.lexsort((sv, tr))
    ts = tr[order]
    start = np.flatnonzero(np.r_[True, ts[1:] != ts[:-1]]) if len(ts) else np.zeros(0, np.intp)
    fi, li = order[start], order[np.r_[start[1:], len(ts)].astype(np.intp) - 1]

    def at(c, rows):  # (a numpy column by numpy's take: no pandas Series made of each)
        col = sec[c]
        return col.to_numpy()[rows] if isinstance(col.dtype, np.dtype) else col.iloc[rows].reset_index(drop=True)

    out = {"track": at("track", fi), "sensor": at("sensor", fi), "cls": at("cls", fi),
           "t0": at("s", fi), "t1": at("s", li)}
    for c in ("x", "y", "vx", "vy", "cxx", "cxy", "cyy"):
        out[c + "_0"], out[c + "_1"] = at(c, fi), at(c, li)
    return pd.DataFrame(out)


def gap_limit_s(speed_mps, params: AssociationParams) -> np.ndarray:
    """Longest hand-off gap, seconds, for a mover of this speed (m/s; of a hand-off: the faster of
    its two ends): gap_any_speed_s, or the time to cross blind_m at that speed when longer, at
    most max_gap_s. A fixed time would let a fast vehicle's window hold many others and still be
    too short for a slow walker across the same blind stretch."""
    v = np.asarray(speed_mps, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.where(v > 0, params.blind_m / v, np.inf)
    return np.minimum(params.max_gap_s, np.maximum(params.gap_any_speed_s, np.nan_to_num(cross, nan=np.inf)))


def _reach_m(ends: pd.DataFrame, starts: pd.DataFrame, params: AssociationParams) -> tuple[np.ndarray, np.ndarray]:
    """Per group end (its last state) and group start (its first state): a reach r, metres, such
    that a hand-off between them can pass its gates (`cv_ok` or `travel_ok`) only if the ends are
    within r_end + r_start of each other. The mean d2 within G means one of the two predictions
    within G, so the distance is at most |v| |dt| + sqrt(G) (sqrt(tr C_e) + sqrt(tr C_s) +
    sqrt(2) (q0 + q1 |v|) |dt|) (the largest eigenvalue is at most the trace); travel_ok's bound is
    travel_speed_factor (|v_e| + |v_s|) dt + travel_slack_m, with |dt| at most each end's own
    `gap_limit_s` (a hand-off's limit, of its faster end, is at most either end's). NaN where a
    state is missing (such a hand-off passes neither gate)."""
    g = chi2_quantile(params.p_gate, 2)
    out = []
    for df, k in ((ends, "1"), (starts, "0")):
        v = np.hypot(df[f"vx_{k}"].to_numpy(float), df[f"vy_{k}"].to_numpy(float))
        d = np.maximum(gap_limit_s(v, params), abs(params.min_gap_s))
        tr = np.nan_to_num(df[f"cxx_{k}"].to_numpy(float) + df[f"cyy_{k}"].to_numpy(float), nan=0.0)
        cv = (v + np.sqrt(2 * g) * (params.q0_mps + params.q1 * v)) * d
        r = np.maximum(cv, params.travel_speed_factor * v * d) + np.sqrt(g * np.maximum(tr, 0.0))
        r = r + 0.5 * params.travel_slack_m + 1e-3
        xy = np.isfinite(df[f"x_{k}"].to_numpy(float)) & np.isfinite(df[f"y_{k}"].to_numpy(float))
        out.append(np.where(xy & np.isfinite(r), r, np.nan))
    return out[0], out[1]


def _handoff_pairs(ends: pd.DataFrame, starts: pd.DataFrame, params: AssociationParams,
                   index: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Every (end, start) with min_gap_s <= start t0 - end t1 <= max_gap_s and within reach
    (`_reach_m`), as rows (ie, js) of ends and starts, by end then start: Chebyshev boxes over (x, y, t)
    (`numeric.chebyshev_pairs`), one per pair of reach classes (powers of 2, so one fast vehicle does not widen
    every box), never every pair of a time window: linear in tracks at a given density.
    index=False: every pair of ends and starts instead (the reference the tests check against)."""
    re_, rs_ = _reach_m(ends, starts, params)
    lo, hi = params.min_gap_s - 1e-6, params.max_gap_s + 1e-6  # a little wide: the caller filters exactly
    c, h = (lo + hi) / 2.0, max((hi - lo) / 2.0, 1e-3)
    pe = np.c_[ends["x_1"], ends["y_1"], ends["t1"] + c].astype(float)
    ps = np.c_[starts["x_0"], starts["y_0"], starts["t0"]].astype(float)
    if not index:
        return np.repeat(np.arange(len(ends)), len(starts)), np.tile(np.arange(len(starts)), len(ends))
    ie, js = _reach_pairs(pe, ps, re_, rs_, h)
    dist = np.hypot(pe[ie, 0] - ps[js, 0], pe[ie, 1] - ps[js, 1])
    gap = ps[js, 2] - (pe[ie, 2] - c)
    ok = (dist <= re_[ie] + rs_[js]) & (gap >= lo) & (gap <= hi)
    order = np.lexsort((js[ok], ie[ok]))  # a fixed order: by end, then start
    return ie[ok][order], js[ok][order]


def _pair_frame(ends: pd.DataFrame, starts: pd.DataFrame, ie: np.ndarray, js: np.ndarray) -> pd.DataFrame:
    """The pairs (ie, js) of ends and starts, one row each: their columns suffixed _e and _s."""
    e = ends.iloc[ie].reset_index(drop=True).add_suffix("_e")
    return pd.concat([e, starts.iloc[js].reset_index(drop=True).add_suffix("_s")], axis=1)


def _reach_pairs(pe: np.ndarray, ps: np.ndarray, re_: np.ndarray, rs_: np.ndarray, h: float):
    """Index pairs (i, j) of points pe (x, y, t) and ps with |dx|, |dy| <= the reach of their
    classes and |dt| <= h: a superset of those within re_[i] + rs_[j] (NaN reach: none)."""
    ke = np.where(np.isfinite(re_), np.ceil(np.log2(np.maximum(np.nan_to_num(re_, nan=1.0), 1.0))), -1)
    ks = np.where(np.isfinite(rs_), np.ceil(np.log2(np.maximum(np.nan_to_num(rs_, nan=1.0), 1.0))), -1)
    ie, js = [np.zeros(0, np.intp)], [np.zeros(0, np.intp)]
    for a in np.unique(ke[ke >= 0]):
        ea = np.flatnonzero(ke == a)
        for b in np.unique(ks[ks >= 0]):
            sb = np.flatnonzero(ks == b)
            scale = np.array([2.0 ** a + 2.0 ** b, 2.0 ** a + 2.0 ** b, h])  # box: reach in x, y; the window in t
            i, j = chebyshev_pairs(pe[ea] / scale, ps[sb] / scale)
            ie.append(ea[i])
            js.append(sb[j])
    return np.concatenate(ie), np.concatenate(js)


def handoff_candidates(spans: pd.DataFrame, group: np.ndarray, params: AssociationParams,
                       index: bool = True) -> pd.DataFrame:
    """Hand-offs from the end of one overlap group to the start of another (a different sensor),
    each with its symmetric constant-velocity Mahalanobis distance d2, its cost (d2 plus half the
    log-determinant of the two predictions' covariances: a long gap's wide prediction is not
    cheaper than a short gap's tight one) and `cv_ok` (d2 within the chi-square gate). Those
    failing the gate are kept when the travel is feasible (`travel_ok`: the distance within
    travel_speed_factor times the faster end speed, plus travel_slack_m, over the gap): a mover
    that turned in the blind stretch, which only appearance can confirm (`_with_appearance`).
    The pairs come from a spatio-temporal index (`_handoff_pairs`; index=False: all pairs)."""
    starts, ends = group_ends(spans, group)
    ie, js = _handoff_pairs(ends, starts, params, index)

    def col(c: str, dtype=None) -> np.ndarray:  # column c of the pairs (c_e: of the end, c_s: of the start)
        df, at = (ends, ie) if c.endswith("_e") else (starts, js)
        return df[c[:-2]].to_numpy(dtype)[at]

    gap = col("t0_s") - col("t1_e")
    ce, cs = col("gcls_e", object), col("gcls_s", object)
    same_cls = (ce == cs) | (ce == "unknown") | (cs == "unknown")
    other_sensor = col("sensor_e") != col("sensor_s")
    state = {c: col(c, float) for c in _HANDOFF_STATE}
    fast = np.maximum(np.hypot(state["vx_1_e"], state["vy_1_e"]), np.hypot(state["vx_0_s"], state["vy_0_s"]))
    within = (gap >= params.min_gap_s) & (gap.astype(float) <= gap_limit_s(fast, params))
    pre = (col("g_e") != col("g_s")) & (other_sensor | (gap >= params.same_sensor_gap_s)) & same_cls & within
    with np.errstate(all="ignore"):  # every pair scored, one filter (a singular covariance: inf, as pandas)
        scores = _handoff_scores(state, gap.astype(float), params)
    scores["cv_other"] = scores["cv_ok"] & other_sensor  # else only a close appearance confirms it
    scores["motion_ok"] = scores["cv_other"] & (scores["gap_s"] <= params.max_gap_motion_s)  # without chips
    keep = np.flatnonzero(pre & scores.pop("keep"))
    order = ("d2", "gap_s", "distance_m", "cv_ok", "travel_ok", "cv_other", "motion_ok", "cost", "score")
    m = pd.concat([_pair_frame(ends, starts, ie[keep], js[keep]), pd.DataFrame({c: scores[c][keep] for c in order})],
                  axis=1)
    return m.rename(columns={"track_e": "track_a", "track_s": "track_b"}).reset_index(drop=True)


_HANDOFF_STATE = ("x_1_e", "y_1_e", "vx_1_e", "vy_1_e", "x_0_s", "y_0_s", "vx_0_s", "vy_0_s",
                  "cxx_1_e", "cxy_1_e", "cyy_1_e", "cxx_0_s", "cxy_0_s", "cyy_0_s")


def _handoff_scores(m: dict, dt: np.ndarray, params: AssociationParams) -> dict:
    """handoff_candidates' columns of the pairs (`m`: their states, arrays; `dt`: gaps, s): d2,
    gap_s, distance_m, cv_ok, travel_ok, cost, score, and `keep` (cv_ok or travel_ok)."""
    d2, logdet = [], []
    for (px, py, vx, vy), (ox, oy), sgn in (
            (("x_1_e", "y_1_e", "vx_1_e", "vy_1_e"), ("x_0_s", "y_0_s"), 1.0),
            (("x_0_s", "y_0_s", "vx_0_s", "vy_0_s"), ("x_1_e", "y_1_e"), -1.0)):
        q2 = ((params.q0_mps + params.q1 * np.hypot(m[vx], m[vy])) * dt) ** 2
        dx = m[ox] - (m[px] + sgn * m[vx] * dt)
        dy = m[oy] - (m[py] + sgn * m[vy] * dt)
        sxx, sxy, syy = m["cxx_1_e"] + m["cxx_0_s"] + q2, m["cxy_1_e"] + m["cxy_0_s"], m["cyy_1_e"] + m["cyy_0_s"] + q2
        d2.append(_mahal2(dx, dy, sxx, sxy, syy))
        logdet.append(np.log(np.maximum(sxx * syy - sxy * sxy, 1e-9)))
    d2 = (d2[0] + d2[1]) / 2.0
    distance = np.hypot(m["x_0_s"] - m["x_1_e"], m["y_0_s"] - m["y_1_e"])
    speed = np.maximum(np.hypot(m["vx_1_e"], m["vy_1_e"]), np.hypot(m["vx_0_s"], m["vy_0_s"]))
    gate = chi2_quantile(params.p_gate, 2)
    cv_ok = d2 <= gate
    travel_ok = distance <= params.travel_speed_factor * speed * np.clip(dt, 0, None) + params.travel_slack_m
    cost = np.minimum(d2, gate) + 0.25 * (logdet[0] + logdet[1])
    return {"d2": d2, "gap_s": dt, "distance_m": distance, "cv_ok": cv_ok, "travel_ok": travel_ok,
            "cost": cost + params.gap_cost_per_s * np.abs(dt), "score": np.exp(-0.5 * d2), "keep": cv_ok | travel_ok}


def _with_appearance(hand: pd.DataFrame, names: pd.Index, appearance, params: AssociationParams) -> pd.DataFrame:
    """Hand-off candidates with the appearance term: column appearance (B, NaN without chips),
    cost += appearance_weight * B, B > appearance_gate dropped; a candidate outside the motion
    gate (only `travel_ok`) is kept only when its appearance is known and within travel_gate, one
    back into the same sensor only within same_sensor_gate (the same lighting at both ends), one
    longer than max_gap_motion_s only when its appearance is known."""
    from .appearance import pair_distances

    if appearance is None or params.appearance_weight <= 0 or hand.empty:
        return hand[hand["motion_ok"]].assign(appearance=np.nan)
    a = pd.Series(names[hand["track_a"].to_numpy(dtype=np.int64)])
    b = pd.Series(names[hand["track_b"].to_numpy(dtype=np.int64)])
    d = pair_distances(appearance(pd.concat([a, b]).unique()), a, b)
    hand = hand.assign(appearance=d, cost=hand["cost"] + params.appearance_weight * np.nan_to_num(d))
    keep = ~(d > params.appearance_gate) & (hand["cv_other"].to_numpy() | (d <= params.travel_gate))
    keep &= hand["motion_ok"].to_numpy() | np.isfinite(d)  # longer than max_gap_motion_s: with chips only
    keep &= (hand["sensor_e"] != hand["sensor_s"]).to_numpy() | (d <= params.same_sensor_gate)
    return hand[keep]


def associate(sec: pd.DataFrame, params: AssociationParams = AssociationParams(),
              appearance=None, membership: bool = True) -> tuple[pd.DataFrame | None, pd.DataFrame]:
    """Site tracks from per-second states (`sec`: track, sensor, cls, s, x, y, vx, vy, cxx, cxy, cyy).
    `appearance`: a function of track names giving their colour histograms
    (`appearance.track_histograms`), or None: hand-offs by motion alone.

    Returns (membership: track -> site_track_id, score; links: kind 'overlap' or 'handoff',
    track_a, track_b, t0_s, t1_s, gap_s, distance_m, score); membership=False: (None, links), for
    a caller that groups the links itself."""
    codes, names = pd.factorize(sec["track"])  # integer keys: the joins below are on tracks
    scodes, snames = pd.factorize(sec["sensor"], sort=True)  # sorted: sensor_a < sensor_b keeps its meaning
    sec = sec.assign(track=codes, sensor=scodes)
    spans = track_spans(sec)
    tracks = pd.Index(spans["track"])
    over = associate_overlaps(sec, params, spans=spans)
    g0 = connected_groups(tracks, over)
    hand = _with_appearance(handoff_candidates(spans, g0, params), names, appearance, params)
    hand = _assign(hand, "g_e", "g_s")  # globally per hand-off zone: a connected group of candidates
    links = pd.concat([
        pd.DataFrame({"kind": "overlap", "track_a": over["track_a"], "track_b": over["track_b"],
                      "t0_s": over["t0"], "t1_s": over["t1"], "gap_s": 0.0, "distance_m": over["mean_d_m"],
                      "score": over["score"]}),
        pd.DataFrame({"kind": "handoff", "track_a": hand["track_a"], "track_b": hand["track_b"],
                      "t0_s": hand["t1_e"], "t1_s": hand["t0_s"], "gap_s": hand["gap_s"],
                      "distance_m": hand["distance_m"], "score": hand["score"]}),
    ], ignore_index=True)
    mem = None
    if membership:
        mem = spans[["track", "sensor", "cls", "t0", "t1"]].assign(g=connected_groups(tracks, links))
        mem["track"], mem["sensor"] = names[mem["track"].to_numpy()], snames[mem["sensor"].to_numpy()]
    for c in ("track_a", "track_b"):
        links[c] = names[links[c].to_numpy(dtype=np.int64)]
    return mem, links

"""Candidate pairs for fragment linking (iu_tracks.link), from an index, never from all pairs:
a time window for moving links (a longer one for the fast ends that may bridge more), a grid
over (x, y, t) of the standing ends for still ones; and the one-to-one assignment of the gated pairs."""

from __future__ import annotations

import numpy as np

from .numeric import chebyshev_pairs, components, linear_sum_assignment

_NS_PER_S = 1e9


def _candidates(t_start, t_end, can_succeed, can_precede, max_gap_ns):
    """All (a, b) with t_end[a] in [t_start[b] - max_gap, t_start[b]): sorted end times + searchsorted."""
    pred = np.flatnonzero(can_precede)
    pred = pred[np.argsort(t_end[pred], kind="stable")]
    ends = t_end[pred]
    succ = np.flatnonzero(can_succeed)
    lo = np.searchsorted(ends, t_start[succ] - max_gap_ns, side="left")
    hi = np.searchsorted(ends, t_start[succ], side="left")
    count = hi - lo
    b = np.repeat(succ, count)
    within = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    a = pred[np.repeat(lo, count) + within]
    return a, b


def _far_candidates(a, b, t_start, t_end, end, can_succeed, can_precede, tau_move, params):
    """(a, b) plus the moving candidates beyond tau_move of the fast ends whose reach by
    ``travel_std_frac`` is longer (a second time window over those ends only)."""
    if params.travel_std_frac <= 0 or not can_precede.any():
        return a, b
    v2 = np.where(can_precede, end[:, 2] ** 2 + end[:, 3] ** 2, 0.0)
    noise = 1.0 + (v2 / params.q_speed_ref_mps ** 2 if params.q_speed_ref_mps > 0 else 0.0)
    # where q (1 + (v / v_ref)^2) tau^3 / 3 reaches (f v tau)^2: the process noise alone
    reach = np.minimum(3.0 * params.travel_std_frac ** 2 * v2 / (params.q_m2ps3 * noise), params.max_gap_s)
    far = can_precede & (reach > tau_move)
    if not far.any():
        return a, b
    fa, fb = _candidates(t_start, t_end, can_succeed, far, int(round(float(reach[far].max()) * _NS_PER_S)))
    beyond = (t_start[fb] - t_end[fa]) > int(round(tau_move * _NS_PER_S))  # the first window has the rest
    return np.r_[a, fa[beyond]], np.r_[b, fb[beyond]]


def _still_candidates(t_start, t_end, start, end_xy, ends, starts, reach_m, max_gap_ns):
    """(a, b) of standing ends a and standing starts b with b starting 0..max_gap after a ends and
    within reach_m in x and y: the pairs within a Chebyshev box in (x, y, t), from a grid of
    box-sized cells (each end against the starts of its 27 neighbouring cells)."""
    if not ends.size or not starts.size:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    half = 0.5 * max_gap_ns / _NS_PER_S
    t_ref = int(min(t_end[ends].min(), t_start[starts].min()))

    def points(xy, t, shift):  # box half-widths reach_m in space and half the gap window in time
        return np.column_stack((xy[:, 0] / reach_m, xy[:, 1] / reach_m, ((t - t_ref) / _NS_PER_S + shift) / half))

    pa = points(end_xy[ends], t_end[ends], half)
    pb = points(start[starts], t_start[starts], 0.0)
    i, j = chebyshev_pairs(pa, pb)
    a, b = ends[i], starts[j]
    ok = (t_end[a] < t_start[b]) & (t_start[b] - t_end[a] <= max_gap_ns)
    return a[ok], b[ok]


def _assign(a: np.ndarray, b: np.ndarray, d2: np.ndarray, gate: float, n: int) -> np.ndarray:
    """Indices of the gated pairs (a, b) that link one-to-one: exact per connected component."""
    if a.size == 0:
        return np.zeros(0, dtype=np.intp)
    comp = components(a, b + n, 2 * n)[a]  # ends 0..n-1, starts n..2n-1
    single = np.bincount(comp)[comp] == 1  # no conflict: the pair is the assignment
    chosen = [np.flatnonzero(single)]
    multi = np.flatnonzero(~single)
    if multi.size:
        lsap = linear_sum_assignment()
        multi = multi[np.argsort(comp[multi], kind="stable")]
        for group in np.split(multi, np.flatnonzero(np.diff(comp[multi])) + 1):
            rows, ri = np.unique(a[group], return_inverse=True)
            cols, ci = np.unique(b[group], return_inverse=True)
            m, s = rows.size, cols.size
            # [[pairs, a unlinked], [b unlinked, 0]]: leaving a fragment unlinked costs gate / 2 per side
            cost = np.full((m + s, s + m), np.inf)
            cost[ri, ci] = d2[group]
            cost[np.arange(m), s + np.arange(m)] = gate / 2.0
            cost[m + np.arange(s), np.arange(s)] = gate / 2.0
            cost[m:, s:] = 0.0
            edge = np.full((m, s), -1)
            edge[ri, ci] = group
            r, c = lsap(cost)
            linked = (r < m) & (c < s)
            chosen.append(edge[r[linked], c[linked]])
    return np.concatenate(chosen)



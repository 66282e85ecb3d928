"""Candidate pairs for fragment linking (iu_tracks.link), from an index, never from all pairs:
a time window for moving links (a longer one for the fast ends that may bridge more), a grid
over (x, y, t) of the standing ends for still ones; and the one-to-one assignment of the gated pairs."""

from __future__ import annotations

import numpy as np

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
    i, j = _box_pairs(pa, pb)
    a, b = ends[i], starts[j]
    ok = (t_end[a] < t_start[b]) & (t_start[b] - t_end[a] <= max_gap_ns)
    return a[ok], b[ok]


def _box_pairs(pa: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (i, j) with max |pa[i] - pb[j]| <= 1 over the 3 coordinates (what a k-d tree's
    Chebyshev query of radius 1 finds), in no particular order. Cells a little over 1 wide: a
    pair within 1 lies in neighbouring cells whatever the rounding of the coordinates."""
    fa, fb = np.flatnonzero(np.isfinite(pa).all(axis=1)), np.flatnonzero(np.isfinite(pb).all(axis=1))
    if fa.size < pa.shape[0] or fb.size < pb.shape[0]:  # a NaN is near nothing
        if not fa.size or not fb.size:
            return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
        i, j = _box_pairs(pa[fa], pb[fb])
        return fa[i], fb[j]
    lo = np.minimum(pa.min(axis=0), pb.min(axis=0))
    extent = np.maximum(pa.max(axis=0), pb.max(axis=0)) - lo
    # cells over 1 wide; wider (an exact test follows) where so many would overflow the keys
    cell = 1.0 + 1e-6
    while float(np.prod(np.floor(extent / cell) + 3.0)) >= 2.0 ** 62:
        cell *= 2.0
    ca = np.floor((pa - lo) / cell).astype(np.int64) + 1  # >= 1: the neighbour cell -1 stays >= 0
    cb = np.floor((pb - lo) / cell).astype(np.int64) + 1
    span = np.maximum(ca.max(axis=0), cb.max(axis=0)) + 2
    key_b = (cb[:, 0] * span[1] + cb[:, 1]) * span[2] + cb[:, 2]
    order = np.argsort(key_b, kind="stable")
    sorted_b = key_b[order]
    ii, jj = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            # the three time-neighbouring cells of (x + dx, y + dy) are consecutive keys
            k0 = ((ca[:, 0] + dx) * span[1] + ca[:, 1] + dy) * span[2] + ca[:, 2] - 1
            first = np.searchsorted(sorted_b, k0, side="left")
            count = np.searchsorted(sorted_b, k0 + 2, side="right") - first
            i = np.repeat(np.arange(pa.shape[0]), count)
            within = np.arange(i.size) - np.repeat(np.cumsum(count) - count, count)
            ii.append(i)
            jj.append(order[np.repeat(first, count) + within])
    i, j = np.concatenate(ii), np.concatenate(jj)
    near = (np.abs(pa[i] - pb[j]) <= 1.0).all(axis=1)
    return i[near], j[near]


def _assign(a: np.ndarray, b: np.ndarray, d2: np.ndarray, gate: float, n: int) -> np.ndarray:
    """Indices of the gated pairs (a, b) that link one-to-one: exact per connected component."""
    if a.size == 0:
        return np.zeros(0, dtype=np.intp)
    comp = _components(a, b, n)
    single = np.bincount(comp)[comp] == 1  # no conflict: the pair is the assignment
    chosen = [np.flatnonzero(single)]
    multi = np.flatnonzero(~single)
    if multi.size:
        linear_sum_assignment = _lsap()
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
            r, c = linear_sum_assignment(cost)
            linked = (r < m) & (c < s)
            chosen.append(edge[r[linked], c[linked]])
    return np.concatenate(chosen)


def _components(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """Per pair, a label of its connected component in the bipartite graph of the pairs (ends
    0..n-1, starts n..2n-1): the smallest node of the component, by label propagation along the
    edges and pointer jumping (a few rounds: the components are chains and small stars)."""
    u, v = a.astype(np.intp), b.astype(np.intp) + n
    label = np.arange(2 * n)
    while True:
        low = np.minimum(label[u], label[v])
        new = label.copy()
        np.minimum.at(new, u, low)
        np.minimum.at(new, v, low)
        new = new[new]  # a label is a node of the component: jump to its label
        if np.array_equal(new, label):
            return label[u]
        label = new


def _lsap():
    """scipy.optimize.linear_sum_assignment, without importing scipy.optimize where that can be
    avoided: the package's import (sparse, linalg, special, ...) costs about 0.6 s, the function
    is the compiled module scipy.optimize._lsap, loaded alone in 1 ms (it needs only numpy).
    Any other layout of scipy: the ordinary import."""
    import sys

    done = sys.modules.get("scipy.optimize._lsap")
    if done is None and "scipy.optimize" not in sys.modules:
        try:
            import importlib.machinery
            import importlib.util
            import os

            import scipy

            folder = os.path.join(os.path.dirname(scipy.__file__), "optimize")
            for suffix in importlib.machinery.EXTENSION_SUFFIXES:
                path = os.path.join(folder, "_lsap" + suffix)
                if os.path.isfile(path):
                    spec = importlib.util.spec_from_file_location("scipy.optimize._lsap", path)
                    mod = importlib.util.module_from_spec(spec)
                    spec.loader.exec_module(mod)
                    # registered: a later `import scipy.optimize` takes this module, not a second copy
                    done = sys.modules.setdefault("scipy.optimize._lsap", mod)
                    break
        except Exception:  # noqa: BLE001 (any failure: the ordinary import below)
            done = None
    fn = getattr(done, "linear_sum_assignment", None)
    if fn is None:
        from scipy.optimize import linear_sum_assignment as fn
    return fn

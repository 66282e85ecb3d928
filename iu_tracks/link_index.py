"""Candidate pairs for fragment linking (iu_tracks.link), from an index, never from all pairs:
a time window for moving links, a k-d tree over (x, y, t) of the standing ends for still ones."""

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


def _still_candidates(t_start, t_end, start, end_xy, ends, starts, reach_m, max_gap_ns):
    """(a, b) of standing ends a and standing starts b with b starting 0..max_gap after a ends and
    within reach_m in x and y: a k-d tree over (x, y, t) queried with a Chebyshev box."""
    from scipy.spatial import cKDTree

    if not ends.size or not starts.size:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    half = 0.5 * max_gap_ns / _NS_PER_S
    t_ref = int(min(t_end[ends].min(), t_start[starts].min()))

    def points(xy, t, shift):  # box half-widths reach_m in space and half the gap window in time
        return np.column_stack((xy[:, 0] / reach_m, xy[:, 1] / reach_m, ((t - t_ref) / _NS_PER_S + shift) / half))

    tree_a = cKDTree(points(end_xy[ends], t_end[ends], half))
    tree_b = cKDTree(points(start[starts], t_start[starts], 0.0))
    pairs = tree_a.sparse_distance_matrix(tree_b, 1.0, p=np.inf, output_type="ndarray")
    a, b = ends[pairs["i"]], starts[pairs["j"]]
    ok = (t_end[a] < t_start[b]) & (t_start[b] - t_end[a] <= max_gap_ns)
    return a[ok], b[ok]

"""Columnar building blocks of the event engine: groups, time windows, hysteresis, runs.

Everything works on flat arrays sorted by group (track, segment, pair) and time; no loop runs
over samples. Indices are int64, times int64 nanoseconds, positions float64 metres.
"""

from __future__ import annotations

import numpy as np

NS = 1_000_000_000
_SEG_SHIFT = 40  # search keys: segment << 40 | position within the segment


def group_starts(codes: np.ndarray) -> np.ndarray:
    """Boolean mask of the first element of each run of equal `codes` (codes sorted by group)."""
    m = np.empty(len(codes), dtype=bool)
    if len(codes):
        m[0] = True
        np.not_equal(codes[1:], codes[:-1], out=m[1:])
    return m


def group_ids(starts_mask: np.ndarray) -> np.ndarray:
    """0-based group number of each element, from a group-start mask."""
    return np.cumsum(starts_mask, dtype=np.int64) - 1


def cumsum0(v: np.ndarray) -> np.ndarray:
    """Cumulative sum with a leading 0, so sum(v[a:b+1]) = c[b+1] - c[a]."""
    c = np.empty(len(v) + 1, dtype=np.float64)
    c[0] = 0.0
    np.cumsum(v, out=c[1:])
    return c


def hysteresis(on: np.ndarray, off: np.ndarray, group_start: np.ndarray) -> np.ndarray:
    """State per element: True from an `on` element until the next `off` one, within each group.

    Elements that are neither hold the previous state; a group begins off unless its first
    element is `on` (an undecided start is off). `on` wins where both hold.
    """
    n = len(on)
    # the state is `on` at the last decided element: on, off, or a group's first (read as off)
    idx = np.arange(n, dtype=np.int32 if n < 2**31 else np.int64)
    idx *= on | off | group_start
    np.maximum.accumulate(idx, out=idx)
    return on[idx]


def runs(mask: np.ndarray, group_start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and last index (inclusive) of each maximal run of True within each group."""
    n = len(mask)
    if n == 0:
        e = np.zeros(0, np.int64)
        return e, e
    prev = np.empty(n, bool)
    prev[0] = False
    prev[1:] = mask[:-1]
    prev &= ~group_start
    nxt = np.empty(n, bool)
    nxt[-1] = False
    nxt[:-1] = mask[1:] & ~group_start[1:]
    starts = np.flatnonzero(mask & ~prev)
    ends = np.flatnonzero(mask & ~nxt)
    return starts, ends


def merge_runs(starts, ends, t_ns, group, gap_ns, t_end_ns=None) -> tuple[np.ndarray, np.ndarray]:
    """Join consecutive runs of one group whose gap (end to next start) is at most `gap_ns`.

    `t_ns` are the elements' start times, `t_end_ns` (default: the same) their end times.
    """
    if len(starts) < 2:
        return starts, ends
    te = t_ns if t_end_ns is None else t_end_ns
    g = np.asarray(gap_ns)
    gap = t_ns[starts[1:]] - te[ends[:-1]]
    limit = g if g.ndim == 0 else g[starts[1:]]
    join = (group[starts[1:]] == group[ends[:-1]]) & (gap <= limit)
    keep = np.concatenate(([True], ~join))
    new_starts = starts[keep]
    last = np.concatenate((np.flatnonzero(keep)[1:] - 1, [len(starts) - 1]))
    return new_starts, ends[last]


def expand_ranges(starts: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(owner, index): for each i, indices starts[i] .. starts[i] + counts[i] - 1, and i itself."""
    counts = np.asarray(counts, np.int64)
    total = int(counts.sum())
    owner = np.repeat(np.arange(len(counts)), counts)
    if total == 0:
        return owner, np.zeros(0, np.int64)
    offs = np.cumsum(counts) - counts
    idx = np.arange(total, dtype=np.int64) - np.repeat(offs, counts) + np.repeat(np.asarray(starts, np.int64), counts)
    return owner, idx


def last_true_before(mask: np.ndarray) -> np.ndarray:
    """For each i, the largest j <= i with mask[j] (or -1)."""
    idx = np.where(mask, np.arange(len(mask)), -1)
    return np.maximum.accumulate(idx) if len(idx) else idx


def first_true_after(mask: np.ndarray) -> np.ndarray:
    """For each i, the smallest j >= i with mask[j] (or len(mask))."""
    n = len(mask)
    idx = np.where(mask, np.arange(n), n)
    return np.minimum.accumulate(idx[::-1])[::-1] if n else idx


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-180, 180]."""
    return 180.0 - np.mod(180.0 - a, 360.0)


def bin_window_bounds(seg_start: np.ndarray, kbin: np.ndarray, w) -> tuple[np.ndarray, np.ndarray]:
    """For each bin, the first and last index of its segment with |kbin - kbin[i]| <= w (inclusive).

    `kbin` (int64, increasing within a segment) are epoch bin numbers. Where a segment's bins are
    contiguous the answer is i -+ w clipped to the segment: checked in a few vectorised passes,
    with a binary search only for the bins where it fails (a bin missing nearby).
    """
    n = len(kbin)
    if n == 0:
        e = np.zeros(0, np.int64)
        return e, e
    seg = group_ids(seg_start)
    sf = np.flatnonzero(seg_start)
    sl = np.r_[sf[1:] - 1, n - 1]
    i = np.arange(n)
    w = np.asarray(w, np.int64)
    lo = np.maximum(i - w, sf[seg])
    hi = np.minimum(i + w, sl[seg])
    # valid iff lo's bin is in the window and the one before it (in the segment) is not
    kl = kbin[lo]
    ok_lo = (kl >= kbin - w) & ((lo == sf[seg]) | (kbin[np.maximum(lo - 1, 0)] < kbin - w))
    kh = kbin[hi]
    ok_hi = (kh <= kbin + w) & ((hi == sl[seg]) | (kbin[np.minimum(hi + 1, n - 1)] > kbin + w))
    bad = ~(ok_lo & ok_hi)
    if bad.any():
        key = (seg << _SEG_SHIFT) + (kbin - kbin[sf][seg])
        j = np.flatnonzero(bad)
        wj = w if w.ndim == 0 else w[j]
        lo[j] = np.searchsorted(key, key[j] - wj, side="left")
        hi[j] = np.searchsorted(key, key[j] + wj, side="right") - 1
    return lo, hi

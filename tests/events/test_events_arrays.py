"""The engine's columnar building blocks against plain reference implementations."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from iu_tracks.events import arrays as A
from iu_tracks.events import pairs

bools = st.lists(st.tuples(st.booleans(), st.booleans(), st.booleans()), min_size=1, max_size=60)


def ref_hysteresis(on, off, gs):
    out, state = [], False
    for o, f, g in zip(on, off, gs):
        if g:
            state = False
        if o:
            state = True
        elif f:
            state = False
        out.append(state)
    return out


@settings(max_examples=200, deadline=None)
@given(bools)
def test_hysteresis_matches_reference(rows):
    on, off, gs = (np.array(c, bool) for c in zip(*rows))
    gs[0] = True
    assert A.hysteresis(on, off, gs).tolist() == ref_hysteresis(on, off, gs)


@settings(max_examples=200, deadline=None)
@given(bools)
def test_runs_match_reference(rows):
    mask, _, gs = (np.array(c, bool) for c in zip(*rows))
    gs[0] = True
    s, e = A.runs(mask, gs)
    ref, start = [], None
    for i, (m, g) in enumerate(zip(mask, gs)):
        if start is not None and (g or not m):
            ref.append((start, i - 1))
            start = None
        if m and start is None:
            start = i
    if start is not None:
        ref.append((start, len(mask) - 1))
    assert list(zip(s.tolist(), e.tolist())) == ref


def test_merge_runs():
    t = np.arange(20) * 1_000_000_000
    grp = np.r_[np.zeros(10, int), np.ones(10, int)]
    s, e = np.array([0, 4, 9, 11]), np.array([2, 6, 9, 12])
    ms, me = A.merge_runs(s, e, t, grp, 2_000_000_000)
    # 0-2 and 4-6 are 2 s apart: joined; 6 -> 9 is 3 s: not; 9 (group 0) and 11 (group 1): never
    assert ms.tolist() == [0, 9, 11] and me.tolist() == [6, 9, 12]


points = st.lists(st.tuples(st.integers(0, 6), st.floats(-20, 20), st.floats(-20, 20)), min_size=0, max_size=60)


@settings(max_examples=150, deadline=None)
@given(points, st.floats(0.3, 8))
def test_same_tick_pairs_equal_all_pairs(pts, cell):
    """The grid index finds exactly the pairs an all-pairs search finds."""
    k = np.array([p[0] for p in pts], np.int64)
    x = np.array([p[1] for p in pts], float)
    y = np.array([p[2] for p in pts], float)
    i, j = pairs.same_tick_pairs(k, x, y, cell)
    got = sorted(tuple(sorted(p)) for p in zip(i.tolist(), j.tolist()))
    ref = sorted((a, b) for a, b in itertools.combinations(range(len(pts)), 2)
                 if k[a] == k[b] and np.hypot(x[a] - x[b], y[a] - y[b]) <= cell)
    assert got == ref


@settings(max_examples=150, deadline=None)
@given(points, st.floats(0.3, 8), st.integers(0, 4))
def test_lagged_pairs_equal_all_pairs(pts, cell, lag):
    k = np.array([p[0] for p in pts], np.int64)
    x = np.array([p[1] for p in pts], float)
    y = np.array([p[2] for p in pts], float)
    every = np.ones(len(pts), bool)
    f, l_ = pairs.lagged_pairs(k, x, y, cell, lag, every, every)
    got = sorted(zip(f.tolist(), l_.tolist()))
    ref = sorted((a, b) for a in range(len(pts)) for b in range(len(pts))
                 if 0 <= k[a] - k[b] <= lag and np.hypot(x[a] - x[b], y[a] - y[b]) <= cell)
    assert got == ref


@settings(max_examples=150, deadline=None)
@given(points, st.floats(0.3, 8), st.integers(0, 4), st.lists(st.integers(0, 3), min_size=60, max_size=60))
def test_lagged_pairs_apart_keeps_the_rest_in_order(pts, cell, lag, groups):
    """`apart` drops the pairs of one group and nothing else, and the pairs kept keep their order
    (FOLLOW takes the first of equal distances)."""
    k = np.array([p[0] for p in pts], np.int64)
    x = np.array([p[1] for p in pts], float)
    y = np.array([p[2] for p in pts], float)
    grp = np.array(groups[:len(pts)], np.int64)
    every = np.ones(len(pts), bool)
    f, l_ = pairs.lagged_pairs(k, x, y, cell, lag, every, every)
    fa, la = pairs.lagged_pairs(k, x, y, cell, lag, every, every, apart=grp)
    other = grp[f] != grp[l_]
    assert fa.tolist() == f[other].tolist() and la.tolist() == l_[other].tolist()


def test_lagged_pairs_ticks_beyond_int32():
    """Ticks spanning more than 2**31 (the lag test's int64 path) pair as nearby ones do (buckets of
    2**31 or more, ~34 years of 0.5 s ticks at lag 0, do not fit the join's key)."""
    k = np.array([0, 3 * 2**30, 3 * 2**30 + 1, 3 * 2**30 + 3], np.int64)
    x, y = np.zeros(4), np.zeros(4)
    every = np.ones(4, bool)
    f, l_ = pairs.lagged_pairs(k, x, y, 1.0, 1, every, every)
    assert sorted(zip(f.tolist(), l_.tolist())) == [(0, 0), (1, 1), (2, 1), (2, 2), (3, 3)]


def test_cells_wrap_without_losing_pairs():
    """Coordinates beyond 2**16 cells wrap in the key; the distance test keeps the result exact."""
    x = np.array([0.0, 1.0, 65536.0 * 2, 65536.0 * 2 + 0.5])
    y = np.zeros(4)
    k = np.zeros(4, np.int64)
    i, j = pairs.same_tick_pairs(k, x, y, 2.0)
    assert sorted(tuple(sorted(p)) for p in zip(i.tolist(), j.tolist())) == [(0, 1), (2, 3)]


def test_expand_ranges():
    owner, idx = A.expand_ranges(np.array([5, 0, 9]), np.array([2, 0, 3]))
    assert owner.tolist() == [0, 0, 2, 2, 2] and idx.tolist() == [5, 6, 9, 10, 11]


def test_motion_known_answer():
    """Noise-free constant velocity: the estimated speed and heading are exact inside a track."""
    import pandas as pd

    from iu_tracks.events.engine import prepare
    from iu_tracks.events.rules import load_rules

    t = 1_767_225_600 * 10**9 + np.arange(300) * 40_000_000  # 25 Hz, 12 s
    vx, vy = 3.0, -4.0  # 5 m/s, heading 143.13 deg
    obs = pd.DataFrame({"track_id": "c:1", "t_ns": t, "x_m": 10 + vx * (t - t[0]) / 1e9, "y_m": vy * (t - t[0]) / 1e9})
    tracks = pd.DataFrame({"track_id": ["c:1"], "sensor": "c", "class": "vehicle", "t_start_ns": [t[0]], "t_end_ns": [t[-1]]})
    b = prepare(obs, tracks, load_rules())
    m = b.motion
    inner = ~m["edge"]
    assert inner.sum() > 10
    assert np.allclose(m["speed"][inner], 5.0, atol=1e-9)
    assert np.allclose(m["heading"][inner], np.degrees(np.arctan2(3, -4)) % 360, atol=1e-9)
    assert b.n == 24 and b.w.sum() == 300  # 0.5 s bins of 12 or 13 samples
    assert np.allclose(m["xm"], 10 + vx * (b.t - t[0]) / 1e9, atol=1e-6)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.integers(1, 4), min_size=1, max_size=60), st.integers(0, 6), st.integers(1, 5))
def test_bin_window_bounds_brute_force(steps, w, nseg):
    kbin = np.cumsum(np.array(steps, np.int64))
    gs = np.zeros(len(kbin), bool)
    gs[:: max(1, len(kbin) // nseg)] = True
    gs[0] = True
    lo, hi = A.bin_window_bounds(gs, kbin, w)
    seg = A.group_ids(gs)
    for i in range(len(kbin)):
        inside = [j for j in range(len(kbin)) if seg[j] == seg[i] and abs(kbin[j] - kbin[i]) <= w]
        assert lo[i] == min(inside) and hi[i] == max(inside)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)), max_size=40), st.floats(0.0, 1e3))
def test_within_is_the_hypot_test(d, r):
    dx = np.array([p[0] for p in d] + [3.0, -3.0, 1e200, 0.1 + 0.2], float)
    dy = np.array([p[1] for p in d] + [4.0, 4.0, 1e200, 0.0], float)
    for rr in (r, 5.0, 0.3, np.nextafter(5.0, 0.0)):
        assert pairs._within(dx, dy, rr).tolist() == (np.hypot(dx, dy) <= rr).tolist()

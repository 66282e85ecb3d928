"""The engine walks its arrays in pieces of parallel.CHUNK (cut at track / segment starts): the
same events, in the same order, and bit-identical motion, however it is cut; errors still named.
FOLLOW beside MEET and ALONGSIDE on two threads: the same events as on one. (A run's partitions
in time are compared in test_events_runner.py.)"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

import evscenes as S
from iu_tracks.errors import InputError
from iu_tracks import parallel
from iu_tracks.events import site
from iu_tracks.events.engine import extract, prepare, split_at
from iu_tracks.events.rules import load_rules

RULES = load_rules()


def same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert a["attrs"].tolist() == b["attrs"].tolist()


def scene_obs(kind: str):
    rng = np.random.default_rng(3)
    if kind == "planted":  # every event type, vehicles with overridden parameters, fragments
        sc = S.planted_scene(n_each=4, seed=0)
        obs, tracks = sc.observations(rng, noise_m=0.3, dropout=0.1, fragment_p=0.3)
    elif kind == "gaps":  # dropout and gaps: segments, thin windows, turn rates filled across gaps
        sc = S.long_scene(duration_s=900.0, seed=1)
        obs, tracks = sc.observations(rng, noise_m=0.3, dropout=0.3)
    else:  # one track only: nothing to cut
        sc = S.Scene()
        S.walker_turn(sc, 1, 0, 0, 0)
        obs, tracks = sc.observations(rng, noise_m=0.3, dropout=0.1)
    return sc, obs, tracks


@pytest.mark.parametrize("kind", ["planted", "gaps", "one track"])
def test_work_cut_in_many_pieces_gives_the_same_events(monkeypatch, kind):
    """Large inputs are cut into pieces of parallel.CHUNK elements (at track / segment starts): with
    tiny pieces, the same events as uncut."""
    sc, obs, tracks = scene_obs(kind)
    monkeypatch.setattr(parallel, "CHUNK", 1 << 40)
    whole = extract(obs, tracks, sc.objects_frame(), RULES)
    assert len(whole) > 0
    monkeypatch.setattr(parallel, "CHUNK", 97)
    b = prepare(obs, tracks, RULES)
    cuts = split_at(np.flatnonzero(b.motion["seg_start"]), b.n, parallel.n_parts(1, b.n))
    # the scenes with several tracks are really cut (else this test would test nothing)
    assert len(cuts) == 1 if kind == "one track" else len(cuts) > 20
    same(whole, extract(obs, tracks, sc.objects_frame(), RULES))


@pytest.mark.parametrize("kind", ["planted", "gaps"])
def test_follow_on_the_helper_thread_gives_the_same_events(monkeypatch, kind):
    """pairs.extract runs FOLLOW on the helper thread beside MEET and ALONGSIDE where a core is
    free: every event (and its order, and its attributes) as with the three one after the other."""
    from iu_tracks.events import pairs

    sc, obs, tracks = scene_obs(kind)
    monkeypatch.setattr(pairs, "core_to_spare", lambda: False)
    serial = extract(obs, tracks, sc.objects_frame(), RULES)
    assert {"MEET", "FOLLOW"} <= set(serial["type"])
    monkeypatch.setattr(pairs, "core_to_spare", lambda: True)
    for _ in range(3):
        same(serial, extract(obs, tracks, sc.objects_frame(), RULES))


def test_the_motion_of_many_pieces_is_bit_identical(monkeypatch):
    _, obs, tracks = scene_obs("gaps")
    monkeypatch.setattr(parallel, "CHUNK", 1 << 40)
    m1 = prepare(obs, tracks, RULES).motion
    m1.compute(["omega", "accel"])
    monkeypatch.setattr(parallel, "CHUNK", 97)
    m2 = prepare(obs, tracks, RULES).motion
    m2.compute(["omega", "accel"])
    assert set(m1) == set(m2)
    for k in m1:
        np.testing.assert_array_equal(m1[k], m2[k], err_msg=k)
    assert np.isnan(m1["omega"]).any() and np.isfinite(m1["omega"]).any()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(1, 50), min_size=1, max_size=30))
def test_split_at_cuts_at_group_starts(sizes):
    starts = np.cumsum([0] + sizes[:-1])
    n = int(sum(sizes))
    parts = split_at(starts, n, 2)
    assert parts[0][0] == 0 and parts[-1][1] == n
    assert all(a1 == b0 for (_, a1), (b0, _) in zip(parts, parts[1:]))
    assert all(i0 in set(starts.tolist()) for i0, _ in parts)
    assert len(parts) == (2 if len(sizes) > 1 else 1)
    assert split_at(starts, n, 1) == [(0, n)]
    four = split_at(starts, n, 4)
    assert [p for p in four if p[0] >= p[1]] == [] and four[0][0] == 0 and four[-1][1] == n
    assert all(a1 == b0 for (_, a1), (b0, _) in zip(four, four[1:]))
    assert {i0 for i0, _ in four} <= set(starts.tolist())
    assert (2 if len(sizes) > 1 else 1) <= len(four) <= min(4, len(sizes))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["box", "ring", "multi", "line"]))
def test_contains_with_bounds_is_contains_xy(seed, shape):
    rng = np.random.default_rng(seed)
    if shape == "box":
        g = shapely.box(0, 0, 10, 5)
    elif shape == "ring":  # a hole, and a buffered outline with curved corners
        g = shapely.box(0, 0, 10, 10).difference(shapely.box(3, 3, 6, 6)).buffer(1.5, quad_segs=4)
    elif shape == "multi":
        g = shapely.MultiPolygon([shapely.box(0, 0, 2, 2), shapely.box(5, 5, 9, 7)])
    else:
        g = shapely.LineString([(0, 0), (10, 10)])
    shapely.prepare(g)
    x = np.r_[rng.uniform(-5, 15, 400), [0.0, 10.0, 2.0, 5.0]]  # with points on edges and vertices
    y = np.r_[rng.uniform(-5, 15, 400), [0.0, 5.0, 2.0, 5.0]]
    np.testing.assert_array_equal(site._contains(g, x, y), shapely.contains_xy(g, x, y))


def test_errors_in_a_later_piece_are_found(monkeypatch):
    monkeypatch.setattr(parallel, "CHUNK", 97)
    sc = S.Scene()
    for k in range(4):
        S.walker_stop(sc, k + 1, 50.0 * k, 0, 0)
    obs, tracks = sc.observations(np.random.default_rng(0))
    last = len(obs) - 3  # a row of the last track: the second part
    bad = obs.copy()
    bad.loc[last, "y_m"] = np.inf
    with pytest.raises(InputError, match=f"row {last} "):
        extract(bad, tracks, None, RULES)
    back = obs.copy()
    back.loc[last, "t_ns"] = back.loc[last - 5, "t_ns"]
    with pytest.raises(InputError, match=f"goes back in time at row {last}"):
        extract(back, tracks, None, RULES)
    huge = obs.copy()
    huge[["x_m", "y_m"]] = 1e308
    with pytest.raises(InputError, match="too large"):
        extract(huge, tracks, None, RULES)

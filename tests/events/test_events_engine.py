"""The event engine on generated scenes: planted events found, look-alikes not, inputs checked."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import shapely

import evscenes as S
from iu_tracks.errors import InputError
from iu_tracks.events.engine import EVENT_COLUMNS, extract
from iu_tracks.events.evaluate import evaluate
from iu_tracks.events.rules import load_rules, rules_from_dict

RULES = load_rules()
ALL_TYPES = ["START", "END", "STOP", "TURN", "SPEED_CHANGE", "ENTER", "EXIT", "DWELL", "APPROACH", "DEPART",
             "MEET", "FOLLOW"]


def run(sc, seed=0, **kw):
    obs, tracks = sc.observations(np.random.default_rng(seed), **kw)
    return extract(obs, tracks, sc.objects_frame(), RULES), obs, tracks


@pytest.fixture(scope="module")
def planted():
    sc = S.planted_scene(n_each=6, seed=0)
    ev, obs, tracks = run(sc, seed=1, noise_m=0.3, dropout=0.1, fragment_p=0.3)
    sc.truth_frame = sc.truth()
    return sc, ev, obs, tracks


@pytest.mark.parametrize("typ", ALL_TYPES)
def test_planted_events_found_per_type(planted, typ):
    """Noise 0.3 m, 10 % dropout, fragments linked: precision and recall >= 0.95 at IoU 0.5 (points: 2 s)."""
    sc, ev, _, _ = planted
    truth = sc.truth_frame
    assert (truth["type"] == typ).sum() >= 6, "the scene plants too few events of this type to measure"
    m = evaluate(ev, truth, iou=0.5, point_tol_s=2.0, types=[typ]).metrics(typ)
    assert m["precision"] >= 0.95 and m["recall"] >= 0.95, m


def test_output_contract(planted):
    _, ev, _, _ = planted
    assert list(ev.columns) == EVENT_COLUMNS
    assert ev["t_start_ns"].dtype == np.int64 and (ev["t_end_ns"] >= ev["t_start_ns"]).all()
    assert ev["score"].between(0, 1).all()
    for r in ev.itertuples():
        assert r.members == ([r.track_a] if r.track_b is None else [r.track_a, r.track_b])
        assert isinstance(r.attrs, dict)
    stop = ev[ev["type"] == "STOP"].iloc[0]
    assert {"x_m", "y_m", "duration_s"} <= set(stop["attrs"])
    assert {"lag_mean_s", "gap_mean_m"} <= set(ev[ev["type"] == "FOLLOW"].iloc[0]["attrs"])
    assert {"d_min_m", "x_m", "y_m"} <= set(ev[ev["type"] == "MEET"].iloc[0]["attrs"])
    enter = ev[ev["type"] == "ENTER"].iloc[0]
    assert enter["attrs"]["object"] == enter["object"]


def test_follow_attributes_measure_the_column(planted):
    """Vehicles 2.5 s apart at 10 m/s: mean lag ~2.5 s, mean gap ~25 m (straight-line, shorter on the bend)."""
    sc, ev, _, _ = planted
    fol = ev[(ev["type"] == "FOLLOW")]
    veh = fol[fol["track_a"].map(lambda t: any(m.track_id == t and m.cls == "vehicle" for m in sc.movers))]
    lags = np.array([a["lag_mean_s"] for a in veh["attrs"]])
    gaps = np.array([a["gap_mean_m"] for a in veh["attrs"] if a["gap_mean_m"] is not None])
    assert len(lags) >= 6
    assert np.all(np.abs(lags - 2.5) < 0.3), lags
    assert np.all((gaps > 20) & (gaps < 26)), gaps


def test_stop_position_and_duration(planted):
    sc, ev, _, _ = planted
    stops = ev[ev["type"] == "STOP"]
    for m in sc.movers:
        for typ, t0, t1 in m.truth:
            if typ != "STOP" or m.cls != "person":
                continue
            mine = stops[(stops["track_a"] == m.track_id) & (stops["t_start_ns"] < t1) & (stops["t_end_ns"] > t0)]
            assert len(mine) == 1, (m.track_id, len(mine))  # one stop, not split by noise
            a = mine.iloc[0]["attrs"]
            i = np.searchsorted(m.t, (t0 + t1) // 2)
            assert np.hypot(a["x_m"] - m.x[i], a["y_m"] - m.y[i]) < 0.5
            assert abs(a["duration_s"] - (t1 - t0) / S.NS) < 2.0


def test_column_of_n_gives_n_minus_1_follows():
    sc = S.Scene()
    S.column(sc, 1, 0, 0, 0, n=5, headway_s=2.0)
    ev, _, _ = run(sc, noise_m=0.3, dropout=0.1)
    fol = ev[ev["type"] == "FOLLOW"]
    pairs = sorted(zip(fol["track_a"], fol["track_b"]))
    assert pairs == [("cam:2", "cam:1"), ("cam:3", "cam:2"), ("cam:4", "cam:3"), ("cam:5", "cam:4")]


def test_opposite_lanes_are_not_follow():
    sc = S.Scene()
    S.passing_cars(sc, 1, 0, 0, 0)
    ev, _, _ = run(sc)
    assert not (ev["type"] == "FOLLOW").any()


def test_same_path_opposite_direction_is_not_follow():
    """Even on the very same line, driving against each other is not following."""
    sc = S.Scene()
    S.passing_cars(sc, 1, 0, 0, 0, lane_m=0.0)
    ev, _, _ = run(sc)
    assert not (ev["type"] == "FOLLOW").any()


def test_side_by_side_walkers_are_not_follow():
    sc = S.Scene()
    S.side_by_side(sc, 1, 0, 0, 0)
    ev, _, _ = run(sc)
    assert not ev["type"].isin(["FOLLOW", "MEET"]).any()
    # ... while the same two, one 3 s behind the other, are
    sc = S.Scene()
    S.walker_column(sc, 1, 0, 0, 0)
    ev, _, _ = run(sc)
    assert (ev["type"] == "FOLLOW").sum() == 1


def test_parked_car_20m_from_walker_is_not_meet():
    sc = S.Scene()
    S.parked_car_and_walker(sc, 1, 0, 0, 0, d_m=20.0)
    ev, _, _ = run(sc)
    assert not (ev["type"] == "MEET").any()
    assert set(ev.loc[ev["type"] == "STOP", "track_a"]) == {"cam:1", "cam:2"}  # both did stop
    # ... and 1.5 m away it is
    sc = S.Scene()
    S.parked_car_and_walker(sc, 1, 0, 0, 0, d_m=1.5)
    ev, _, _ = run(sc)
    assert (ev["type"] == "MEET").sum() == 1


@pytest.mark.parametrize("gap", [(10.0, 25.0), (10.0, 12.5)])
def test_a_gap_is_not_a_stop(gap):
    """A walker keeps walking while the tracker loses it (15 s: a new segment; 2.5 s: bridged)."""
    sc = S.Scene()
    m = sc.add(S.mover("cam:1", "person", 0, (0, 0), 90, [("cruise", 40, 1.4)], v0=1.4))
    S.with_gap(m, *gap)
    ev, _, _ = run(sc, dropout=0.0)
    assert not ev["type"].isin(["STOP", "MEET", "TURN", "SPEED_CHANGE"]).any(), ev[["type", "t_start_ns"]]


def test_a_stop_across_a_short_gap_is_one_stop():
    sc = S.Scene()
    m = sc.add(S.mover("cam:1", "person", 0, (0, 0), 90, [("cruise", 10, 1.4), ("ramp", 0, 1.5), ("hold", 20),
                                                          ("ramp", 1.4, 1.5), ("cruise", 10, 1.4)], v0=1.4))
    S.with_gap(m, 15.0, 18.0)
    ev, _, _ = run(sc)
    assert (ev["type"] == "STOP").sum() == 1


def test_edge_jitter_does_not_flicker():
    """A person standing on an area's edge for a minute, 0.3 m noise: no ENTER/EXIT pairs."""
    sc = S.Scene()
    sc.objects.append(("zone", "area", shapely.box(0, -10, 20, 10)))
    sc.add(S.mover("cam:1", "person", 0, (-10, 0), 90, [("cruise", 10 / 1.4, 1.4), ("hold", 60),
                                                        ("cruise", 15 / 1.4, 1.4)], v0=1.4))
    for seed in range(3):
        ev, _, _ = run(sc, seed=seed)
        assert (ev["type"] == "ENTER").sum() == 1 and (ev["type"] == "EXIT").sum() == 0
        assert (ev["type"] == "STOP").sum() == 1  # noise does not split the stop either


def test_overrides_by_class_apply():
    """A vehicle creeping at 0.45 m/s is stopped for the vehicle override (v_stop 0.5) but not in the base set."""
    sc = S.Scene()
    sc.add(S.mover("cam:1", "vehicle", 0, (0, 0), 90, [("cruise", 20, 0.45)], v0=0.45))
    obs, tracks = sc.observations(np.random.default_rng(0), noise_m=0.05)
    ev = extract(obs, tracks, None, RULES)
    assert (ev["type"] == "STOP").sum() == 1
    tracks2 = tracks.assign(**{"class": "person"})
    ev2 = extract(obs, tracks2, None, RULES)
    assert (ev2["type"] == "STOP").sum() == 0


def test_classes_and_enabled_limit_rules():
    sc = S.Scene()
    S.walker_stop(sc, 1, 0, 0, 0)
    obs, tracks = sc.observations(np.random.default_rng(0))
    off = rules_from_dict({"STOP": {"classes": ["vehicle"]}, "START": {"enabled": False}})
    ev = extract(obs, tracks, None, off)
    assert not ev["type"].isin(["STOP", "START"]).any() and (ev["type"] == "END").sum() == 1


def test_truncated_tracks_have_no_start_or_end():
    """Samples that do not reach the track's true extent (a window of a longer track): no START / END."""
    sc = S.Scene()
    S.walker_stop(sc, 1, 0, 0, 0)
    obs, tracks = sc.observations(np.random.default_rng(0))
    tracks = tracks.assign(t_start_ns=tracks["t_start_ns"] - 10 * S.NS, t_end_ns=tracks["t_end_ns"] + 10 * S.NS)
    ev = extract(obs, tracks, None, RULES)
    assert not ev["type"].isin(["START", "END"]).any()


@pytest.mark.parametrize("alone", ["STOP", "TURN", "SPEED_CHANGE", "FOLLOW"])
def test_a_rule_alone_gives_its_events_of_the_whole_set(planted, alone):
    """With every other type off (as the benchmarks run STOP alone), a type's events are exactly
    those of the whole rule set: the motion estimates a rule reads do not depend on which other
    rules ran (heading, turn rate and acceleration are computed on first use)."""
    import tomllib

    from iu_tracks.events.rules import default_path

    sc, ev, obs, tracks = planted
    data = tomllib.loads(default_path().read_text())  # the default set, its overrides included
    data.pop("include", None)
    for t in ALL_TYPES:
        if t != alone:
            data.setdefault(t, {})["enabled"] = False
    only = rules_from_dict(data, source="default.toml, one type")
    got = extract(obs, tracks, sc.objects_frame(), only)
    assert set(got["type"]) == {alone}
    want = ev[ev["type"] == alone].reset_index(drop=True)
    assert len(want) >= 6
    pd.testing.assert_frame_equal(got.drop(columns=["attrs", "members"]), want.drop(columns=["attrs", "members"]))
    assert list(got["attrs"]) == list(want["attrs"])


def test_pure_and_does_not_mutate(planted):
    sc, ev, obs, tracks = planted
    o, t = obs.copy(deep=True), tracks.copy(deep=True)
    ev2 = extract(obs, tracks, sc.objects_frame(), RULES)
    pd.testing.assert_frame_equal(obs, o)
    pd.testing.assert_frame_equal(tracks, t)
    pd.testing.assert_frame_equal(ev.drop(columns=["attrs", "members"]), ev2.drop(columns=["attrs", "members"]))


def test_bad_inputs_are_named():
    sc = S.Scene()
    S.walker_stop(sc, 1, 0, 0, 0)
    S.walker_stop(sc, 2, 50, 0, 0)
    obs, tracks = sc.observations(np.random.default_rng(0))
    with pytest.raises(InputError, match="sorted"):
        extract(obs.iloc[::-1], tracks, None, RULES)
    with pytest.raises(InputError, match="not in tracks"):
        extract(obs, tracks.iloc[:1], None, RULES)
    bad = obs.copy()
    bad.loc[5, "x_m"] = np.nan
    with pytest.raises(InputError, match="row 5"):
        extract(bad, tracks, None, RULES)
    with pytest.raises(InputError, match="no column 'y_m'"):
        extract(obs.drop(columns=["y_m"]), tracks, None, RULES)
    assert len(extract(obs.iloc[:0], tracks, None, RULES)) == 0

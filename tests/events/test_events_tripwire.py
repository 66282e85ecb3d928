"""LINE_CROSS, APPEAR and VANISH on generated scenes: known answers."""

from __future__ import annotations

import numpy as np
import shapely

import evscenes as S
from iu_tracks.events.engine import extract
from iu_tracks.events.rules import load_rules, rules_from_dict
from iu_tracks.events.tripwire import signed_distance

NS = 1_000_000_000
RULES = load_rules()
ENDS = rules_from_dict({"APPEAR": {"enabled": True, "d_m": 2.0}, "VANISH": {"enabled": True, "d_m": 2.0}})
# a tripwire drawn from south to north along x = 0: west is its left, east its right
WIRE = ("wire", "tripwire", shapely.LineString([(0, -10), (0, 10)]))


def _run(sc, rules=RULES, seed=0, **kw):
    obs, tracks = sc.observations(np.random.default_rng(seed), **kw)
    return extract(obs, tracks, sc.objects_frame(), rules), obs, tracks


def test_signed_distance_sides():
    line = WIRE[2]
    d = signed_distance(line, np.array([-3.0, 2.0, 0.0]), np.array([0.0, 5.0, 20.0]))
    assert np.allclose(d, [3.0, -2.0, 10.0])


def test_one_crossing_each_way_with_direction_and_time():
    sc = S.Scene()
    sc.objects.append(WIRE)
    east = sc.add(S.mover("cam:1", "person", 0, (-10, 0), 90, [("cruise", 20 / 1.4, 1.4)], v0=1.4))
    sc.add(S.mover("cam:2", "person", 0, (10, 3), 270, [("cruise", 20 / 1.4, 1.4)], v0=1.4))
    ev, _, _ = _run(sc, noise_m=0.1, dropout=0.0)
    lc = ev[ev["type"] == "LINE_CROSS"].sort_values("track_a")
    assert list(lc["track_a"]) == ["cam:1", "cam:2"]
    assert [a["to_side"] for a in lc["attrs"]] == ["right", "left"]
    assert [a["direction"] for a in lc["attrs"]] == [-1, 1]
    assert (lc["object"] == "wire").all()
    t_true = east.t[0] + int(10 / 1.4 * NS)
    assert abs(int(lc.iloc[0]["t_start_ns"]) - t_true) < 0.6 * NS
    assert abs(lc.iloc[0]["attrs"]["x_m"]) < 0.5


def test_jitter_on_the_line_crosses_once():
    """Standing on the wire for a minute with 0.3 m noise, then walking on: one crossing."""
    sc = S.Scene()
    sc.objects.append(WIRE)
    sc.add(S.mover("cam:1", "person", 0, (-10, 0), 90, [("cruise", 10 / 1.4, 1.4), ("hold", 60),
                                                        ("cruise", 10 / 1.4, 1.4)], v0=1.4))
    for seed in range(3):
        ev, _, _ = _run(sc, seed=seed, noise_m=0.3)
        assert (ev["type"] == "LINE_CROSS").sum() == 1


def test_round_the_end_and_back_and_forth():
    sc = S.Scene()
    sc.objects.append(WIRE)
    # passes east beyond the wire's north end: no crossing
    sc.add(S.mover("cam:1", "person", 0, (-10, 14), 90, [("cruise", 20 / 1.4, 1.4)], v0=1.4))
    # crosses east, turns round, crosses back west: two crossings, opposite directions
    sc.add(S.mover("cam:2", "person", 0, (-8, -4), 90, [("cruise", 16 / 1.4, 1.4), ("turn", 180, 4),
                                                         ("cruise", 16 / 1.4, 1.4)], v0=1.4))
    ev, _, _ = _run(sc, noise_m=0.1)
    lc = ev[ev["type"] == "LINE_CROSS"]
    assert (lc["track_a"] == "cam:1").sum() == 0
    two = lc[lc["track_a"] == "cam:2"].sort_values("t_start_ns")
    assert [a["to_side"] for a in two["attrs"]] == ["right", "left"]


def test_line_cross_not_on_polygons_and_off_when_disabled():
    sc = S.Scene()
    sc.objects.append(("zone", "area", shapely.box(-2, -10, 2, 10)))
    sc.add(S.mover("cam:1", "person", 0, (-10, 0), 90, [("cruise", 20 / 1.4, 1.4)], v0=1.4))
    ev, _, _ = _run(sc)
    assert (ev["type"] == "LINE_CROSS").sum() == 0
    sc.objects[:] = [WIRE]
    off = rules_from_dict({"LINE_CROSS": {"enabled": False}})
    assert (_run(sc, rules=off)[0]["type"] == "LINE_CROSS").sum() == 0


def test_appear_and_vanish_at_a_door():
    sc = S.Scene()
    sc.objects.append(("door", "entrance", shapely.box(0, 0, 2, 1)))
    sc.objects.append(("far", "entrance", shapely.box(100, 100, 102, 101)))
    sc.add(S.mover("cam:1", "person", 0, (1, 0.5), 180, [("cruise", 10, 1.4)], v0=1.4))   # out of the door
    sc.add(S.mover("cam:2", "person", 0, (1, -13.0), 0, [("cruise", 12.5 / 1.4, 1.4)], v0=1.4))  # into it
    sc.add(S.mover("cam:3", "person", 0, (30, 30), 0, [("cruise", 10, 1.4)], v0=1.4))   # nowhere near
    ev, _, _ = _run(sc, rules=ENDS, noise_m=0.05, dropout=0.0)
    ap, va = ev[ev["type"] == "APPEAR"], ev[ev["type"] == "VANISH"]
    assert list(ap["track_a"]) == ["cam:1"] and list(ap["object"]) == ["door"]
    assert list(va["track_a"]) == ["cam:2"] and list(va["object"]) == ["door"]
    assert ap.iloc[0]["attrs"]["d_m"] < 0.2 and ap.iloc[0]["attrs"]["kind"] == "entrance"
    assert 0.5 < va.iloc[0]["attrs"]["d_m"] < 2.0
    # off in the default rule set
    assert not _run(sc)[0]["type"].isin(["APPEAR", "VANISH"]).any()


def test_appear_only_at_the_true_start():
    """A window that begins after the track's true start emits no APPEAR (the track did not start there)."""
    sc = S.Scene()
    sc.objects.append(("door", "entrance", shapely.box(0, 0, 2, 1)))
    sc.add(S.mover("cam:1", "person", 0, (1, 0.5), 180, [("hold", 5), ("cruise", 10, 1.4)]))
    obs, tracks = sc.observations(np.random.default_rng(0), noise_m=0.05, dropout=0.0)
    assert (extract(obs, tracks, sc.objects_frame(), ENDS)["type"] == "APPEAR").sum() == 1
    tracks = tracks.assign(t_start_ns=tracks["t_start_ns"] - 10 * NS)
    assert (extract(obs, tracks, sc.objects_frame(), ENDS)["type"] == "APPEAR").sum() == 0


def test_new_sections_leave_old_hashes():
    assert rules_from_dict({"LINE_CROSS": {"band_m": 0.5}}).sha256 == rules_from_dict({}).sha256
    assert rules_from_dict({"LINE_CROSS": {"band_m": 0.7}}).sha256 != rules_from_dict({}).sha256

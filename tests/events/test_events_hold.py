"""Pair runs hold through a track's own data gap ([type2] hold_max_s): no evidence is not an ending."""

from __future__ import annotations

import dataclasses

import numpy as np

import evscenes as S
from iu_tracks.events import follow, pairs
from iu_tracks.events.engine import extract
from iu_tracks.events.rules import load_rules

RULES = load_rules()


def _no_hold(rules):
    t2 = dataclasses.replace(rules.base("type2"), hold_max_s=0.0)
    return dataclasses.replace(rules, sections=tuple((n, t2 if n == "type2" else p) for n, p in rules.sections))


def _column_with_turn_gap():
    """Two cars 2.5 s apart on a route with a 90 deg corner; the follower is lost for 4 s while turning."""
    sc = S.Scene()
    S.column(sc, 1, 0, 0, 0, n=2, headway_s=2.5, v=10.0)
    S.with_gap(sc.movers[1], 11.0, 15.0)  # its turn runs from 12 s to 15 s after its start
    return sc


def test_follow_holds_through_the_followers_gap_at_a_corner():
    sc = _column_with_turn_gap()
    obs, tracks = sc.observations(np.random.default_rng(0), noise_m=0.3, dropout=0.1)
    fol = extract(obs, tracks, sc.objects_frame(), RULES)
    fol = fol[fol["type"] == "FOLLOW"]
    assert list(zip(fol["track_a"], fol["track_b"])) == [("cam:2", "cam:1")], fol
    lead, foll = sc.movers
    # one FOLLOW over (nearly) all of the follower's time
    assert fol.iloc[0]["t_start_ns"] - foll.t[0] < 3 * S.NS and foll.t[-1] - fol.iloc[0]["t_end_ns"] < 3 * S.NS
    # without holding, the chord across the corner leaves the leader's path: the FOLLOW breaks
    ev = extract(obs, tracks, sc.objects_frame(), _no_hold(RULES))
    assert (ev["type"] == "FOLLOW").sum() == 2


def _grid(track, k, obs):
    k = np.asarray(k, np.int64)
    return {"track": np.asarray(track, np.int64), "k": k, "obs": np.asarray(obs, bool), "dt": S.NS // 2}


def test_a_break_while_both_are_observed_is_kept():
    """Ticks 0-9 and 20-29 of pair (0, 1) hold; 10-19 are a break (a tick difference of 11, the merge
    gap is 2): joined only where all but one of its ticks are blind."""
    kk = np.r_[np.arange(10), np.arange(20, 30)]
    pk, on = np.zeros(20, np.int64), np.ones(20, bool)
    merge, tmin = np.full(20, 2), np.zeros(20, np.int64)
    ta, tb = np.zeros(20, np.int64), np.ones(20, np.int64)
    both = np.r_[np.arange(30), np.arange(30)]
    tr = np.r_[np.zeros(30), np.ones(30)]
    seen = np.ones(60, bool)
    g = _grid(tr, both, seen)
    s, e = pairs._pair_runs(pk, kk, on, ~on, merge, tmin, (g, ta, tb, 20))
    assert len(s) == 2  # both observed through the break: the relation ended
    seen[30 + 11:30 + 20] = False  # track 1 blind for 9 of the 10 break ticks: 11 - 9 = 2 <= merge gap
    s, e = pairs._pair_runs(pk, kk, on, ~on, merge, tmin, (_grid(tr, both, seen), ta, tb, 20))
    assert len(s) == 1 and kk[s[0]] == 0 and kk[e[0]] == 29
    # track 0 absent (no grid sample: a segment break) for the same ticks: the same
    keep = ~((tr == 0) & (both > 10) & (both < 20))
    s, e = pairs._pair_runs(pk, kk, on, ~on, merge, tmin, (_grid(tr[keep], both[keep], keep[keep]), ta, tb, 20))
    assert len(s) == 1
    # longer than hold_max: kept apart
    s, e = pairs._pair_runs(pk, kk, on, ~on, merge, tmin, (_grid(tr, both, seen), ta, tb, 8))
    assert len(s) == 2


def test_a_followers_break_where_the_leaders_path_has_a_hole_is_held():
    """FOLLOW (lag_ticks): the follower (track 0) is observed through its break (ticks 10-19), but
    the leader (track 1), 6 ticks ahead, was unobserved there 6 ticks earlier (ticks 4-13 of its
    own: a hole in its path). With the lag the break is blind and the run holds; without, it ends."""
    kk = np.r_[np.arange(10), np.arange(20, 30)]
    pk, on = np.zeros(20, np.int64), np.ones(20, bool)
    merge, tmin = np.full(20, 2), np.zeros(20, np.int64)
    ta, tb = np.zeros(20, np.int64), np.ones(20, np.int64)
    both = np.r_[np.arange(30), np.arange(-6, 24)]
    tr = np.r_[np.zeros(30), np.ones(30)]
    seen = np.ones(60, bool)
    seen[30 + 10:30 + 20] = False  # track 1 at ticks 4..13
    g = _grid(tr, both, seen)
    s, _ = pairs._pair_runs(pk, kk, on, ~on, merge, tmin, (g, ta, tb, 20))
    assert len(s) == 2  # at the same ticks (10-19) the leader was seen
    s, e = pairs._pair_runs(pk, kk, on, ~on, merge, tmin, (g, ta, tb, 20, np.full(20, 6)))
    assert len(s) == 1 and kk[s[0]] == 0 and kk[e[0]] == 29


def test_a_stop_across_a_segment_break_is_one_stop():
    """A walker stands 30 s and is lost for 8 s of it (> motion.gap_max_s: two segments): one STOP,
    at the spot; a walker lost 8 s while standing who reappears 5 m away has stopped twice."""
    for shift, n_stops in ((0.0, 1), (5.0, 2)):
        sc = S.Scene()
        m = sc.add(S.mover("cam:1", "person", 0, (0, 0), 90, [("cruise", 10, 1.4), ("ramp", 0, 1.5), ("hold", 30),
                                                              ("ramp", 1.4, 1.5), ("cruise", 10, 1.4)], v0=1.4))
        S.with_gap(m, 18.0, 26.0)
        m.x = np.where((m.t - m.t[0]) / S.NS > 26.0, m.x + shift, m.x)
        obs, tracks = sc.observations(np.random.default_rng(0), noise_m=0.3, dropout=0.1)
        ev = extract(obs, tracks, sc.objects_frame(), RULES)
        assert (ev["type"] == "STOP").sum() == n_stops, (shift, ev[ev["type"] == "STOP"])


def test_a_follower_does_not_take_its_leaders_leader_through_a_hole():
    """A column of three cars; the middle one is lost for 10 s on the straight. Its follower then
    finds the lead car nearest ahead on its path for a while, but that is the middle car's FOLLOW:
    the column gives two FOLLOWs, (2 -> 1) and (3 -> 2), each held through the hole."""
    sc = S.Scene()
    S.column(sc, 1, 0, 0, 0, n=3, headway_s=2.5, v=10.0)
    S.with_gap(sc.movers[1], 1.0, 11.0)  # without the test: (cam:3 -> cam:1) for 10 s as well
    obs, tracks = sc.observations(np.random.default_rng(1), noise_m=0.3, dropout=0.1)
    fol = extract(obs, tracks, sc.objects_frame(), RULES)
    fol = fol[fol["type"] == "FOLLOW"]
    assert sorted(zip(fol["track_a"], fol["track_b"])) == [("cam:2", "cam:1"), ("cam:3", "cam:2")], fol
    # the run that skips: found by the pair search, dropped by follow._skips_a_leader
    # runs (A=0 -> C=2), (A=0 -> B=1), (B=1 -> C=2), ticks 0-9 each, two rows per run (start, end)
    k = np.array([0, 9, 0, 9, 0, 9])
    s, e = np.array([0, 2, 4]), np.array([1, 3, 5])
    tf, tl = np.array([0, 0, 0, 0, 1, 1]), np.array([2, 2, 1, 1, 2, 2])
    assert follow._skips_a_leader(k, s, e, tf, tl).tolist() == [True, False, False]
    k = np.array([0, 9, 0, 3, 0, 9])  # A follows B for 3 of the 9 ticks only: kept
    assert follow._skips_a_leader(k, s, e, tf, tl).tolist() == [False, False, False]

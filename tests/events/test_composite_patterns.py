"""PICKUP, DROPOFF, RENDEZVOUS and ESCORT: planted positives are recognised, planted near-misses
(one constraint of the definition broken) are not. Engine with events/sim.toml on generated
tracks (0.3 m noise, 10 % dropout), then the composites of events/composites.toml."""

from __future__ import annotations

import numpy as np
import pytest
from evscenes import Scene, mover

from iu_tracks.events import composite
from iu_tracks.events.engine import extract
from iu_tracks.events.rules import load_rules
from iu_tracks.resources import folder

V = 6.0  # vehicle cruise, m/s; a 1.5 m/s^2 ramp to 0 takes 4 s over 12 m


def _car(sc, tid, t0, xy, heading, cruise_s, hold_s, after_s=10.0, start_stopped=False):
    """Drive `cruise_s` at V, brake to a stop, stand `hold_s`, drive off for `after_s`.
    Stops cruise_s * V + 12 m along `heading` from xy, at t0 + cruise_s + 4 s."""
    cmds = [("cruise", cruise_s, V), ("ramp", 0.0, 1.5), ("hold", hold_s)]
    if after_s:
        cmds += [("ramp", V, 1.5), ("cruise", after_s, V)]
    if start_stopped:
        cmds = [("hold", hold_s), ("ramp", V, 1.5), ("cruise", after_s, V)]
    return sc.add(mover(tid, "vehicle", t0, xy, heading, cmds, v0=0.0 if start_stopped else V, stop=(0.5, 3.0)))


def _walker(sc, tid, t0, xy, heading, walk_s, v=1.4):
    return sc.add(mover(tid, "person", t0, xy, heading, [("cruise", walk_s, v)], v0=v))


def _walker_to(sc, tid, t_end, xy_end, heading, walk_s=10.0, v=1.4):
    """A walker who arrives at xy_end at t_end, walking along `heading` (and vanishes there)."""
    h = np.radians(heading)
    d = walk_s * v
    start = (xy_end[0] - d * np.sin(h), xy_end[1] - d * np.cos(h))
    return _walker(sc, tid, t_end - walk_s, start, heading, walk_s, v)


def planted():
    """(scene, positives [(type, track_a, track_b)], near-misses [(type, track_a, track_b)])."""
    sc, pos, neg = Scene(), [], []
    k = iter(range(1, 10_000))
    tile = iter(range(100))

    def place():
        i = next(tile)
        return 400.0 * (i % 8), 400.0 * (i // 8), 200.0 * i

    for _ in range(3):
        # PICKUP: the car stops at x + 72 at t + 14; the person vanishes beside it at t + 22; off at t + 29
        ox, oy, t = place()
        car = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 10, 15)
        p = _walker_to(sc, f"cam:{next(k)}", t + 22, (ox + 72, oy + 2.0), 180)
        pos.append(("PICKUP", car.track_id, p.track_id))
        # near-miss: the person vanishes 12 m from the stopped car
        ox, oy, t = place()
        car = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 10, 15)
        p = _walker_to(sc, f"cam:{next(k)}", t + 22, (ox + 72, oy + 12.0), 180)
        neg.append(("PICKUP", car.track_id, p.track_id))
        # near-miss: beside the car, which then stays for two minutes (it did not pick anyone up)
        ox, oy, t = place()
        car = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 10, 130)
        p = _walker_to(sc, f"cam:{next(k)}", t + 22, (ox + 72, oy + 2.0), 180)
        neg.append(("PICKUP", car.track_id, p.track_id))

        # DROPOFF: the car stops at t + 14, the person appears beside it at t + 18 and walks off; car off at t + 29
        ox, oy, t = place()
        car = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 10, 15)
        p = _walker(sc, f"cam:{next(k)}", t + 18, (ox + 72, oy + 2.0), 0, 12)
        pos.append(("DROPOFF", car.track_id, p.track_id))
        # near-miss: a person appears 15 m from the stopped car
        ox, oy, t = place()
        car = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 10, 15)
        p = _walker(sc, f"cam:{next(k)}", t + 18, (ox + 72, oy + 15.0), 0, 12)
        neg.append(("DROPOFF", car.track_id, p.track_id))
        # near-miss: beside a car that stays parked for two minutes more
        ox, oy, t = place()
        car = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 10, 140)
        p = _walker(sc, f"cam:{next(k)}", t + 18, (ox + 72, oy + 2.0), 0, 12)
        neg.append(("DROPOFF", car.track_id, p.track_id))

        # RENDEZVOUS: two cars arrive from opposite sides and stand 6 m apart for 40 s
        ox, oy, t = place()
        a = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 10, 40)                      # stops at x + 72
        b = _car(sc, f"cam:{next(k)}", t + 3, (ox + 150, oy + 4.0), 270, 10, 40)     # stops at x + 78
        pos.append(("RENDEZVOUS",) + tuple(sorted([a.track_id, b.track_id])))
        # near-miss: at the same time, 40 m apart
        ox, oy, t = place()
        a = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 10, 40)
        b = _car(sc, f"cam:{next(k)}", t + 3, (ox + 150, oy + 40.0), 270, 10, 40)
        neg.append(("RENDEZVOUS",) + tuple(sorted([a.track_id, b.track_id])))
        # near-miss: at the same place, the second arriving after the first has left
        ox, oy, t = place()
        a = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 10, 30)
        b = _car(sc, f"cam:{next(k)}", t + 60, (ox + 150, oy + 4.0), 270, 10, 30)
        neg.append(("RENDEZVOUS",) + tuple(sorted([a.track_id, b.track_id])))
        # near-miss: two cars parked side by side from the start, then leaving (they never arrived)
        ox, oy, t = place()
        a = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 0, 60, start_stopped=True)
        b = _car(sc, f"cam:{next(k)}", t, (ox, oy + 5.0), 90, 0, 60, start_stopped=True)
        neg.append(("RENDEZVOUS",) + tuple(sorted([a.track_id, b.track_id])))

        # ESCORT: the escort follows 3 s behind and stops 8 m behind the lead, 2 s after it
        ox, oy, t = place()
        lead = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 20, 30)
        esc = _car(sc, f"cam:{next(k)}", t + 3, (ox, oy), 90, 20 - 8 / V, 30)
        pos.append(("ESCORT", esc.track_id, lead.track_id))
        # near-miss: another car comes from the far side and stops beside the lead 60 s later
        ox, oy, t = place()
        lead = _car(sc, f"cam:{next(k)}", t, (ox, oy), 90, 20, 90)
        other = _car(sc, f"cam:{next(k)}", t + 60, (ox + 300, oy + 4.0), 270, 20, 20)
        neg.append(("ESCORT", other.track_id, lead.track_id))
    return sc, pos, neg


@pytest.fixture(scope="module")
def recognised():
    sc, pos, neg = planted()
    obs, tracks = sc.observations(np.random.default_rng(7), noise_m=0.3, dropout=0.1)
    rules = load_rules(folder("events") / "sim.toml")
    ev = extract(obs, tracks, None, rules)
    comp = composite.recognise(ev, dict(zip(tracks["track_id"], tracks["class"])), rules)
    return comp, pos, neg, ev


def _found(comp, typ, a, b):
    c = comp[comp["type"] == typ]
    return c[(c["track_a"] == a) & (c["track_b"] == b)]


@pytest.mark.parametrize("typ", ["PICKUP", "DROPOFF", "RENDEZVOUS", "ESCORT"])
def test_planted_positives_are_recognised(recognised, typ):
    comp, pos, _, _ = recognised
    want = [p for p in pos if p[0] == typ]
    assert len(want) == 3
    for _, a, b in want:
        got = _found(comp, typ, a, b)
        assert len(got) == 1, (typ, a, b, comp[comp["type"] == typ][["track_a", "track_b"]])
        r = got.iloc[0]
        assert 0 < r["score"] <= 1 and r["t_end_ns"] >= r["t_start_ns"]
        assert r["members"][:2] == [a, b] and len(r["attrs"]["support"]) >= 2
        d = composite_def(typ)
        assert r["attrs"]["roles"][:2] == [d.track_a, d.track_b]


@pytest.mark.parametrize("typ", ["PICKUP", "DROPOFF", "RENDEZVOUS", "ESCORT"])
def test_planted_near_misses_are_not(recognised, typ):
    comp, _, neg, _ = recognised
    misses = [p for p in neg if p[0] == typ]
    assert misses
    for _, a, b in misses:
        c = comp[comp["type"] == typ]
        hit = c[c["members"].map(lambda m: a in m or b in m)]
        assert len(hit) == 0, (typ, a, b, hit)


def test_nothing_else_is_recognised(recognised):
    """Every composite the scene yields is a planted positive (no stray pairs between tiles).
    An escorted stop is a rendezvous too (two vehicles that arrived stand within 10 m for 40 s)."""
    comp, pos, _, _ = recognised
    got = {(r.type, r.track_a, r.track_b) for r in comp.itertuples() if r.type != "CONVOY"}
    also = {("RENDEZVOUS",) + tuple(sorted(p[1:])) for p in pos if p[0] == "ESCORT"}
    assert got == set(pos) | also


def test_support_is_the_primitive_events(recognised):
    comp, _, _, ev = recognised
    ids = set(composite.support_ids(ev))
    for r in comp.itertuples():
        assert set(r.attrs["support"]) <= ids and r.attrs["support"]


def test_a_missing_primitive_is_tolerated(recognised):
    """ESCORT with its FOLLOW removed: 3 of 4 constraints still hold (a lower score), while
    PICKUP without its END is gone (END is not optional)."""
    comp, pos, _, ev = recognised
    rules = load_rules(folder("events") / "sim.toml")
    classes = {t: ("person" if any(t == p[2] for p in pos if p[0] in ("PICKUP", "DROPOFF")) else "vehicle")
               for t in set(ev["track_a"])}
    no_follow = ev[ev["type"] != "FOLLOW"].reset_index(drop=True)
    c2 = composite.recognise(no_follow, classes, rules)
    for _, a, b in [p for p in pos if p[0] == "ESCORT"]:
        before = _found(comp, "ESCORT", a, b).iloc[0]
        after = _found(c2, "ESCORT", a, b)
        assert len(after) == 1 and after.iloc[0]["score"] < before["score"]
    no_end = ev[ev["type"] != "END"].reset_index(drop=True)
    assert not (composite.recognise(no_end, classes, rules)["type"] == "PICKUP").any()


def composite_def(typ):
    return next(c for c in load_rules(folder("events") / "sim.toml").composites if c.type == typ)

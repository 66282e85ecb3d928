"""The composite language's clauses on hand-made primitive events: object binding, predicates,
absence, the composite's object; and that a bad clause is a ConfigError naming its key."""

from __future__ import annotations

import pytest

from iu_tracks.errors import ConfigError
from iu_tracks.events import composite
from iu_tracks.events.engine import EVENT_COLUMNS
from iu_tracks.events.rules import rules_from_dict

import numpy as np
import pandas as pd

NS = 1_000_000_000
T0 = 1_700_000_000 * NS


def _ev(rows):
    out = []
    for typ, t0, t1, a, obj, attrs in rows:
        out.append({"type": typ, "t_start_ns": T0 + int(t0 * NS), "t_end_ns": T0 + int(t1 * NS), "track_a": a,
                    "track_b": None, "object": obj, "members": [a], "attrs": attrs, "score": 1.0})
    return pd.DataFrame(out, columns=EVENT_COLUMNS)


# a person vanishes at a door (VANISH), and no track starts there within 3 s: the person went in
GONE_IN = {
    "roles": {"person": ["person"]}, "track_a": "person", "object": "gone",
    "events": {
        "gone": {"type": "VANISH", "actor": "person", "object_kind": "entrance", "where": ["d_m <= 1.5"]},
        "back": {"type": "START", "absent": True, "after": "gone.end", "within_s": 3, "near": "gone", "d_max_m": 2},
    },
}


def _rules(**comps):
    return rules_from_dict({"composite": comps}, source="lang.toml")


def _door(x=0.0, d=0.5, kind="entrance", name="door"):
    return {"object": name, "kind": kind, "d_m": d, "x_m": x, "y_m": 0.0}


CLASSES = {f"cam:{i}": "person" for i in range(10)}


def test_absence_and_object_binding():
    ev = _ev([
        ("VANISH", 10, 10, "cam:1", "door", _door()),                  # goes in: nobody comes out
        ("VANISH", 50, 50, "cam:2", "door", _door()),                  # a track break: reappears 1 s later
        ("START", 51, 51, "cam:3", None, {"x_m": 0.5, "y_m": 0.0}),
        ("VANISH", 90, 90, "cam:4", "door", _door()),                  # someone else starts 10 m away: still in
        ("START", 91, 91, "cam:5", None, {"x_m": 10.0, "y_m": 0.0}),
        ("VANISH", 130, 130, "cam:6", "gate", _door(kind="gate", name="gate")),  # not an entrance
        ("VANISH", 170, 170, "cam:7", "door", _door(d=1.9)),           # too far from the door
        ("VANISH", 210, 210, "cam:8", "door", _door()),                # a START 4 s later: outside the window
        ("START", 214, 214, "cam:9", None, {"x_m": 0.0, "y_m": 0.0}),
    ])
    out = composite.recognise(ev, CLASSES, _rules(FACILITY_ENTER=GONE_IN))
    assert list(out["track_a"]) == ["cam:1", "cam:4", "cam:8"]
    assert (out["type"] == "FACILITY_ENTER").all() and (out["object"] == "door").all()
    assert out.iloc[0]["attrs"]["constraints"]["absent(back)"] is True


def test_same_object_and_name_binding():
    d = {
        "roles": {"person": ["person"]}, "track_a": "person", "object": "dwell",
        "events": {
            "came": {"type": "APPEAR", "actor": "person", "object": ["door", "door2"]},
            "dwell": {"type": "DWELL", "actor": "person", "same_object": "came", "where": ["duration_s >= 5"]},
        },
        "constraints": [{"relation": "before", "a": "came", "b": "dwell", "max_s": 10}],
    }
    ev = _ev([
        ("APPEAR", 0, 0, "cam:1", "door", _door()),
        ("DWELL", 2, 12, "cam:1", "door", {"object": "door", "kind": "entrance"}),     # same door, 10 s
        ("APPEAR", 100, 100, "cam:2", "door", _door()),
        ("DWELL", 102, 112, "cam:2", "hall", {"object": "hall", "kind": "area"}),      # another object
        ("APPEAR", 200, 200, "cam:3", "door2", _door(name="door2")),
        ("DWELL", 201, 203, "cam:3", "door2", {"object": "door2", "kind": "entrance"}),  # too short
        ("APPEAR", 300, 300, "cam:4", "side", _door(name="side")),                    # not a named door
        ("DWELL", 301, 320, "cam:4", "side", {"object": "side", "kind": "entrance"}),
    ])
    out = composite.recognise(ev, CLASSES, _rules(came_and_stayed=d))
    assert list(out["track_a"]) == ["cam:1"] and list(out["object"]) == ["door"]
    assert list(out["type"]) == ["came_and_stayed"]


def test_string_predicates():
    d = {"roles": {"p": []}, "track_a": "p",
         "events": {"x": {"type": "LINE_CROSS", "actor": "p", "where": "to_side == 'left'"}}}
    ev = _ev([("LINE_CROSS", 0, 0, "cam:1", "wire", {"to_side": "left"}),
              ("LINE_CROSS", 5, 5, "cam:2", "wire", {"to_side": "right"}),
              ("LINE_CROSS", 9, 9, "cam:3", "wire", {})])
    assert list(composite.recognise(ev, CLASSES, _rules(IN=d))["track_a"]) == ["cam:1"]


def test_old_hashes_unchanged_by_new_fields():
    base = {"roles": {"p": []}, "track_a": "p", "events": {"x": {"type": "STOP", "actor": "p"}}}
    a = _rules(A=base).sha256
    import copy
    b = copy.deepcopy(base)
    b["events"]["x"]["where"] = ["duration_s >= 1"]
    assert _rules(A=base).sha256 == a and _rules(A=b).sha256 != a


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d["events"]["gone"].update(object_kind=3), ["events.gone object_kind", "object kind"]),
    (lambda d: d["events"]["gone"].update(where=["d_m ~ 2"]), ["where #1", "not a predicate"]),
    (lambda d: d["events"]["gone"].update(where=["kind > 'x'"]), ["where #1", "== or !="]),
    (lambda d: d["events"]["back"].pop("within_s"), ["events.back", "within_s"]),
    (lambda d: d["events"]["back"].update(after="nobody.end"), ["events.back after", "'nobody'"]),
    (lambda d: d["events"]["back"].pop("d_max_m"), ["near and d_max_m go together"]),
    (lambda d: d["events"]["back"].update(before="gone.start"), ["one of after"]),
    (lambda d: d["events"]["back"].update(absent="yes"), ["events.back absent", "true or false"]),
    (lambda d: d["events"]["gone"].update(within_s=3), ["events.gone within_s", "only for an absent event"]),
    (lambda d: d["events"]["gone"].update(same_object="gone"), ["events.gone same_object"]),
    (lambda d: d.update(object="back"), ["object", "'back'"]),
    (lambda d: d["events"]["gone"].update(absent=True, after="back", within_s=1), ["first event", "absent"]),
])
def test_bad_clauses_name_the_key(mutate, words):
    import copy
    d = copy.deepcopy(GONE_IN)
    mutate(d)
    with pytest.raises(ConfigError) as e:
        _rules(FACILITY_ENTER=d)
    msg = str(e.value)
    assert "lang.toml" in msg and "FACILITY_ENTER" in msg
    for w in words:
        assert w in msg, msg


def _frames():
    t = T0 + np.arange(0, 11) * NS
    rows = []
    for tid, x, y in (("cam:1", 0.0, 0.0), ("cam:2", 1.0, 0.0), ("cam:3", 10.0, 0.0)):
        rows.append(pd.DataFrame({"track_id": tid, "t_ns": t + (3 if tid == "cam:2" else 0) * NS // 10,
                                  "x_m": x + 0.02 * np.arange(11), "y_m": y, "speed_mps": 0.2}))
    obs = pd.concat(rows, ignore_index=True)
    info = pd.DataFrame({"track_id": ["cam:1", "cam:2", "cam:3"], "class_source": ["input", "inferred", "input"]})
    return obs, info


def _together(**test):
    return {"roles": {"p": ["person"], "r": ["person"]}, "track_a": "p", "track_b": "r", "symmetric": True,
            "events": {"s": {"type": "STOP", "actor": "p"}, "q": {"type": "STOP", "actor": "r"}},
            "constraints": [{"relation": "intersects", "a": "s", "b": "q"}],
            "tracks": [{"test": "distance", "a": "p", "b": "r", "max_m": 2.0, "share": 0.8, "during": "s"}, test]}


def test_track_predicates():
    from iu_tracks.events.composite_tracks import TrackData

    obs, info = _frames()
    data = TrackData.from_frames(obs, info)
    ev = _ev([("STOP", 0, 10, t, None, {}) for t in ("cam:1", "cam:2", "cam:3")])
    slow = _rules(T=_together(test="speed", role="p", max_mps=0.5))
    out = composite.recognise(ev, CLASSES, slow, tracks=data)
    assert list(zip(out["track_a"], out["track_b"])) == [("cam:1", "cam:2")]  # cam:3 is 9-10 m away
    assert composite.recognise(ev, CLASSES, _rules(T=_together(test="speed", role="p", max_mps=0.1)),
                               tracks=data).empty
    assert composite.recognise(ev, CLASSES, slow).empty  # no samples given: the tests fail
    src = _rules(T=_together(test="class_source", role="r", values=["inferred"]))
    assert list(composite.recognise(ev, CLASSES, src, tracks=data)["track_b"]) == ["cam:2"]
    cls = _rules(T=_together(test="class", role="p", values=["vehicle"]))
    assert composite.recognise(ev, CLASSES, cls, tracks=data).empty


@pytest.mark.parametrize("test, words", [
    ({"test": "speeed", "role": "p"}, ["tracks #2 test", "'speeed'"]),
    ({"test": "speed", "role": "q"}, ["tracks #2 role", "'q'"]),
    ({"test": "speed", "role": "p", "min_mps": 2, "max_mps": 1}, ["min_mps = 2 must be <= max_mps = 1"]),
    ({"test": "speed", "role": "p", "share": 1.5}, ["share", "[0, 1]"]),
    ({"test": "speed", "role": "p", "max_m": 1}, ["max_m: not a key of test = 'speed'"]),
    ({"test": "class", "role": "p", "values": "person"}, ["values", "list of names"]),
    ({"test": "speed", "role": "p", "during": "zz"}, ["during", "'zz'"]),
])
def test_bad_track_tests_name_the_key(test, words):
    with pytest.raises(ConfigError) as e:
        _rules(T=_together(**test))
    for w in words:
        assert w in str(e.value), str(e.value)

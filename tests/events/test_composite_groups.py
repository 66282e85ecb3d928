"""GROUP (events/composites.toml) against the walking groups annotated in ETH / UCY (`groups.txt`).

A GROUP is two people who appear together and leave together (START within 2 s and 2 m, END
likewise). The truth is the annotated pairs that co-exist for at least 4 s; a recognised pair is
right if the annotators put the two in one group. Prints the figures (docs/events.md, Composite
events); the floors are a little under those measured, so a change to the definition or to the
engine that loses groups, or pairs strangers, fails here.
"""

from __future__ import annotations

import pandas as pd
import pytest

import realdata as RD
from iu_tracks.events import composite
from iu_tracks.events.engine import extract
from iu_tracks.events.rules import load_rules

RULES = load_rules()
# measured in session 2 (default rule set): precision / recall per sequence
FLOOR = {"eth": (0.62, 0.66), "hotel": (0.42, 0.95), "zara01": (0.85, 0.75), "students03": (0.68, 0.63)}


@pytest.fixture(scope="module")
def figures(shared_data):
    rows = []
    for name, (obsmat, groups, fps) in RD.CROWDS.items():
        obs, tracks = RD.load_obsmat(obsmat, fps, name)
        ev = extract(obs, tracks, None, RULES)
        got = composite.recognise(ev, dict(zip(tracks["track_id"], tracks["class"])), RULES)
        g = got[got["type"] == "GROUP"]
        pred = {tuple(sorted(p)) for p in zip(g["track_a"], g["track_b"])}
        co = RD.coexisting_pairs(tracks, 4.0)
        truth = RD.load_groups(groups, name, set(tracks["track_id"])) & co
        tp = len(pred & truth)
        rows.append({"sequence": name, "tracks": len(tracks), "truth_pairs": len(truth), "found": len(pred),
                     "tp": tp, "precision": tp / max(1, len(pred)), "recall": tp / max(1, len(truth)),
                     "base_rate": len(truth) / max(1, len(co)), "n_group_events": len(g),
                     "supported": bool(len(g)) and all(len(a["support"]) == 4 for a in g["attrs"])})
    fig = pd.DataFrame(rows)
    tot = fig[["truth_pairs", "found", "tp"]].sum()
    fig.loc[len(fig)] = {"sequence": "ALL", "tracks": fig["tracks"].sum(), **tot.to_dict(),
                         "precision": tot["tp"] / tot["found"], "recall": tot["tp"] / tot["truth_pairs"],
                         "base_rate": float("nan"), "n_group_events": fig["n_group_events"].sum(), "supported": True}
    with pd.option_context("display.width", 250):
        print("\nGROUP vs groups.txt\n" + fig.round(3).to_string(index=False))
    return fig.set_index("sequence")


def test_groups_against_the_annotations(figures):
    for seq, (p, r) in FLOOR.items():
        row = figures.loc[seq]
        assert row["truth_pairs"] > 0, seq
        assert row["precision"] >= p and row["recall"] >= r, (seq, row.to_dict())
        # far above chance: a pair of co-existing people is a group pair this often
        assert row["precision"] >= 5 * row["base_rate"], (seq, row.to_dict())
    assert figures.loc["ALL", "precision"] >= 0.65 and figures.loc["ALL", "recall"] >= 0.70


def test_one_group_per_pair_with_its_four_events(figures):
    """Each pair is one GROUP (its episode), supported by the two STARTs and the two ENDs."""
    assert (figures["n_group_events"] == figures["found"]).all()
    assert figures["supported"].all()


def _point(typ, t_s, track, x, y):
    t = 1_767_225_600 * 10**9 + int(t_s * 1e9)
    return {"type": typ, "t_start_ns": t, "t_end_ns": t, "track_a": track, "track_b": None, "object": None,
            "members": [track], "attrs": {"x_m": float(x), "y_m": float(y)}, "score": 1.0}


def test_planted_group_and_near_misses():
    """A pair that comes and goes together is a GROUP; each near-miss breaks one constraint."""
    rows, classes = [], {}

    def pair(name, a, b, cls_b="person"):
        """a, b: (start s, start x, end s, end x) of two people walking along y = 0 (tiles 1 km apart)."""
        off = 1000.0 * len(classes)
        for k, (t0, x0, t1, x1) in (("a", a), ("b", b)):
            tr = f"cam:{name}-{k}"
            classes[tr] = "person" if k == "a" else cls_b
            rows.extend([_point("START", t0 + off / 10, tr, off + x0, 0.0), _point("END", t1 + off / 10, tr, off + x1, 0.0)])
    pair("group", (0, 0, 40, 50), (1.2, 1.0, 40.5, 51.5))
    pair("late", (0, 0, 40, 50), (6.0, 1.0, 40.5, 51.5))          # the second appears 6 s later
    pair("apart", (0, 0, 40, 50), (0.5, 6.0, 40.5, 56.0))         # ... 6 m away, and leaves 6 m away
    pair("parted", (0, 0, 40, 50), (0.5, 1.0, 70.0, 80.0))        # came together, left 30 s apart
    pair("car", (0, 0, 40, 50), (0.5, 1.0, 40.5, 51.0), "vehicle")  # a person and a vehicle
    ev = pd.DataFrame(rows)
    got = composite.recognise(ev, classes, RULES)
    g = got[got["type"] == "GROUP"]
    assert [tuple(m) for m in g["members"]] == [("cam:group-a", "cam:group-b")]
    r = g.iloc[0]
    assert r["score"] == 1.0 and r["attrs"]["roles"] == ["p1", "p2"] and len(r["attrs"]["support"]) == 4
    assert (r["t_end_ns"] - r["t_start_ns"]) / 1e9 == pytest.approx(40.5)  # first START to last END

"""Cross-check with an independent truth: the scene simulator's world events (iu_tracks.sim).

The simulator derives its truth from the plans and the noise-free paths with its own code and
thresholds (TruthRules); events/sim.toml sets the engine's thresholds to the same values. The
engine sees the true ground positions with 0.3 m noise and 10 % dropout.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import shapely

from iu_tracks.events.engine import extract
from iu_tracks.events.evaluate import evaluate
from iu_tracks.events.rules import load_rules
from iu_tracks.resources import folder

sim = pytest.importorskip("iu_tracks.sim", reason="the scene simulator is not in this tree")


@pytest.fixture(scope="module")
def report():
    from iu_tracks.sim.truth import world_events

    sc = sim.make_scene(3, minutes=5.0, n_people=120, n_vehicles=50)
    w = world_events(sc)
    s = sc.samples.sort_values(["mover_id", "frame"], kind="stable")
    rng = np.random.default_rng(0)
    s = s[rng.random(len(s)) >= 0.1]
    ids = np.array([f"sim:{m:04d}" for m in s["mover_id"]], dtype=object)
    obs = pd.DataFrame({"track_id": ids, "t_ns": s["t_ns"].to_numpy(),
                        "x_m": s["x_m"].to_numpy() + rng.normal(0, 0.3, len(s)),
                        "y_m": s["y_m"].to_numpy() + rng.normal(0, 0.3, len(s))})
    g = obs.groupby("track_id")["t_ns"]
    cls = dict(zip(ids, s["class"]))
    tracks = pd.DataFrame({"track_id": g.min().index, "sensor": "sim", "class": [cls[i] for i in g.min().index],
                           "t_start_ns": g.min().to_numpy(), "t_end_ns": g.max().to_numpy()})
    objects = pd.DataFrame({"name": [o.name for o in sc.objects], "kind": [o.kind for o in sc.objects],
                            "geometry": [shapely.Polygon(o.ring_m) for o in sc.objects]})
    truth = pd.DataFrame({
        "type": w["type"], "t_start_ns": sc.frame_t_ns(w["k_start"].to_numpy()),
        "t_end_ns": sc.frame_t_ns(w["k_end"].to_numpy()), "track_a": [f"sim:{a:04d}" for a in w["a"]],
        "track_b": [f"sim:{b:04d}" if b >= 0 else None for b in w["b"]],
        "object": [o or None for o in w["object"]]})
    ev = extract(obs, tracks, objects, load_rules(folder("events") / "sim.toml"))
    types = ["STOP", "TURN", "SPEED_CHANGE", "ENTER", "EXIT", "DWELL", "APPROACH", "DEPART", "MEET", "FOLLOW"]
    rep = evaluate(ev, truth, iou=0.5, point_tol_s=2.0, types=types)
    print("\n" + rep.per_type.round(3).to_string(index=False))
    return rep


@pytest.mark.parametrize("typ, floor", [("STOP", 0.95), ("SPEED_CHANGE", 0.9), ("ENTER", 0.95), ("EXIT", 0.95),
                                        ("DWELL", 0.95), ("APPROACH", 0.9), ("DEPART", 0.9), ("MEET", 0.95),
                                        ("TURN", 0.9)])
def test_agrees_with_the_simulators_truth(report, typ, floor):
    m = report.metrics(typ)
    assert m["n_truth"] > 0 and m["precision"] >= floor and m["recall"] >= floor, m


def test_follow_finds_the_planted_pairs(report):
    """Every planted FOLLOW is found. Precision is low by construction of the truth: the simulator
    labels FOLLOW for its planted pairs only, while walkers in file on its footpaths (and cars on
    one road) meet the same definition; see docs/events.md."""
    m = report.metrics("FOLLOW")
    assert m["n_truth"] > 0 and m["recall"] >= 0.95, m

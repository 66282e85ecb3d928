"""CONVOY over generated roads: columns of 3-6 vehicles among traffic that shares the road but
does not follow, with 0 / 15 / 30 % of the samples dropped in runs and the id switching at every
gap; the fragments are linked by `iu_tracks.link` as ingest does, then the engine and the
composites run. Truth comes from how the scene was built (which movers form a column)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from evscenes import NS, T0, Mover, mover

from iu_tracks.events import composite
from iu_tracks.events.engine import extract
from iu_tracks.events.evaluate import evaluate
from iu_tracks.events.rules import load_rules
from iu_tracks.link import fragment_summaries, link_fragments
from iu_tracks.resources import folder
from iu_tracks.smooth import smooth_tracks

ROUTE = [("cruise", 22, None), ("turn", 90, 3.0), ("cruise", 22, None)]


def _route(v):
    return [(k, a, v if b is None else b) if k == "cruise" else (k, a, b) for k, a, b in ROUTE]


def _offset(m: Mover, track_id: str, lateral_m: float, reverse: bool, t_shift_s: float) -> Mover:
    """Another vehicle on the same road: the path reversed (the other direction) and/or beside it."""
    x, y = (m.x[::-1], m.y[::-1]) if reverse else (m.x, m.y)
    dx, dy = np.gradient(x), np.gradient(y)
    norm = np.hypot(dx, dy)
    nx, ny = dy / norm, -dx / norm  # right-hand normal
    return Mover(track_id, "vehicle", m.t + int(t_shift_s * NS), x + lateral_m * nx, y + lateral_m * ny, m.speed)


def road_scene(n_tiles=18, seed=0):
    """Per tile: a column of 3-6 vehicles (or, in every third tile, a following pair: not a convoy),
    an oncoming car, a car 25 s behind the column (sharing the road, not following) and a
    crossing car. Returns (movers, truth convoys as (t0, t1, [mover ids, leader first]))."""
    rng = np.random.default_rng(seed)
    movers, truth = [], []
    k = 0
    for tile in range(n_tiles):
        ox, oy, t0 = 500.0 * (tile % 6), 500.0 * (tile // 6), 150.0 * tile
        n = 2 if tile % 3 == 2 else int(rng.integers(3, 7))
        v = float(rng.uniform(8, 10))
        heads = np.cumsum(np.r_[0, rng.uniform(2.5, 4.0, n - 1)])
        col = []
        for j in range(n):
            k += 1
            col.append(mover(f"v{k}", "vehicle", t0 + heads[j], (ox, oy), 0, _route(v), v0=v, stop=(0.5, 3.0)))
        movers += col
        if n >= 3:
            d = (col[0].t[-1] - col[0].t[0]) / NS
            truth.append((T0 + int((t0 + heads[2]) * NS), T0 + int((t0 + heads[n - 3] + d) * NS),
                          [m.track_id for m in col]))
        k += 1
        movers.append(_offset(col[0], f"v{k}", 3.5, True, float(heads[-1]) / 2))   # oncoming
        k += 1
        movers.append(_offset(col[0], f"v{k}", 0.0, False, float(heads[-1]) + 25.0))  # same lane, 25 s behind
        k += 1
        movers.append(mover(f"v{k}", "vehicle", t0 + 10, (ox - 150, oy + 150), 90, [("cruise", 30, 10.0)], v0=10.0))
    return movers, truth


def observe(movers, dropout: float, rng, noise_m=0.3):
    """Samples with `dropout` of them removed in runs (mean 1 s); a new id after every gap.
    Returns (obs with fragment ids, fragment -> mover)."""
    rows, owner = [], {}
    nf = 0
    for m in movers:
        n = len(m.t)
        keep = np.ones(n, bool)
        if dropout > 0:
            target = int(dropout * n)
            while (~keep).sum() < target:
                s = int(rng.integers(0, n))
                keep[s:s + int(rng.geometric(1 / 10.0))] = False
        runs = np.flatnonzero(np.diff(np.r_[0, keep.astype(np.int8), 0]))
        for a, b in zip(runs[::2], runs[1::2]):
            nf += 1
            fid = f"cam:{nf}"
            owner[fid] = m.track_id
            rows.append(pd.DataFrame({"fragment": fid, "t_ns": m.t[a:b],
                                      "x_m": m.x[a:b] + rng.normal(0, noise_m, b - a),
                                      "y_m": m.y[a:b] + rng.normal(0, noise_m, b - a)}))
    obs = pd.concat(rows, ignore_index=True)
    return obs, owner


def link(obs: pd.DataFrame) -> pd.DataFrame:
    """Fragments -> linked track ids, as ingest does (smooth, summarise, link)."""
    obs = obs.sort_values(["fragment", "t_ns"], kind="stable").reset_index(drop=True)
    code, ids = pd.factorize(obs["fragment"], sort=False)
    s = smooth_tracks(code, obs["t_ns"].to_numpy(np.int64), obs["x_m"].to_numpy(), obs["y_m"].to_numpy())
    ids = np.asarray(ids, dtype=object)
    fr = fragment_summaries(ids, np.full(len(ids), "cam", object), np.full(len(ids), "vehicle", object), code,
                            obs["t_ns"].to_numpy(np.int64), s)
    lk = link_fragments(fr)
    obs["track_id"] = obs["fragment"].map(dict(zip(lk["fragment_id"], lk["track_id"])))
    return obs.sort_values(["track_id", "t_ns"], kind="stable").reset_index(drop=True)


def run(dropout: float, seed=0, cls="vehicle", rules_file="sim.toml"):
    movers, truth = road_scene(seed=seed)
    rng = np.random.default_rng(100 + seed)
    obs, owner = observe(movers, dropout, rng)
    obs = link(obs)
    g = obs.groupby("track_id")["t_ns"]
    tracks = pd.DataFrame({"track_id": g.min().index, "sensor": "cam", "class": cls,
                           "t_start_ns": g.min().to_numpy(), "t_end_ns": g.max().to_numpy()})
    rules = load_rules(folder("events") / rules_file)
    ev = extract(obs[["track_id", "t_ns", "x_m", "y_m"]], tracks, None, rules)
    comp = composite.recognise(ev, dict(zip(tracks["track_id"], tracks["class"])), rules)
    conv = comp[comp["type"] == "CONVOY"].reset_index(drop=True)
    # scored in mover terms: a linked track is the mover most of its fragments belong to (the
    # linker's own errors are its tests' business; here they only cost what they cost the chain)
    movers_of = lambda tid: {owner[f] for f in tid.split("+")}  # noqa: E731

    def mover_of(tid):
        fr = [owner[f] for f in tid.split("+")]
        return max(set(fr), key=fr.count)

    tr = pd.DataFrame({"type": "CONVOY", "t_start_ns": [t[0] for t in truth], "t_end_ns": [t[1] for t in truth],
                       "track_a": [t[2][0] for t in truth], "track_b": None})
    pred = conv.assign(track_a=conv["track_a"].map(mover_of))
    rep = evaluate(pred, tr, iou=0.5)
    jac = []
    for i, j in zip(rep.matches["pred"], rep.matches["truth"]) if len(rep.matches) else []:
        got = set().union(*(movers_of(m) for m in conv.at[i, "members"]))
        want = set(truth[j][2])
        jac.append(len(got & want) / len(got | want))
    return rep.metrics("CONVOY"), np.array(jac), conv, truth, owner


@pytest.fixture(scope="module", params=[0.0, 0.15, 0.30], ids=["drop0", "drop15", "drop30"])
def result(request):
    m, jac, conv, truth, owner = run(request.param)
    print(f"\nCONVOY dropout {request.param:.0%}: P {m['precision']:.3f} R {m['recall']:.3f} "
          f"Jaccard mean {jac.mean() if len(jac) else float('nan'):.3f} min {jac.min() if len(jac) else float('nan'):.3f} "
          f"(n_truth {m['n_truth']}, n_pred {m['n_pred']})")
    return request.param, m, jac, conv, truth, owner


def test_convoys_are_recognised(result):
    _, m, _, _, _, _ = result
    assert m["n_truth"] >= 10
    assert m["precision"] >= 0.9 and m["recall"] >= 0.9, m


def test_members_are_the_column(result):
    _, m, jac, _, _, _ = result
    assert len(jac) == m["tp"] and len(jac) > 0
    assert jac.min() >= 0.75, jac


def test_leader_first_and_roles(result):
    _, _, _, conv, truth, owner = result
    leaders = {t[2][0] for t in truth}
    first = [owner[conv.at[i, "track_a"].split("+")[0]] for i in range(len(conv))]
    assert np.mean([f in leaders for f in first]) >= 0.9
    for i in range(len(conv)):
        a = conv.at[i, "attrs"]
        assert conv.at[i, "members"][0] == conv.at[i, "track_a"]
        assert a["roles"][0] == "leader" and len(a["roles"]) == len(conv.at[i, "members"])
        assert len(a["support"]) >= 2 and 0 < conv.at[i, "score"] <= 1
        assert {x["track"] for x in a["membership"]} == set(conv.at[i, "members"])


def test_unknown_class_column_is_a_convoy():
    """No class column and none inferred (every track `unknown`), the default rule set: the columns
    at 8-10 m/s are still CONVOYs (CONVOY admits an unknown track in a FOLLOW at >= 4 m/s), the same
    ones as when the tracks are vehicles. (default.toml's FOLLOW reaches 30 s back, so the car 25 s
    behind a following pair makes a column of three too: the precision is the rule set's, not the
    class's.)"""
    m, jac, conv, _, _ = run(0.15, cls="unknown", rules_file="default.toml")
    mv, _, conv_v, _, _ = run(0.15, cls="vehicle", rules_file="default.toml")
    print(f"\nCONVOY, default.toml, dropout 15 %, class unknown: P {m['precision']:.3f} R {m['recall']:.3f} "
          f"(n_pred {m['n_pred']}); class vehicle: P {mv['precision']:.3f} R {mv['recall']:.3f} "
          f"(n_pred {mv['n_pred']})")
    assert m["recall"] >= 0.9 and len(jac) and jac.min() >= 0.75, m
    key = lambda c: sorted(zip(c["t_start_ns"], c["t_end_ns"], c["members"].map(tuple)))  # noqa: E731
    assert key(conv) == key(conv_v)


def test_unknown_walkers_in_file_are_no_convoy():
    """A column of four unknown-class movers at 1.4 m/s follow each other (FOLLOW) but are no
    CONVOY: at walking speed an unknown track is not taken for a vehicle; as vehicles they are."""
    movers = [mover(f"w{j}", "unknown", 2.0 * j, (0.0, 0.0), 0, [("cruise", 60, 1.4)], v0=1.4) for j in range(4)]
    rng = np.random.default_rng(5)
    obs = pd.concat([pd.DataFrame({"track_id": f"cam:{m.track_id}", "t_ns": m.t,
                                   "x_m": m.x + rng.normal(0, 0.1, len(m.t)), "y_m": m.y + rng.normal(0, 0.1, len(m.t))})
                     for m in movers], ignore_index=True)
    obs = obs.sort_values(["track_id", "t_ns"]).reset_index(drop=True)
    g = obs.groupby("track_id")["t_ns"]
    rules = load_rules()
    for cls, n_convoys in (("unknown", 0), ("vehicle", 1)):
        tracks = pd.DataFrame({"track_id": g.min().index, "sensor": "cam", "class": cls,
                               "t_start_ns": g.min().to_numpy(), "t_end_ns": g.max().to_numpy()})
        ev = extract(obs, tracks, None, rules)
        assert (ev["type"] == "FOLLOW").sum() >= 3
        comp = composite.recognise(ev, dict(zip(tracks["track_id"], tracks["class"])), rules)
        assert (comp["type"] == "CONVOY").sum() == n_convoys if len(comp) else n_convoys == 0, cls

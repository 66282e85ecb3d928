"""How far a fitted pair model gets on the walking groups of ETH / UCY (`groups.txt`), held out and not.

Run as a script: python tests/events/group_model.py

GROUP (events/composites.toml) is a rule over ALONGSIDE with two thresholds. This asks whether a
model with more features and fitted weights, as the supervised group detectors in the literature
use, would meet precision and recall >= 0.8 on each sequence, and whether the four sequences'
annotators agree on what a group is. Over every pair of people seen together for >= 4 s
(2.5 Hz frames where both are annotated, obsmat's positions and velocities):
- walk_s: seconds both move (>= 0.5 m/s) within 2 m of each other with velocities within 0.5 m/s;
  stand_s: seconds both are slower than 0.5 m/s within 2 m;
- co_s (seconds seen together), d_med_m (median distance), dv_med (median velocity difference),
  spacing (median, where within 2 m, of the distance over the nearer of the two's nearest
  stranger), share (walk_s + stand_s over co_s).
Printed:
1. the annotation by kind of pair: pairs standing together >= 5 s that never walk together
   (walk_s < 2 s), and pairs walking together >= 4 s: how many the annotators put in one group;
2. a logistic model of those features (log of the times and distances; weights fitted with an L2
   penalty; a pair is a group where its probability >= 0.5), scored on each sequence when fitted
   on the other three (held out) and when fitted on all four (the sequence scored included); the
   pairs it finds, and (", groups") every pair of one connected component of the pairs it finds
   (a group of four walking two by two is one group), precision P and recall R.
docs/events.md (Walking groups) gives the figures and what they mean for GROUP.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import minimize

sys.path.insert(0, str(Path(__file__).resolve().parent))
import realdata as RD  # noqa: E402
from group_errors import raw_frames  # noqa: E402

FRAME_S = 0.4  # obsmat's frames: 2.5 Hz in all four sequences
FEATURES = ("co_s", "walk_s", "stand_s", "d_med_m", "dv_med", "spacing", "share")


def pair_table(name: str) -> pd.DataFrame:
    """One row per pair seen together >= 4 s: FEATURES and `group` (annotated in one group)."""
    raw = raw_frames(name)
    cols = ["f", "id", "x", "y", "vx", "vy", "nn1_m", "nn1_id", "nn2_m"]
    m = raw[cols].merge(raw[cols], on="f", suffixes=("_a", "_b"))
    m = m[m["id_a"] < m["id_b"]]
    d = np.hypot(m["x_a"] - m["x_b"], m["y_a"] - m["y_b"]).to_numpy()
    dv = np.hypot(m["vx_a"] - m["vx_b"], m["vy_a"] - m["vy_b"]).to_numpy()
    sa, sb = np.hypot(m["vx_a"], m["vy_a"]).to_numpy(), np.hypot(m["vx_b"], m["vy_b"]).to_numpy()
    nn_a = np.where(m["nn1_id_a"] == m["id_b"], m["nn2_m_a"], m["nn1_m_a"])
    nn_b = np.where(m["nn1_id_b"] == m["id_a"], m["nn2_m_b"], m["nn1_m_b"])
    near = d <= 2.0
    f = pd.DataFrame({"a": m["id_a"].to_numpy(), "b": m["id_b"].to_numpy(), "d": d, "dv": dv,
                      "walk": near & (dv <= 0.5) & (sa >= 0.5) & (sb >= 0.5), "stand": near & (sa < 0.5) & (sb < 0.5),
                      "spacing": np.where(near, d / np.maximum(np.minimum(nn_a, nn_b), 0.05), np.nan)})
    g = f.groupby(["a", "b"])
    t = pd.DataFrame({"co_s": g.size() * FRAME_S, "walk_s": g["walk"].sum() * FRAME_S,
                      "stand_s": g["stand"].sum() * FRAME_S, "d_med_m": g["d"].median(), "dv_med": g["dv"].median(),
                      "spacing": g["spacing"].median().fillna(10.0)})
    t["share"] = (t["walk_s"] + t["stand_s"]) / t["co_s"]
    t = t[t["co_s"] >= 4.0].reset_index()
    groups = RD.load_groups(RD.CROWDS[name][1], name, set(raw["id"]))
    t["group"] = [p in groups for p in zip(t["a"], t["b"])]
    t["sequence"] = name
    return t


def design(t: pd.DataFrame) -> np.ndarray:
    logged = {"co_s", "walk_s", "stand_s", "d_med_m", "spacing"}
    return np.column_stack([np.log(t[c].to_numpy() + 0.4) if c in logged else t[c].to_numpy() for c in FEATURES])


def fit(x: np.ndarray, y: np.ndarray, l2: float = 1.0):
    """Logistic regression on standardised features: (weights with the intercept first, mean, sd)."""
    mu, sd = x.mean(0), x.std(0) + 1e-9
    z1 = np.column_stack([np.ones(len(x)), (x - mu) / sd])

    def loss(w):
        s = z1 @ w
        grad = z1.T @ (1.0 / (1.0 + np.exp(-s)) - y) + 2 * l2 * np.r_[0.0, w[1:]]
        return (np.logaddexp(0.0, s) - y * s).sum() + l2 * (w[1:] ** 2).sum(), grad

    return minimize(loss, np.zeros(z1.shape[1]), jac=True, method="L-BFGS-B").x, mu, sd


def predict(model, x: np.ndarray) -> np.ndarray:
    w, mu, sd = model
    return np.column_stack([np.ones(len(x)), (x - mu) / sd]) @ w >= 0.0


def components(t: pd.DataFrame, edge: np.ndarray) -> np.ndarray:
    """Per pair of `t`: are the two in one connected component of the graph of `edge` pairs."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    ids, code = np.unique(np.r_[t["a"].to_numpy(), t["b"].to_numpy()], return_inverse=True)
    a, b = code[:len(t)], code[len(t):]
    graph = coo_matrix((np.ones(int(edge.sum())), (a[edge], b[edge])), shape=(len(ids), len(ids)))
    label = connected_components(graph, directed=False)[1]
    return label[a] == label[b]


def annotation_table(t: pd.DataFrame) -> pd.DataFrame:
    kinds = {"stand together >= 5 s, never walk together": (t["stand_s"] >= 5) & (t["walk_s"] < 2),
             "walk together >= 4 s": t["walk_s"] >= 4}
    rows = []
    for seq, s in t.groupby("sequence", sort=False):
        row = {"sequence": seq, "pairs": len(s), "group pairs": int(s["group"].sum())}
        for kind, sel in kinds.items():
            k = s[sel.loc[s.index]]
            row[kind] = f"{int(k['group'].sum())} of {len(k)}"
        rows.append(row)
    return pd.DataFrame(rows)


def model_table(t: pd.DataFrame) -> pd.DataFrame:
    rows = []
    names = list(dict.fromkeys(t["sequence"]))
    every = fit(design(t), t["group"].to_numpy(float))
    for seq in names:
        test, train = t[t["sequence"] == seq], t[t["sequence"] != seq]
        y = test["group"].to_numpy()
        row = {"sequence": seq}
        for how, model in (("held out", fit(design(train), train["group"].to_numpy(float))), ("fitted on it", every)):
            direct = predict(model, design(test))
            for pairs, p in (("", direct), (", groups", components(test, direct))):
                tp = int((p & y).sum())
                row[f"{how}{pairs}: P"] = tp / max(1, int(p.sum()))
                row[f"{how}{pairs}: R"] = tp / max(1, int(y.sum()))
        rows.append(row)
    return pd.DataFrame(rows)


def main() -> int:
    if not RD.DATA.is_dir():
        print(f"the shared data folder {RD.DATA} is not beside the repo", file=sys.stderr)
        return 1
    pd.set_option("display.width", 250)
    t = pd.concat([pair_table(n) for n in RD.CROWDS], ignore_index=True)
    print("Annotated in one group, by kind of pair (pairs seen together >= 4 s)")
    print(annotation_table(t).to_string(index=False))
    print("\nA logistic pair model of " + ", ".join(FEATURES) + " (probability >= 0.5)")
    print(model_table(t).round(2).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    sys.exit(main())

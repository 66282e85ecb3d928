"""The errors of GROUP against groups.txt (ETH / UCY), pair by pair, and their classes.

Run as a script: python tests/events/group_errors.py [sequence ...] [--list]

For every false pair (a GROUP of two people the annotators did not put in one group) and every
missed pair (an annotated pair co-existing >= 4 s with no GROUP), over the frames where both are
annotated (2.5 Hz, positions and velocities as in obsmat):
- d_med_m: their median distance; together: the share of those frames within 2 m with velocities
  within 0.5 m/s; still: the share where both move slower than 0.3 m/s;
- nn_lt_d: the share where some third person is nearer to one of them than they are to each other;
- in_groups: how many of the two are in some annotated group.
Classes of a false pair (first that holds): E an annotated pair co-existing < 4 s (left out of the
truth, counted false); C standing (still >= 0.5); then by the annotation: A neither in any group
and together >= 80 % (a group the annotators did not mark, it seems), D neither, together
50-80 %, B neither, together < 50 %; X the two in two different annotated groups; J one in a
group, the other in none (X and J split at together 50 %). Classes of a missed pair: standing
(still >= 0.4 or one slower than 0.2 m/s), slow (one slower than ALONGSIDE's v_min, 0.5 m/s),
ALONGSIDE but filtered (GROUP's pair_share / spacing_ratio), rarely close (d_med > 2 m or together
< 30 %), velocities differ (dv > 0.4 m/s or headings > 20 deg), short (co-visible < 6 s), other.
docs/events.md (Walking groups) gives the counts.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
import realdata as RD  # noqa: E402


def raw_frames(name: str) -> pd.DataFrame:
    """obsmat rows (frame, track id, x, y, vx, vy) with each row's nearest and second nearest other
    person in that frame (nn1_m, nn1_id, nn2_m)."""
    obsmat, _, _ = RD.CROWDS[name]
    a = np.loadtxt(obsmat)
    r = pd.DataFrame({"f": a[:, 0].astype(np.int64), "id": [f"{name}:{int(p):04d}" for p in a[:, 1]],
                      "x": a[:, 2], "y": a[:, 4], "vx": a[:, 5], "vy": a[:, 7]})
    r = r.drop_duplicates(["id", "f"]).reset_index(drop=True)
    r["row"] = np.arange(len(r))
    m = r[["f", "row", "x", "y", "id"]].merge(r[["f", "row", "x", "y", "id"]], on="f", suffixes=("", "_o"))
    m = m[m["row"] != m["row_o"]]
    m["dd"] = np.hypot(m["x"] - m["x_o"], m["y"] - m["y_o"])
    m = m.sort_values(["row", "dd"], kind="stable")
    rank = m.groupby("row").cumcount()
    one, two = m[rank == 0].set_index("row"), m[rank == 1].set_index("row")
    r["nn1_m"] = one["dd"].reindex(r["row"]).to_numpy()
    r["nn1_id"] = one["id_o"].reindex(r["row"]).to_numpy()
    r["nn2_m"] = two["dd"].reindex(r["row"]).to_numpy()
    return r.fillna({"nn1_m": np.inf, "nn2_m": np.inf})


def pair_features(raw: pd.DataFrame, pairs: list) -> pd.DataFrame:
    """Per pair (p, q): the figures of the module docstring over the frames where both are seen."""
    if not pairs:
        return pd.DataFrame()
    P = pd.DataFrame(pairs, columns=["p", "q"])
    P["pair"] = np.arange(len(P))
    a = P.merge(raw, left_on="p", right_on="id")
    m = a.merge(raw, left_on=["q", "f"], right_on=["id", "f"], suffixes=("_a", "_b"))
    d = np.hypot(m["x_a"] - m["x_b"], m["y_a"] - m["y_b"])
    dv = np.hypot(m["vx_a"] - m["vx_b"], m["vy_a"] - m["vy_b"])
    spa, spb = np.hypot(m["vx_a"], m["vy_a"]), np.hypot(m["vx_b"], m["vy_b"])
    turn = np.arctan2(m["vy_a"], m["vx_a"]) - np.arctan2(m["vy_b"], m["vx_b"])
    ang = np.degrees(np.abs(np.angle(np.exp(1j * turn))))  # heading difference, 0-180 deg
    nn_a = np.where(m["nn1_id_a"] == m["q"], m["nn2_m_a"], m["nn1_m_a"])
    nn_b = np.where(m["nn1_id_b"] == m["p"], m["nn2_m_b"], m["nn1_m_b"])
    f = pd.DataFrame({"pair": m["pair"], "d": d, "together": (d <= 2.0) & (dv <= 0.5),
                      "still": (spa < 0.3) & (spb < 0.3), "spa": spa, "spb": spb, "dv": dv, "ang": ang,
                      "nn_lt_d": np.minimum(nn_a, nn_b) < d})
    g = f.groupby("pair")
    out = pd.DataFrame({"co_visible_s": g.size() * 0.4, "d_med_m": g["d"].median(), "together": g["together"].mean(),
                        "still": g["still"].mean(), "speed_a": g["spa"].median(), "speed_b": g["spb"].median(),
                        "dv_med": g["dv"].median(), "heading_diff_deg": g["ang"].median(),
                        "nn_lt_d": g["nn_lt_d"].mean()})
    return P.join(out, on="pair").drop(columns="pair")


def fp_class(r) -> str:
    if r.annotated and not r.coexist_4s:
        return "E annotated, co-existing < 4 s"
    if r.still >= 0.5:
        return "C standing"
    half = ">= 50 %" if r.together >= 0.5 else "< 50 %"
    if r.in_groups == 0:
        return ("A neither annotated, together >= 80 %" if r.together >= 0.8 else
                "B neither annotated, together < 50 %" if r.together < 0.5 else "D neither annotated, together 50-80 %")
    return ("X two annotated groups, together " if r.in_groups == 2 else "J one in a group, together ") + half


def fn_class(r) -> str:
    if r.still >= 0.4 or min(r.speed_a, r.speed_b) < 0.2:
        return "standing"
    if min(r.speed_a, r.speed_b) < 0.5:
        return "slow (< v_min 0.5 m/s)"
    if r.alongside:
        return "ALONGSIDE, filtered by pair_share / spacing_ratio"
    if r.d_med_m > 2.0 or r.together < 0.3:
        return "rarely close"
    if r.dv_med > 0.4 or r.heading_diff_deg > 20:
        return "velocities differ"
    if r.co_visible_s < 6:
        return "short"
    return "other"


def errors(name: str):
    """(false pairs, missed pairs) of GROUP on one sequence, whole tracks, with features and class."""
    from iu_tracks.events import composite
    from iu_tracks.events.engine import extract
    from iu_tracks.events.rules import load_rules

    rules = load_rules()
    obsmat, groups, fps = RD.CROWDS[name]
    obs, tracks = RD.load_obsmat(obsmat, fps, name)
    known = set(tracks["track_id"])
    annotated = RD.load_groups(groups, name, known)
    co = RD.coexisting_pairs(tracks, 4.0)
    truth = annotated & co
    ev = extract(obs, tracks, None, rules)
    got = composite.recognise(ev, dict(zip(tracks["track_id"], tracks["class"])), rules)
    g = got[got["type"] == "GROUP"]
    pred = {tuple(sorted(p)) for p in zip(g["track_a"], g["track_b"])}
    al = ev[ev["type"] == "ALONGSIDE"]
    along = {tuple(sorted(p)) for p in zip(al["track_a"], al["track_b"])}
    member = pd.Series([x for p in annotated for x in p]).value_counts()
    raw = raw_frames(name)
    fp = pair_features(raw, sorted(pred - truth))
    fn = pair_features(raw, sorted(truth - pred))
    for t in (fp, fn):
        if len(t):
            t["in_groups"] = t["p"].map(member).notna().astype(int) + t["q"].map(member).notna().astype(int)
            t["annotated"] = [p in annotated for p in zip(t["p"], t["q"])]
            t["coexist_4s"] = [p in co for p in zip(t["p"], t["q"])]
            t["alongside"] = [p in along for p in zip(t["p"], t["q"])]
    if len(fp):
        fp["class"] = [fp_class(r) for r in fp.itertuples()]
    if len(fn):
        fn["class"] = [fn_class(r) for r in fn.itertuples()]
    return fp, fn


def main(argv) -> int:
    pd.set_option("display.width", 250)
    pd.set_option("display.max_rows", 1000)
    if not RD.DATA.is_dir():
        print(f"the shared data folder {RD.DATA} is not beside the repo", file=sys.stderr)
        return 1
    names = [a for a in argv if not a.startswith("--")] or list(RD.CROWDS)
    fps, fns = [], []
    for name in names:
        fp, fn = errors(name)
        fp["sequence"], fn["sequence"] = name, name
        fps.append(fp)
        fns.append(fn)
        if "--list" in argv:
            print(f"\n{name}: false pairs\n" + fp.round(2).to_string(index=False))
            print(f"\n{name}: missed pairs\n" + fn.round(2).to_string(index=False))
    fp, fn = pd.concat(fps), pd.concat(fns)
    for what, df in (("false", fp), ("missed", fn)):
        table = pd.crosstab(df["class"], df["sequence"], margins=True).to_string() if "class" in df and len(df) else "none"
        print(f"\n{what} pairs by class\n" + table)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    sys.exit(main(sys.argv[1:]))

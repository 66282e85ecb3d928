"""Chains (CONVOY, `kind = "chain"`): FOLLOW events that share a track within `max_gap_s` of each
other are joined (a pandas self-join on the actors, then connected components); each component is
a candidate column, whose members are ordered by their depth behind the leader; the column is a
CONVOY while at least `min_members` consecutive positions are linked, breaks up to `max_gap_s`
bridged, for at least `t_min_s` (`composite.recognise` calls `chain`)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..numeric import components
from ..timetext import iso_ns
from .composite_rules import Composite

NS = 1_000_000_000
TICK_NS = NS // 2  # time step of a chain's membership timeline


def iso(ns: int) -> str:
    return iso_ns(ns, "ms")


def chain(pre, c: Composite) -> pd.DataFrame:
    """The chains of `c` over the prepared frame (composite._Prepared)."""
    from .composite import support_ids

    rows_f = pre.rows(c.relation)
    ok_a, ok_b = pre.class_ok(pre.a[rows_f], c.classes), pre.class_ok(pre.b[rows_f], c.classes)
    if c.classes and np.isfinite(c.unknown_v_min_mps):
        # an `unknown` track (no class given, none inferred) is a member in a link at the members' speeds
        unk = lambda code: (code >= 0) & (pre.cls[np.maximum(code, 0)] == "unknown")  # noqa: E731
        may = ~(ok_a & ok_b) & (unk(pre.a[rows_f]) | unk(pre.b[rows_f]))
        if may.any():
            fast = np.zeros(len(rows_f), bool)
            sp = np.array([(a or {}).get("speed_mean_mps", np.nan) for a in pre.ev["attrs"].iloc[rows_f[may]]],
                          dtype=np.float64)
            fast[may] = sp >= c.unknown_v_min_mps
            ok_a |= fast & unk(pre.a[rows_f])
            ok_b |= fast & unk(pre.b[rows_f])
    rows_f = rows_f[ok_a & ok_b & (pre.b[rows_f] >= 0)]
    if len(rows_f) < c.min_members - 1:
        return pd.DataFrame()
    n = len(rows_f)
    gap = int(c.max_gap_s * NS)
    t0, t1 = pre.t0[rows_f], pre.t1[rows_f]
    fa, fb = pre.a[rows_f], pre.b[rows_f]
    # links: two FOLLOWs sharing a track (either side), their intervals within max_gap
    side = pd.DataFrame({"i": np.r_[np.arange(n), np.arange(n)], "track": np.r_[fa, fb]})
    pairs = side.merge(side, on="track")
    i, j = pairs["i_x"].to_numpy(), pairs["i_y"].to_numpy()
    keep = (i < j) & (t0[j] <= t1[i] + gap) & (t0[i] <= t1[j] + gap)
    i, j = i[keep], j[keep]
    label = components(i, j, n)
    ncomp = int(label.max()) + 1
    sizes = np.bincount(label, minlength=ncomp)
    rows = []
    big = np.flatnonzero(sizes >= c.min_members - 1)
    in_big = np.isin(label, big)
    cand = np.flatnonzero(in_big)
    cand = cand[np.argsort(label[cand], kind="stable")]
    cuts = np.searchsorted(label[cand], big)
    for q, comp in enumerate(big):  # a loop over candidate columns (few)
        idx = cand[cuts[q]:cuts[q + 1] if q + 1 < len(cuts) else len(cand)]
        for r in _chain_episodes(pre.names[fa[idx]], pre.names[fb[idx]], t0[idx], t1[idx], c):
            r["_support"] = idx[r["_support"]]
            rows.append(r)
    if not rows:
        return pd.DataFrame()
    used = np.unique(np.concatenate([r["_support"] for r in rows]))
    sid = np.empty(n, dtype=object)
    sid[used] = support_ids(pre.ev, rows_f[used])  # ids of the supporting events only, at once
    for r in rows:  # a loop over recognised episodes
        k = r.pop("_support")
        o = np.lexsort((sid[k].astype(str), t0[k]))  # in time order, whatever the input's order
        r["attrs"]["support"] = [str(x) for x in sid[k][o]]
    return pd.DataFrame(rows)


def _depths(a: np.ndarray, b: np.ndarray) -> dict:
    """Depth of each track behind the column's head: 0 for tracks that follow nobody here."""
    lead = {}
    for x, y in zip(a, b):
        lead.setdefault(x, set()).add(y)
    tracks = set(a) | set(b)
    depth = {t: 0 for t in tracks if t not in lead}
    frontier = list(depth)
    followers = {}
    for x, y in zip(a, b):
        followers.setdefault(y, set()).add(x)
    while frontier:
        nxt = []
        for t in frontier:
            for x in followers.get(t, ()):
                if x not in depth:
                    depth[x] = depth[t] + 1
                    nxt.append(x)
        frontier = nxt
    for t in tracks:  # a cycle (overtaking back and forth): place it after its leaders
        depth.setdefault(t, 1 + min((depth.get(y, 0) for y in lead.get(t, ())), default=0))
    return depth


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index runs where mask is true."""
    m = np.r_[False, mask, False].astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _chain_episodes(a: np.ndarray, b: np.ndarray, t0: np.ndarray, t1: np.ndarray, c: Composite) -> list[dict]:
    depth = _depths(a, b)
    gap = int(c.max_gap_s * NS)
    base = t0.min() // TICK_NS
    k0 = t0 // TICK_NS - base
    k1 = t1 // TICK_NS - base
    K = int(k1.max() + 2)
    # per track, the ticks where it takes part in a FOLLOW of this component (as either side):
    # tracks of one column are distinct vehicles at any instant (a mover's fragments do not
    # overlap in time), so their count is the column's length
    names, code = np.unique(np.r_[a, b].astype(str), return_inverse=True)
    ca, cb = code[: len(a)], code[len(a):]
    diff = np.zeros((len(names), K + 1), np.int32)
    for cc in (ca, cb):
        np.add.at(diff, (cc, k0), 1)
        np.add.at(diff, (cc, k1 + 1), -1)
    n_s = (np.cumsum(diff, axis=1)[:, :K] > 0).sum(axis=0)
    runs = _runs(n_s >= c.min_members)
    # breaks of up to max_gap (a member lost, a fragment not yet tied back) do not end the convoy
    merged = []
    for s, e in runs:
        if merged and (s - merged[-1][1]) * TICK_NS <= gap:
            merged[-1] = (merged[-1][0], e)
        else:
            merged.append((s, e))
    out = []
    for s2, e2 in merged:
        ts, te = (base + s2) * TICK_NS, (base + e2) * TICK_NS
        ts = max(ts, int(t0.min()))
        te = min(te, int(t1.max()))
        if te - ts < c.t_min_s * NS:
            continue
        inside = (t0 <= te) & (t1 >= ts)
        mem = {}
        for x, y, p, q in zip(a[inside], b[inside], t0[inside], t1[inside]):
            for tr, dp in ((x, depth[x]), (y, depth[y])):
                lo, hi = mem.get(tr, (p, q, dp))[:2]
                mem[tr] = (min(lo, p), max(hi, q), dp)
        order = sorted(mem, key=lambda t: (mem[t][2], mem[t][0], t))
        heads = [t for t in order if mem[t][2] == 0]
        leader = max(heads, key=lambda t: (min(mem[t][1], te) - max(mem[t][0], ts), t)) if heads else order[0]
        order.remove(leader)
        order.insert(0, leader)
        joined = [{"track": t, "joined": iso(max(mem[t][0], ts)), "left": iso(min(mem[t][1], te)),
                   "position": int(mem[t][2])} for t in order]
        score = float(np.mean(n_s[s2:e2] >= c.min_members))  # the share of the episode held without a break
        out.append({
            "type": c.type, "t_start_ns": int(ts), "t_end_ns": int(te), "track_a": leader, "track_b": None,
            "object": None, "members": order, "score": score,
            "attrs": {"n_members": len(order), "max_column": int(n_s[s2:e2].max()),
                      "duration_s": (te - ts) / NS, "membership": joined,
                      "roles": ["leader"] + ["follower"] * (len(order) - 1)},
            "_support": np.flatnonzero(inside),
        })
    return out

"""Groups of associated tracks (iu_tracks.site.worldlines): the connected groups of the links,
each group's class, first and last states, and its site track's name."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..numeric import components


def connected_groups(tracks: pd.Index, links: pd.DataFrame) -> np.ndarray:
    """Connected-group label of each track given links (track_a, track_b)."""
    pos = pd.Series(np.arange(len(tracks)), index=tracks)
    n = len(tracks)
    if links.empty:
        return np.arange(n)
    ia, ib = pos.loc[links["track_a"]].to_numpy(), pos.loc[links["track_b"]].to_numpy()
    return components(ia, ib, n)


def group_classes(sp: pd.DataFrame) -> pd.Series:
    """Per group g: its members' most common known class (column cls), else 'unknown' (ties: the
    first class by name). By integer codes of the groups and classes, not a groupby of strings."""
    gv = sp["g"].to_numpy()
    gcode, gu = pd.factorize(gv)  # (in order of first appearance: sp["g"].unique())
    ccode, cu = pd.factorize(sp["cls"], sort=True)  # (code order = name order; NaN: -1)
    out = pd.Series("unknown", index=pd.Index(gu), dtype=object)
    cu = pd.Index(cu)
    known = (ccode >= 0) & (ccode != (cu.get_loc("unknown") if "unknown" in cu else -1))
    if not known.any():
        return out
    nc = len(cu)
    n = np.bincount(gcode[known] * nc + ccode[known], minlength=len(gu) * nc).reshape(len(gu), nc)
    has = n.max(axis=1) > 0
    best = np.argmax(n, axis=1)  # the first of the most common: the least name
    out.iloc[np.flatnonzero(has)] = np.asarray(cu, dtype=object)[best[has]]
    return out


def group_ends(spans: pd.DataFrame, group: np.ndarray) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per overlap group: its first member's start state and its last member's end state."""
    sp = spans.assign(g=group)
    track = sp["track"].to_numpy()

    def pick(t: str, last: bool) -> pd.DataFrame:  # per g, the first (last) row by (t, track), in that order
        order = np.lexsort((track, sp[t].to_numpy()))
        g = group[order]
        if last:
            _, at = np.unique(g[::-1], return_index=True)
            at = len(g) - 1 - at
        else:
            _, at = np.unique(g, return_index=True)
        return sp.iloc[order[np.sort(at)]]

    first, last = pick("t0", False), pick("t1", True)
    cls = group_classes(sp)
    return (first.assign(gcls=first["g"].map(cls).to_numpy()), last.assign(gcls=last["g"].map(cls).to_numpy()))


def site_track_names(members: pd.DataFrame) -> pd.Series:
    """Per group g: its members' ids (column track) joined with '|' in order of first appearance
    (column first_ns, ties by id); a group of one keeps its member's id."""
    m = members.sort_values(["g", "first_ns", "track"])
    start, end = group_bounds(m["g"].to_numpy())
    track = m["track"].tolist()
    return pd.Series(["|".join(track[a:b]) for a, b in zip(start, end)], dtype=m["track"].dtype, name="track",
                     index=pd.Index(m["g"].to_numpy()[start], name="g"))


def group_bounds(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(start, end) row of each run of equal values of `g` (sorted): slices, not a groupby of
    Python functions (pandas makes a Series of every group for those)."""
    start = np.flatnonzero(np.r_[True, g[1:] != g[:-1]]) if len(g) else np.zeros(0, np.intp)
    return start, np.r_[start[1:], len(g)].astype(np.intp)

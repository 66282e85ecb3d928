"""Predicates on the actors' tracks over an interval (`[[composite.X.tracks]]`), vectorised over
the candidate rows of a pattern.

```toml
[[composite.X.tracks]]
test = "distance"          # the two roles' foot points within [min_m, max_m] ...
a = "person"
b = "vehicle"
max_m = 3.0
share = 0.8                # ... for at least this share of the samples of a in the interval
during = "stop"            # a bound event's interval (default: the composite's)
[[composite.X.tracks]]
test = "speed"             # the role's speed within [min_mps, max_mps] for `share` of its samples
role = "person"
max_mps = 0.5
[[composite.X.tracks]]
test = "class_source"      # or "class": the role's track's class (source) is one of these
role = "person"
values = ["input"]
```

The samples come from `TrackData` (the store's observations, read for the candidates' tracks
only); a distance takes b's sample nearest in time to each of a's, within 1 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..errors import ConfigError
from ..textfiles import table_array
from . import arrays as A

NS = 1_000_000_000
TESTS = ("distance", "speed", "class", "class_source")
KEYS = ("test", "role", "a", "b", "min_m", "max_m", "min_mps", "max_mps", "share", "during", "values")
NEAREST_NS = NS  # b's sample nearest in time to a's counts within this


@dataclass(frozen=True)
class TrackTest:
    test: str
    a: str
    b: str | None = None
    lo: float = 0.0
    hi: float = math.inf
    share: float = 1.0
    during: str | None = None
    values: tuple = ()


def parse_tracks(raw, where: str, num, roles, labels) -> tuple:
    if raw is None:
        return ()
    out = []
    for w, d in table_array(raw, f"{where} tracks", KEYS, "[[...tracks]]"):
        test = d.get("test")
        if test not in TESTS:
            raise ConfigError(f"{w} test: expected one of {', '.join(TESTS)}, got {test!r}")
        need = ("a", "b") if test == "distance" else ("role",)
        for k in need:
            if d.get(k) not in roles:
                raise ConfigError(f"{w} {k}: expected one of the roles {', '.join(roles)}, got {d.get(k)!r}")
        unit = {"distance": ("min_m", "max_m"), "speed": ("min_mps", "max_mps")}.get(test, ())
        allowed = set(need) | set(unit) | {"test"} | ({"values"} if test in ("class", "class_source") else {"share", "during"})
        extra = [k for k in d if k not in allowed]
        if extra:
            raise ConfigError(f"{w} {extra[0]}: not a key of test = {test!r} (its keys: {', '.join(sorted(allowed))})")
        if test in ("class", "class_source"):
            v = d.get("values")
            if not (isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
                raise ConfigError(f"{w} values: expected a list of names, e.g. [\"person\"], got {v!r}")
            out.append(TrackTest(test, d["role"], values=tuple(v)))
            continue
        lo, hi = num(d, unit[0], w, 0.0), num(d, unit[1], w, math.inf)
        if lo > hi:
            raise ConfigError(f"{w}: {unit[0]} = {lo:g} must be <= {unit[1]} = {hi:g}")
        share = num(d, "share", w, 1.0)
        if share > 1:
            raise ConfigError(f"{w} share: expected a fraction in [0, 1], got {share!r}")
        during = d.get("during")
        if during is not None and during not in labels:
            raise ConfigError(f"{w} during: expected a bound event's label ({', '.join(labels)}), got {during!r}")
        a, b = (d["a"], d["b"]) if test == "distance" else (d["role"], None)
        out.append(TrackTest(test, a, b, lo, hi, share, during))
    return tuple(out)


class TrackData:
    """Observations (track_id, t_ns, x_m, y_m, speed_mps) and per-track class / class_source."""

    def __init__(self, read, info: pd.DataFrame):
        self._read, self.info = read, info.set_index("track_id") if len(info) else info

    @classmethod
    def from_frames(cls, obs: pd.DataFrame, tracks: pd.DataFrame):
        def read(ids, lo, hi):
            m = obs["track_id"].isin(ids) & (obs["t_ns"] >= lo) & (obs["t_ns"] <= hi)
            return obs.loc[m, ["track_id", "t_ns", "x_m", "y_m", "speed_mps"]]
        return cls(read, tracks)

    def obs(self, ids, lo, hi) -> pd.DataFrame:
        return self._read(list(ids), int(lo), int(hi))


def track_mask(tests, names: np.ndarray, role_track: dict, spans: dict, ok: np.ndarray, classes, data) -> np.ndarray:
    """Per candidate row: every test holds (rows already failed stay failed)."""
    ok = ok.copy()
    for t in tests:
        if not ok.any():
            break
        rows = np.flatnonzero(ok)
        ca = role_track[t.a][rows]
        if t.test in ("class", "class_source"):
            col = "class" if t.test == "class" else "class_source"
            if t.test == "class":
                vals = np.array([classes.get(n) for n in names[np.maximum(ca, 0)]], dtype=object)
            elif data is None or col not in getattr(data.info, "columns", ()):
                vals = np.full(len(rows), None, dtype=object)
            else:
                vals = data.info[col].reindex(names[np.maximum(ca, 0)]).to_numpy(object)
            ok[rows] = np.isin(vals, list(t.values)) & (ca >= 0)
            continue
        if data is None:
            ok[rows] = False
            continue
        t0, t1 = spans[t.during or ""]
        ok[rows] = _share(t, names, ca, role_track[t.b][rows] if t.b else None, t0[rows], t1[rows], data)
    return ok


def _share(t, names, ca, cb, t0, t1, data) -> np.ndarray:
    good = np.isfinite(t0) & np.isfinite(t1) & (ca >= 0) & ((cb >= 0) if cb is not None else True)
    out = np.zeros(len(ca), bool)
    if not good.any():
        return out
    t0, t1 = np.nan_to_num(t0).astype(np.int64), np.nan_to_num(t1).astype(np.int64)
    codes = np.unique(np.r_[ca[good], cb[good] if cb is not None else []].astype(np.int64))
    obs = data.obs(names[codes], t0[good].min() - NEAREST_NS, t1[good].max() + NEAREST_NS)
    if not len(obs):
        return out
    lut = {n: i for i, n in enumerate(names)}
    oc = np.array([lut.get(x, -1) for x in obs["track_id"].to_numpy(object)], np.int64)
    ot = obs["t_ns"].to_numpy(np.int64)
    order = np.lexsort((ot, oc))
    oc, ot = oc[order], ot[order]
    base = ot.min()
    key = (oc << 42) + (ot - base) // 1000  # track code, then microseconds from the first sample
    kq = lambda c, t: (c << 42) + (t - base) // 1000  # noqa: E731
    j = np.flatnonzero(good)
    lo = np.searchsorted(key, kq(ca[j], np.maximum(t0[j], base)), "left")
    hi = np.searchsorted(key, kq(ca[j], np.maximum(t1[j], base)), "right")
    owner, idx = A.expand_ranges(lo, np.maximum(hi - lo, 0))
    if t.test == "speed":
        v = obs["speed_mps"].to_numpy(np.float64)[order][idx]
        hit = (v >= t.lo) & (v <= t.hi)
    else:
        x, y = obs["x_m"].to_numpy(np.float64)[order], obs["y_m"].to_numpy(np.float64)[order]
        cbo = cb[j][owner]
        k = np.searchsorted(key, kq(cbo, ot[idx]))
        best = np.full(len(idx), -1, np.int64)
        gap = np.full(len(idx), np.iinfo(np.int64).max)
        for cand in (k - 1, k):  # b's samples just before and after a's time
            cc = np.clip(cand, 0, len(key) - 1)
            same = (oc[cc] == cbo) & (cand >= 0) & (cand < len(key))
            dt = np.where(same, np.abs(ot[cc] - ot[idx]), np.iinfo(np.int64).max)
            better = dt < gap
            best, gap = np.where(better, cc, best), np.where(better, dt, gap)
        d = np.hypot(x[idx] - x[np.maximum(best, 0)], y[idx] - y[np.maximum(best, 0)])
        hit = (best >= 0) & (gap <= NEAREST_NS) & (d >= t.lo) & (d <= t.hi)
    n = np.bincount(owner, minlength=len(j))
    h = np.bincount(owner, weights=hit.astype(np.float64), minlength=len(j))
    with np.errstate(invalid="ignore", divide="ignore"):
        out[j] = (n > 0) & (h / np.maximum(n, 1) >= t.share - 1e-12)
    return out


def from_store(con) -> TrackData:
    """Samples read from the store's observations (linked ids), for the tracks a test asks about."""
    def read(ids, lo, hi):
        return con.execute("""
            SELECT COALESCE(tr.linked_id, o.track_id) AS track_id, epoch_ns(o.t) AS t_ns, o.x_m, o.y_m, o.speed_mps
            FROM observations o JOIN tracks tr ON tr.track_id = o.track_id
            WHERE list_contains(?, COALESCE(tr.linked_id, o.track_id)) AND epoch_ns(o.t) BETWEEN ? AND ?
              AND o.x_m IS NOT NULL AND o.y_m IS NOT NULL""", [list(ids), lo, hi]).fetch_df()
    info = con.execute("""SELECT COALESCE(linked_id, track_id) AS track_id, mode(class_source) AS class_source
                          FROM tracks GROUP BY 1""").fetch_df()
    return TrackData(read, info)

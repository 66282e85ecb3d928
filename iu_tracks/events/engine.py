"""The event engine: observations + tracks + site objects -> primitive events, pure and columnar.

`extract(obs, tracks, objects, rules)` reads nothing and writes nothing. The motion of each track
is re-estimated here from its positions over a centred time window (`motion.window_s`), so the
engine is robust to position noise whatever the smoothed columns hold; every event type is then
a few vectorised passes (hysteresis, runs, merges) over flat arrays sorted by (track, t_ns).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..errors import InputError
from . import arrays as A
from .rules import RuleSet

EVENT_COLUMNS = ["type", "t_start_ns", "t_end_ns", "track_a", "track_b", "object", "members", "attrs", "score"]
OBS_COLUMNS = ["track_id", "t_ns", "x_m", "y_m"]
TRACK_COLUMNS = ["track_id", "sensor", "class", "t_start_ns", "t_end_ns"]


@dataclass
class Batch:
    """One extraction's tracks as flat arrays (samples sorted by track, then time) + motion."""

    t: np.ndarray            # int64 ns
    x: np.ndarray            # float64 m: smoothed where finite, else raw
    y: np.ndarray
    code: np.ndarray         # track code per sample
    track_start: np.ndarray  # bool: first sample of a track
    first: np.ndarray        # per track: index of its first / last sample
    last: np.ndarray
    track_ids: np.ndarray    # per track (object array of str)
    sensor: np.ndarray
    cls: np.ndarray
    t_start_ns: np.ndarray   # per track: true extent (the track may go on beyond the samples given)
    t_end_ns: np.ndarray
    profile: np.ndarray      # per track: index into `profiles`
    profiles: list           # (sensor, class)
    rules: RuleSet
    motion: dict = field(default_factory=dict)
    _cache: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def n_tracks(self) -> int:
        return len(self.track_ids)

    def params(self, section: str, profile: int):
        s, c = self.profiles[profile]
        return self.rules.params(section, s, c)

    def track_param(self, section: str, name: str) -> np.ndarray:
        """The parameter per track (overrides by sensor and class applied)."""
        key = (section, name)
        if key not in self._cache:
            per_profile = np.array([getattr(self.params(section, p), name) for p in range(len(self.profiles))],
                                   dtype=np.float64)
            self._cache[key] = per_profile[self.profile] if len(self.profile) else np.zeros(0)
        return self._cache[key]

    def sample_param(self, section: str, name: str) -> np.ndarray:
        """The parameter per sample, or a scalar when no override changes it."""
        tp = self.track_param(section, name)
        if len(tp) and np.all(tp == tp[0]):
            return tp[0]
        return tp[self.code]

    def track_enabled(self, section: str) -> np.ndarray:
        """Per track: the section is enabled for it and its class is among the section's classes."""
        key = (section, "__enabled")
        if key not in self._cache:
            ok = []
            for p in range(len(self.profiles)):
                prm = self.params(section, p)
                ok.append(bool(prm.enabled) and (not prm.classes or self.profiles[p][1] in prm.classes))
            ok = np.array(ok, dtype=bool)
            self._cache[key] = ok[self.profile] if len(self.profile) else np.zeros(0, bool)
        return self._cache[key]


class Events:
    """Accumulates events as columns; `frame()` makes the engine's output DataFrame."""

    def __init__(self, batch: Batch):
        self.batch = batch
        self.parts: list[dict] = []

    def add(self, type_: str, t0, t1, a, b=None, obj=None, attrs=None, score=None) -> None:
        t0 = np.asarray(t0, np.int64)
        n = len(t0)
        if n == 0:
            return
        self.parts.append({
            "type": type_, "t0": t0, "t1": np.asarray(t1, np.int64), "a": np.asarray(a, np.int64),
            "b": np.full(n, -1, np.int64) if b is None else np.asarray(b, np.int64),
            "obj": [None] * n if obj is None else list(obj),
            "attrs": attrs if attrs is not None else [{} for _ in range(n)],
            "score": np.ones(n) if score is None else np.clip(np.asarray(score, np.float64), 0.0, 1.0),
        })

    def frame(self) -> pd.DataFrame:
        if not self.parts:
            return empty_events()
        ids = self.batch.track_ids
        cat = lambda key: np.concatenate([p[key] for p in self.parts])  # noqa: E731
        types = np.concatenate([np.full(len(p["t0"]), p["type"], dtype=object) for p in self.parts])
        t0, t1, a_code, b_code, score = cat("t0"), cat("t1"), cat("a"), cat("b"), cat("score")
        obj = np.array([o for p in self.parts for o in p["obj"]], dtype=object)
        attrs = np.array([None] * len(t0), dtype=object)
        attrs[:] = [x for p in self.parts for x in p["attrs"]]
        a = ids[a_code]
        b = np.where(b_code >= 0, ids[np.maximum(b_code, 0)], None)
        order = np.lexsort((a.astype(str), types.astype(str), t0))
        a, b = a[order], b[order]
        members = np.empty(len(order), dtype=object)
        members[:] = [[x] if y is None else [x, y] for x, y in zip(a, b)]
        df = pd.DataFrame({
            "type": pd.Series(types[order], dtype=object), "t_start_ns": t0[order], "t_end_ns": t1[order],
            "track_a": pd.Series(a, dtype=object), "track_b": pd.Series(b, dtype=object),
            "object": pd.Series(obj[order], dtype=object), "members": pd.Series(members, dtype=object),
            "attrs": pd.Series(attrs[order], dtype=object), "score": score[order],
        })
        return df[EVENT_COLUMNS]


def empty_events() -> pd.DataFrame:
    return pd.DataFrame({
        "type": pd.Series([], dtype=object), "t_start_ns": pd.Series([], dtype=np.int64),
        "t_end_ns": pd.Series([], dtype=np.int64), "track_a": pd.Series([], dtype=object),
        "track_b": pd.Series([], dtype=object), "object": pd.Series([], dtype=object),
        "members": pd.Series([], dtype=object), "attrs": pd.Series([], dtype=object),
        "score": pd.Series([], dtype=np.float64),
    })


def _column(df: pd.DataFrame, name: str, what: str) -> pd.Series:
    if name not in df.columns:
        raise InputError(f"{what} has no column {name!r}; it has {', '.join(map(str, df.columns))}")
    return df[name]


def prepare(obs: pd.DataFrame, tracks: pd.DataFrame, rules: RuleSet) -> Batch:
    """Check the inputs and lay the samples out as flat arrays; estimate motion."""
    for c in OBS_COLUMNS:
        _column(obs, c, "obs")
    for c in TRACK_COLUMNS:
        _column(tracks, c, "tracks")
    tid = obs["track_id"].to_numpy(dtype=object)
    t = obs["t_ns"].to_numpy(dtype=np.int64)
    n = len(t)
    tstart = A.group_starts(tid)
    first = np.flatnonzero(tstart)
    ids = tid[first]
    if len(ids) > 1 and not np.all(ids[1:] > ids[:-1]):
        raise InputError("obs must be sorted by (track_id, t_ns): track ids are not in increasing order")
    code = A.group_ids(tstart)
    if n > 1:
        back = np.flatnonzero((np.diff(t) < 0) & ~tstart[1:])
        if len(back):
            i = back[0] + 1
            raise InputError(f"obs must be sorted by (track_id, t_ns): track {tid[i]!r} goes back in time at row {i}")
    last = np.r_[first[1:] - 1, n - 1] if n else first

    x = _position(obs, "x_smooth_m", "x_m")
    y = _position(obs, "y_smooth_m", "y_m")
    bad = ~(np.isfinite(x) & np.isfinite(y))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"obs row {i} (track {tid[i]!r}, t_ns {t[i]}) has no finite position (x_m, y_m); "
                         f"{int(bad.sum())} such rows: drop or repair them before extraction")

    tr = tracks.drop_duplicates("track_id").set_index("track_id")
    missing = pd.Index(ids).difference(tr.index)
    if len(missing):
        raise InputError(f"{len(missing)} track(s) of obs are not in tracks, e.g. {missing[0]!r}")
    tr = tr.loc[ids]
    sensor = tr["sensor"].astype(object).to_numpy()
    cls = tr["class"].astype(object).where(tr["class"].notna(), "unknown").to_numpy()
    prof_keys = list(zip(sensor, cls))
    profiles = sorted(set(prof_keys), key=lambda k: (str(k[0]), str(k[1])))
    pindex = {k: i for i, k in enumerate(profiles)}
    profile = np.array([pindex[k] for k in prof_keys], dtype=np.int64)

    b = Batch(t=t, x=x, y=y, code=code, track_start=tstart, first=first, last=last, track_ids=ids,
              sensor=sensor, cls=cls, t_start_ns=tr["t_start_ns"].to_numpy(np.int64),
              t_end_ns=tr["t_end_ns"].to_numpy(np.int64), profile=profile, profiles=profiles, rules=rules)
    b.motion = estimate_motion(b)
    return b


def _position(obs: pd.DataFrame, smooth: str, raw: str) -> np.ndarray:
    r = obs[raw].to_numpy(dtype=np.float64)
    if smooth in obs.columns:
        s = obs[smooth].to_numpy(dtype=np.float64)
        return np.where(np.isfinite(s), s, r)
    return r.copy()


def estimate_motion(b: Batch) -> dict:
    """Centred-window position, velocity, speed, turn rate and acceleration for every sample.

    Velocity is the difference of the mean positions of the half windows before and after the
    sample over the difference of their mean times (least noisy of the cheap estimators, and
    never a difference across a gap: windows stay inside a segment).
    """
    n = b.n
    gap_ns = b.sample_param("motion", "gap_max_s")
    gap_ns = (np.asarray(gap_ns) * A.NS).astype(np.int64)
    seg_start = A.segments(b.track_start, b.t, gap_ns)
    half_ns = (np.asarray(b.sample_param("motion", "window_s")) * (A.NS / 2)).astype(np.int64)
    lo, hi = A.window_bounds(seg_start, b.t, half_ns)
    i = np.arange(n)
    x0 = float(b.x.mean()) if n else 0.0
    y0 = float(b.y.mean()) if n else 0.0
    t0 = b.t[0] if n else 0
    ts = (b.t - t0) / A.NS
    cx, cy, ct = A.cumsum0(b.x - x0), A.cumsum0(b.y - y0), A.cumsum0(ts)
    # the window split in two halves by sample count (at a segment edge the window is one-sided,
    # and halves split at the sample itself would leave one side with a single noisy sample)
    mid = (lo + hi) // 2
    xl, yl, tl = A.range_mean(cx, lo, mid), A.range_mean(cy, lo, mid), A.range_mean(ct, lo, mid)
    m1 = np.minimum(mid + 1, hi)
    xr, yr, tr = A.range_mean(cx, m1, hi), A.range_mean(cy, m1, hi), A.range_mean(ct, m1, hi)
    dt = tr - tl
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.where(dt > 0, 1.0 / dt, np.nan)
        vx = (xr - xl) * inv
        vy = (yr - yl) * inv
    speed = np.hypot(vx, vy)
    # window mean moved to the sample's own time along the velocity (unbiased at an edge)
    tw = A.range_mean(ct, lo, hi)
    shift = np.where(np.isfinite(vx), ts - tw, 0.0)
    xm = A.range_mean(cx, lo, hi) + x0 + np.nan_to_num(vx) * shift
    ym = A.range_mean(cy, lo, hi) + y0 + np.nan_to_num(vy) * shift
    # turn rate: heading of the smoothed path before and after the sample
    hl = np.degrees(np.arctan2(xm - xm[lo], ym - ym[lo])) if n else np.zeros(0)
    hr = np.degrees(np.arctan2(xm[hi] - xm, ym[hi] - ym)) if n else np.zeros(0)
    span = (b.t[hi] - b.t[lo]) / (2 * A.NS)
    with np.errstate(invalid="ignore", divide="ignore"):
        # only where the window reaches at least 3/4 of the way on both sides: at a track's or a gap's
        # edge one side is too short for a heading
        full = ((b.t - b.t[lo]) * 4 >= half_ns * 3) & ((b.t[hi] - b.t) * 4 >= half_ns * 3)
        omega = np.where(full & (span > 0), A.wrap_deg(hr - hl) / span, np.nan)
        accel = np.where(hi > lo, (speed[hi] - speed[lo]) / ((b.t[hi] - b.t[lo]) / A.NS), np.nan)
    heading = np.mod(np.degrees(np.arctan2(vx, vy)), 360.0)
    # within a window of a segment's first or last sample: estimates there are one-sided
    seg = A.group_ids(seg_start)
    sfirst = np.flatnonzero(seg_start)
    slast = np.r_[sfirst[1:] - 1, n - 1] if n else sfirst
    edge = ((b.t - b.t[sfirst][seg]) < 2 * half_ns) | ((b.t[slast][seg] - b.t) < 2 * half_ns)
    # inside a segment, where dropout cut the window, the turn rate is the chord rate between the
    # nearest samples that have one (a turn made during a short gap still counts)
    valid = np.isfinite(omega)
    fill = ~valid & ~edge
    if fill.any():
        p = A.last_true_before(valid)[fill]
        q = A.first_true_after(valid)[fill]
        ok = (p >= 0) & (q < n)
        p, q = np.where(ok, p, 0), np.where(ok, q, 0)
        ok &= seg[p] == seg[q]
        with np.errstate(invalid="ignore", divide="ignore"):
            chord = A.wrap_deg(heading[q] - heading[p]) / ((b.t[q] - b.t[p]) / A.NS)
        omega[np.flatnonzero(fill)[ok]] = chord[ok]
    # a window cut by a gap (or a segment's edge) to less than half of its span on one side gives
    # one-sided, noisier speeds: rules read such a speed as "undecided" (the state holds)
    thin = ((b.t - b.t[lo]) * 2 < half_ns) | ((b.t[hi] - b.t) * 2 < half_ns)
    speed_q = np.where(thin, np.nan, speed)
    return {"seg_start": seg_start, "edge": edge, "thin": thin, "speed_q": speed_q, "lo": lo, "hi": hi, "xm": xm, "ym": ym, "vx": vx, "vy": vy,
            "speed": speed, "heading": heading, "hl": hl, "hr": hr, "omega": omega, "accel": accel}


def _objects_input(objects: pd.DataFrame | None):
    if objects is None or len(objects) == 0:
        return None
    for c in ("name", "kind", "geometry"):
        _column(objects, c, "objects")
    return objects


def extract(obs: pd.DataFrame, tracks: pd.DataFrame, objects: pd.DataFrame | None, rules: RuleSet) -> pd.DataFrame:
    """Primitive events of the tracks in `obs` (sorted by track_id, t_ns), against site `objects`.

    Returns one row per event: type, t_start_ns, t_end_ns, track_a, track_b, object, members,
    attrs (dict), score in [0, 1]. The caller's frames are not modified.
    """
    if len(obs) == 0:
        return empty_events()
    from . import intrinsic, pairs, site

    b = prepare(obs, tracks, rules)
    out = Events(b)
    intrinsic.extract(b, out)
    objs = _objects_input(objects)
    if objs is not None:
        site.extract(b, objs, out)
    pairs.extract(b, out)
    return out.frame()


def replace_params(p, **kw):
    return dataclasses.replace(p, **kw)

"""The event engine: observations + tracks + site objects -> primitive events, pure and columnar.

`extract(obs, tracks, objects, rules)` reads nothing and writes nothing. The motion of each track
is re-estimated here from its positions over a centred time window (`motion.window_s`), so the
engine is robust to position noise whatever the smoothed columns hold; every event type is then
a few vectorised passes (hysteresis, runs, merges) over flat arrays sorted by (track, t_ns).
"""

from __future__ import annotations

import contextlib
import gc
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from ..errors import InputError
from . import arrays as A
from .rules import RuleSet

EVENT_COLUMNS = ["type", "t_start_ns", "t_end_ns", "track_a", "track_b", "object", "members", "attrs", "score"]
OBS_COLUMNS = ["track_id", "t_ns", "x_m", "y_m"]
TRACK_COLUMNS = ["track_id", "sensor", "class", "t_start_ns", "t_end_ns"]


@dataclass
class Batch:
    """One extraction's tracks as flat arrays of bins (sorted by track, then time) + motion.

    A bin pools a track's samples within one epoch-aligned `motion.bin_s` interval: `t` is their
    mean time, `t_first` / `t_last` the first and last sample's, `w` their count.
    """

    t: np.ndarray            # int64 ns, mean sample time of the bin
    x: np.ndarray            # float64 m, mean position (smoothed where finite, else raw)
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
    t_first: np.ndarray = None
    t_last: np.ndarray = None
    w: np.ndarray = None
    kbin: np.ndarray = None  # epoch bin number of each bin (t_first // bin_s)
    n_samples: int = 0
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
        with _gc_paused():
            return self._frame()

    def _frame(self) -> pd.DataFrame:
        ids = self.batch.track_ids
        cat = lambda key: np.concatenate([p[key] for p in self.parts])  # noqa: E731
        types = np.concatenate([np.full(len(p["t0"]), p["type"], dtype=object) for p in self.parts])
        t0, t1, a_code, b_code, score = cat("t0"), cat("t1"), cat("a"), cat("b"), cat("score")
        obj = np.array([o for p in self.parts for o in p["obj"]], dtype=object)
        attrs = np.array([None] * len(t0), dtype=object)
        attrs[:] = [x for p in self.parts for x in p["attrs"]]
        a = ids[a_code]
        b = np.where(b_code >= 0, ids[np.maximum(b_code, 0)], None)
        # track codes follow the sorted track ids, so sorting codes sorts ids
        _, type_rank = np.unique(types.astype(str), return_inverse=True)
        order = np.lexsort((a_code, type_rank, t0))
        a, b = a[order], b[order]
        members = [[x] if y is None else [x, y] for x, y in zip(a, b)]
        df = pd.DataFrame({
            "type": pd.Series(types[order], dtype=object), "t_start_ns": t0[order], "t_end_ns": t1[order],
            "track_a": pd.Series(a, dtype=object), "track_b": pd.Series(b, dtype=object),
            "object": pd.Series(obj[order], dtype=object), "members": pd.Series(members, dtype=object),
            "attrs": pd.Series(attrs[order], dtype=object), "score": score[order],
        })
        return df[EVENT_COLUMNS]


@contextlib.contextmanager
def _gc_paused():
    """Pause the cyclic GC: making one small dict or list per event would have it walk every
    object the caller holds (millions of track id strings) again and again."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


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


def _track_starts(col: pd.Series) -> np.ndarray:
    """First-row mask of each run of equal track ids (Arrow-backed strings compared in Arrow)."""
    n = len(col)
    if col.isna().any():
        i = int(np.flatnonzero(col.isna().to_numpy())[0])
        raise InputError(f"obs row {i} has no track_id")
    if n < 2:
        return np.ones(n, bool)
    try:
        arr = pa.array(col, from_pandas=True)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        arr = None
    m = np.empty(n, bool)
    m[0] = True
    if arr is not None and (pa.types.is_string(arr.type) or pa.types.is_large_string(arr.type)):
        m[1:] = pc.not_equal(arr.slice(1), arr.slice(0, n - 1)).to_numpy(zero_copy_only=False)
    else:
        v = col.to_numpy(dtype=object)
        np.not_equal(v[1:], v[:-1], out=m[1:])
    return m


def prepare(obs: pd.DataFrame, tracks: pd.DataFrame, rules: RuleSet) -> Batch:
    """Check the inputs, pool each track's samples into time bins, and estimate motion on the bins.

    Bins are `motion.bin_s` long and aligned to the UTC epoch, so every window of a run makes the
    same bins; a bin holds the count and the sums of its samples, and its first and last sample
    times (events start and end on those).
    """
    for c in OBS_COLUMNS:
        _column(obs, c, "obs")
    for c in TRACK_COLUMNS:
        _column(tracks, c, "tracks")
    t = obs["t_ns"].to_numpy(dtype=np.int64)
    n = len(t)
    tstart = _track_starts(obs["track_id"])
    first_rows = np.flatnonzero(tstart)
    ids = np.array(obs["track_id"].iloc[first_rows].tolist(), dtype=object)
    if len(ids) > 1 and not np.all(ids[1:] > ids[:-1]):
        raise InputError("obs must be sorted by (track_id, t_ns): track ids are not in increasing order")
    if n > 1:
        back = np.flatnonzero((t[1:] < t[:-1]) & ~tstart[1:])
        if len(back):
            i = back[0] + 1
            raise InputError(f"obs must be sorted by (track_id, t_ns): track {obs['track_id'].iloc[i]!r} "
                             f"goes back in time at row {i}")
    x = _position(obs, "x_smooth_m", "x_m")
    y = _position(obs, "y_smooth_m", "y_m")
    bad = ~(np.isfinite(x) & np.isfinite(y))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"obs row {i} (track {obs['track_id'].iloc[i]!r}, t_ns {t[i]}) has no finite position "
                         f"(x_m, y_m); {int(bad.sum())} such rows: drop or repair them before extraction")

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

    # bins: one pass to find them, one reduceat per sum
    bin_ns = int(round(rules.motion.bin_s * A.NS))
    kb, rem = np.divmod(t, bin_ns)  # one pass for the bin number and the offset in it
    newb = tstart.copy()
    if n > 1:
        newb[1:] |= kb[1:] != kb[:-1]
    bs = np.flatnonzero(newb)
    be = np.r_[bs[1:] - 1, n - 1] if n else bs
    w = np.diff(np.r_[bs, n]).astype(np.float64)
    off = np.add.reduceat(rem, bs) if n else np.zeros(0, np.int64)
    tb = kb[bs] * bin_ns + np.round(off / w).astype(np.int64)
    xb = np.add.reduceat(x, bs) / w if n else x
    yb = np.add.reduceat(y, bs) / w if n else y
    tstart_b = tstart[bs]
    first = np.flatnonzero(tstart_b)
    last = np.r_[first[1:] - 1, len(bs) - 1] if len(bs) else first
    b = Batch(t=tb, x=xb, y=yb, code=A.group_ids(tstart_b), track_start=tstart_b, first=first, last=last,
              track_ids=ids, sensor=sensor, cls=cls, t_start_ns=tr["t_start_ns"].to_numpy(np.int64),
              t_end_ns=tr["t_end_ns"].to_numpy(np.int64), profile=profile, profiles=profiles, rules=rules)
    b.t_first, b.t_last, b.w, b.kbin = t[bs], t[be], w, kb[bs]
    b.n_samples = n
    b.motion = estimate_motion(b)
    return b


def _position(obs: pd.DataFrame, smooth: str, raw: str) -> np.ndarray:
    r = obs[raw].to_numpy(dtype=np.float64)
    if smooth in obs.columns:
        s = obs[smooth].to_numpy(dtype=np.float64)
        return np.where(np.isfinite(s), s, r)
    return r


class Motion(dict):
    """The motion estimates per bin. Position, velocity and speed are computed at once; heading,
    turn rate (with `edge`) and acceleration on first use, since only TURN, SPEED_CHANGE and
    FOLLOW read them (a STOP-only rule set does not pay for them)."""

    def __init__(self, t: np.ndarray, t_first: np.ndarray, t_last: np.ndarray, base: dict):
        super().__init__(base)
        # the bins' times, not the batch: the batch holds this dict, and a cycle would keep both
        # alive until the cyclic GC runs
        self._times = (t, t_first, t_last)

    def __missing__(self, key):
        if key == "heading":
            self["heading"] = np.mod(np.degrees(np.arctan2(self["vx"], self["vy"])), 360.0)
        elif key in ("omega", "edge"):
            self.update(_turn_rate(self, *self._times))
        elif key == "accel":
            self["accel"] = _acceleration(self, self._times[0])
        else:
            raise KeyError(key)
        return self[key]


def estimate_motion(b: Batch) -> Motion:
    """Centred-window position, velocity, speed, turn rate and acceleration for every bin.

    Velocity is the difference of the mean positions of the two halves of the window over the
    difference of their mean times (means over the samples, bins weighted by their counts); windows
    never cross a gap longer than motion.gap_max_s.
    """
    n = b.n
    w = b.w
    gap_ns = b.sample_param("motion", "gap_max_s")
    gap_ns = (np.asarray(gap_ns) * A.NS).astype(np.int64)
    seg_start = b.track_start.copy()
    if n > 1:
        g = gap_ns if np.ndim(gap_ns) == 0 else gap_ns[1:]
        seg_start[1:] |= (b.t_first[1:] - b.t_last[:-1]) > g
    half_ns = (np.asarray(b.sample_param("motion", "window_s")) * (A.NS / 2)).astype(np.int64)
    # the window: the bins within +- half a window of bin numbers (epoch bins: window-independent)
    bin_ns = int(round(b.rules.motion.bin_s * A.NS))
    kbin = b.kbin if b.kbin is not None else b.t_first // bin_ns
    lo, hi = A.bin_window_bounds(seg_start, kbin, np.maximum(half_ns // bin_ns, 1))
    x0 = float(b.x[0]) if n else 0.0
    y0 = float(b.y[0]) if n else 0.0
    t0 = b.t[0] if n else 0
    ts = (b.t - t0) / A.NS
    cw = A.cumsum0(w)
    cx, cy, ct = A.cumsum0(w * (b.x - x0)), A.cumsum0(w * (b.y - y0)), A.cumsum0(w * ts)

    # the window split in two halves (at a segment edge the window is one-sided, and halves split
    # at the bin itself would leave one side with a single noisy bin)
    mid = (lo + hi) // 2
    m1 = np.minimum(mid + 1, hi)
    hi1, mid1 = hi + 1, mid + 1
    n_l = cw[mid1] - cw[lo]
    n_r = cw[hi1] - cw[m1]
    n_all = cw[hi1] - cw[lo]

    def halves(c):
        a, m_, z, r = c[lo], c[mid1], c[hi1], c[m1]
        return (m_ - a) / n_l, (z - r) / n_r, (z - a) / n_all

    xl, xr, xa = halves(cx)
    yl, yr, ya = halves(cy)
    tl, tr, ta = halves(ct)
    dt = tr - tl
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.where(dt > 0, 1.0 / dt, np.nan)
    vx = (xr - xl) * inv
    vy = (yr - yl) * inv
    speed = np.hypot(vx, vy)
    # window mean moved to the bin's own time along the velocity (unbiased at an edge)
    shift = ts - ta
    xm = xa + x0 + np.where(np.isfinite(vx), vx * shift, 0.0)
    ym = ya + y0 + np.where(np.isfinite(vy), vy * shift, 0.0)
    # a window cut by a gap (or a segment's edge) to less than half of its span on one side gives
    # one-sided, noisier speeds: rules read such a speed as "undecided" (the state holds)
    thin = ((b.t - b.t_first[lo]) * 2 < half_ns) | ((b.t_last[hi] - b.t) * 2 < half_ns)
    speed_q = np.where(thin, np.nan, speed)
    return Motion(b.t, b.t_first, b.t_last, {"seg_start": seg_start, "thin": thin, "speed_q": speed_q, "lo": lo, "hi": hi,
                      "xm": xm, "ym": ym, "vx": vx, "vy": vy, "speed": speed, "half_ns": half_ns})


def _acceleration(m: Motion, t: np.ndarray) -> np.ndarray:
    lo, hi, speed = m["lo"], m["hi"], m["speed"]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(hi > lo, (speed[hi] - speed[lo]) / ((t[hi] - t[lo]) / A.NS), np.nan)


def _turn_rate(m: Motion, t: np.ndarray, t_first: np.ndarray, t_last: np.ndarray) -> dict:
    n = len(t)
    lo, hi, xm, ym, half_ns, seg_start = m["lo"], m["hi"], m["xm"], m["ym"], m["half_ns"], m["seg_start"]
    heading = m["heading"]
    # turn rate: the angle from the path's direction before the bin to the one after it
    # (clockwise positive, as headings are), over the time between the windows' centres
    lx, ly = xm - xm[lo], ym - ym[lo]
    rx, ry = xm[hi] - xm, ym[hi] - ym
    turn = np.degrees(np.arctan2(lx * ry - ly * rx, lx * rx + ly * ry)) * -1.0
    span = (t[hi] - t[lo]) / (2 * A.NS)
    with np.errstate(invalid="ignore", divide="ignore"):
        # only where the window reaches at least 3/4 of the way on both sides: at a track's or a gap's
        # edge one side is too short for a heading
        full = ((t - t_first[lo]) * 4 >= half_ns * 3) & ((t_last[hi] - t) * 4 >= half_ns * 3)
        omega = np.where(full & (span > 0), turn / span, np.nan)
    # within a window of a segment's first or last sample: estimates there are one-sided
    seg = A.group_ids(seg_start)
    sfirst = np.flatnonzero(seg_start)
    slast = np.r_[sfirst[1:] - 1, n - 1] if n else sfirst
    edge = ((t - t_first[sfirst][seg]) < 2 * half_ns) | ((t_last[slast][seg] - t) < 2 * half_ns)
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
            chord = A.wrap_deg(heading[q] - heading[p]) / ((t[q] - t[p]) / A.NS)
        omega[np.flatnonzero(fill)[ok]] = chord[ok]
    return {"omega": omega, "edge": edge}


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

    with _gc_paused():
        b = prepare(obs, tracks, rules)
        out = Events(b)
        intrinsic.extract(b, out)
        objs = _objects_input(objects)
        if objs is not None:
            site.extract(b, objs, out)
        pairs.extract(b, out)
        return out.frame()

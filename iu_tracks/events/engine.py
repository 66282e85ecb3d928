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
from ..parallel import n_parts, split_at
from . import arrays as A
from .motion_estimates import MotionEstimates, estimate_motion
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
    motion: MotionEstimates = field(default_factory=dict)  # type: ignore[assignment]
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
        # types sort by name: rank them by part, not by comparing one string per event
        names = sorted({p["type"] for p in self.parts})
        rank_of = {t: i for i, t in enumerate(names)}
        type_rank = np.concatenate([np.full(len(p["t0"]), rank_of[p["type"]], np.int64) for p in self.parts])
        t0, t1, a_code, b_code, score = cat("t0"), cat("t1"), cat("a"), cat("b"), cat("score")
        obj = np.array([o for p in self.parts for o in p["obj"]], dtype=object)
        attrs = np.array([None] * len(t0), dtype=object)
        attrs[:] = [x for p in self.parts for x in p["attrs"]]
        # track codes follow the sorted track ids, so sorting codes sorts ids
        order = np.lexsort((a_code, type_rank, t0))
        a_code, b_code = a_code[order], b_code[order]
        a = ids[a_code]
        if (b_code < 0).all():
            b = np.full(len(a), None, dtype=object)
            members = [[x] for x in a]
        else:
            b = np.where(b_code >= 0, ids[np.maximum(b_code, 0)], None)
            members = [[x] if y is None else [x, y] for x, y in zip(a, b)]
        df = pd.DataFrame({
            "type": pd.Series(np.array(names, dtype=object)[type_rank[order]], dtype=object),
            "t_start_ns": t0[order], "t_end_ns": t1[order],
            "track_a": pd.Series(a, dtype=object), "track_b": pd.Series(b, dtype=object),
            "object": pd.Series(obj[order], dtype=object), "members": pd.Series(members, dtype=object),
            "attrs": pd.Series(attrs[order], dtype=object), "score": score[order],
        })
        return df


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
    """First-row mask of each run of equal track ids (a Categorical's codes compared, Arrow-backed
    strings in Arrow)."""
    n = len(col)
    if col.isna().any():
        i = int(np.flatnonzero(col.isna().to_numpy())[0])
        raise InputError(f"obs row {i} has no track_id")
    if n < 2:
        return np.ones(n, bool)
    m = np.empty(n, bool)
    m[0] = True
    if isinstance(col.dtype, pd.CategoricalDtype):  # (unique categories: equal codes, equal ids)
        codes = col.cat.codes.to_numpy()
        np.not_equal(codes[1:], codes[:-1], out=m[1:])
        return m
    try:
        arr = pa.array(col, from_pandas=True)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        arr = None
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
    times (events start and end on those). One thread: a run's parallelism comes from its
    partitions (events/runner.py).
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
    x = _position(obs, "x_smooth_m", "x_m")
    y = _position(obs, "y_smooth_m", "y_m")
    bin_ns = int(round(rules.motion.bin_s * A.NS))
    # in pieces of parallel.CHUNK samples (their temporaries stay in the CPU's caches), cut at track
    # starts, where a bin always begins: the bins do not depend on the cut
    parts = [_bin_part(t, x, y, tstart, bin_ns, i0, i1) for i0, i1 in split_at(first_rows, n, n_parts(1, n))]
    if not all(p["ordered"] for p in parts):
        back = np.flatnonzero((t[1:] < t[:-1]) & ~tstart[1:])
        i = back[0] + 1
        raise InputError(f"obs must be sorted by (track_id, t_ns): track {obs['track_id'].iloc[i]!r} "
                         f"goes back in time at row {i}")
    if not all(p["finite"] for p in parts):
        bad = ~(np.isfinite(x) & np.isfinite(y))
        if not bad.any():
            raise InputError("obs positions (x_m, y_m) are too large to average (the sums overflow): "
                             "expected metres in a local frame")
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"obs row {i} (track {obs['track_id'].iloc[i]!r}, t_ns {t[i]}) has no finite position "
                         f"(x_m, y_m); {int(bad.sum())} such rows: drop or repair them before extraction")
    bins = parts[0] if len(parts) == 1 else {k: np.concatenate([p[k] for p in parts]) for k in parts[0]
                                             if k not in ("ordered", "finite")}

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

    tstart_b = bins["tstart"]
    first = np.flatnonzero(tstart_b)
    last = np.r_[first[1:] - 1, len(tstart_b) - 1] if len(tstart_b) else first
    b = Batch(t=bins["t"], x=bins["x"], y=bins["y"], code=A.group_ids(tstart_b), track_start=tstart_b, first=first,
              last=last, track_ids=ids, sensor=sensor, cls=cls, t_start_ns=tr["t_start_ns"].to_numpy(np.int64),
              t_end_ns=tr["t_end_ns"].to_numpy(np.int64), profile=profile, profiles=profiles, rules=rules)
    b.t_first, b.t_last, b.w, b.kbin = bins["t_first"], bins["t_last"], bins["w"], bins["kbin"]
    b.n_samples = n
    b.motion = estimate_motion(b)
    return b


def _bin_part(t, x, y, tstart, bin_ns: int, i0: int, i1: int) -> dict:
    """The bins of samples i0 .. i1-1 (i0 a track start): one pass to find them, one reduceat per
    sum; with flags: times in order within each track, bin positions finite."""
    tt, st = t[i0:i1], tstart[i0:i1]
    n = i1 - i0
    kb = tt // bin_ns  # (a scalar divisor: numpy divides by multiplying, divmod would divide)
    rem = tt - kb * bin_ns
    newb = st.copy()
    if n > 1:
        newb[1:] |= kb[1:] != kb[:-1]
    bs = np.flatnonzero(newb)
    cnt = np.diff(np.r_[bs, n])
    w = cnt.astype(np.float64)
    if n:
        off = np.add.reduceat(rem, bs)
        with np.errstate(over="ignore", invalid="ignore"):  # reported below as not finite
            xb = np.add.reduceat(x[i0:i1], bs) / w
            yb = np.add.reduceat(y[i0:i1], bs) / w
    else:
        off, xb, yb = np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    be = bs + cnt - 1
    return {
        "t": kb[bs] * bin_ns + np.round(off / w).astype(np.int64), "x": xb, "y": yb, "w": w,
        "t_first": tt[bs], "t_last": tt[be], "kbin": kb[bs], "tstart": st[bs],
        "ordered": n < 2 or not np.any((tt[1:] < tt[:-1]) & ~st[1:]),
        # a non-finite sample makes its bin's mean non-finite
        "finite": bool(np.isfinite(xb).all() and np.isfinite(yb).all()),
    }


def _position(obs: pd.DataFrame, smooth: str, raw: str) -> np.ndarray:
    r = obs[raw].to_numpy(dtype=np.float64)
    if smooth in obs.columns:
        s = obs[smooth].to_numpy(dtype=np.float64)
        return np.where(np.isfinite(s), s, r)
    return r


def _objects_input(objects: pd.DataFrame | None):
    if objects is None or len(objects) == 0:
        return None
    for c in ("name", "kind", "geometry"):
        _column(objects, c, "objects")
    return objects


def extract(obs: pd.DataFrame, tracks: pd.DataFrame, objects: pd.DataFrame | None, rules: RuleSet) -> pd.DataFrame:
    """Primitive events of the tracks in `obs` (sorted by track_id, t_ns), against site `objects`.

    Returns one row per event: type, t_start_ns, t_end_ns, track_a, track_b, object, members,
    attrs (dict), score in [0, 1]. The caller's frames are not modified. A plain function of its
    inputs on the caller's thread (FOLLOW on the helper thread beside MEET and ALONGSIDE where a
    core is free: pairs.extract; the same events); the runner runs partitions of a window side by side.
    """
    if len(obs) == 0:
        return empty_events()
    from . import intrinsic, pairs
    from .rules import motion_terms, site_plugins

    with _gc_paused():
        b = prepare(obs, tracks, rules)
        b.motion.compute(motion_terms(rules))
        out = Events(b)  # (frame() breaks ties by the order the rules add their events)
        intrinsic.extract(b, out)
        obj_frame = _objects_input(objects)
        if obj_frame is not None:  # (the site rules, and shapely, imported only then)
            from . import site, tripwire

            site.extract(b, obj_frame, out)
            tripwire.extract(b, obj_frame, out)
            site_plugins(b, obj_frame, out)
        pairs.extract(b, out)
        return out.frame()

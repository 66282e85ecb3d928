"""Per-sample motion: the batch Kalman + RTS smoother (iu_tracks.smooth) over an ingest's tracks.

The smoother needs each track's rows together and in time order; ingested files are usually in
time order (MOT: by frame), so rows are gathered into (track, time) order, smoothed in chunks of
about CHUNK_ROWS rows that never split a track (memory: ~200 bytes a row per chunk), and the
results scattered back to the input order.
"""

from __future__ import annotations


import numpy as np
import pandas as pd

from ..link import fragment_summaries
from ..parallel import Tasks
from ..smooth import _TAIL_MIN_STEPS, _TAIL_WIDTH, SmoothParams, _smooth_tracks, smooth_tracks, speed_heading

MOTION_COLUMNS = ("x_smooth_m", "y_smooth_m", "vx_mps", "vy_mps", "speed_mps", "heading_deg")
CHUNK_ROWS = 1_000_000


def smooth_obs(obs, by_track: np.ndarray, params: SmoothParams = SmoothParams(), sensor: str = "",
               want_summaries: bool = False, chunk_rows: int | None = None, velocity_window_s: float = 2.0,
               out: dict | None = None, on_chunk=None, track_order: bool = False, order_key=None):
    """Smoothed columns of `obs` (an ingest Obs), aligned with its rows, and (if wanted) one
    fragment summary per track for the linker (iu_tracks.link.fragment_summaries, with the
    linker's velocity_window_s), in track-code order.

    `out`: arrays (MOTION_COLUMNS, one value per row) to fill instead of new ones; with
    `track_order` they are filled in `by_track` order (value i is row by_track[i]'s: contiguous
    stores, no scatter to the input order, which costs a cache miss a value). Tracks are
    smoothed in increasing `order_key` (one integer per track; default the track code), in
    chunks of whole tracks; after each chunk `on_chunk(k)` is called with the highest key k of
    which every track is done: every row of the tracks with a key <= k is final (the ingest
    writes those rows while the next chunks are smoothed; its key is the first write batch of
    a track, so a batch goes as soon as the tracks it holds are done)."""
    n = len(obs)
    chunk_rows = chunk_rows or CHUNK_ROWS
    if out is None:
        out = {c: np.empty(n) for c in MOTION_COLUMNS}  # every row is in one chunk below: all written
    if n == 0:
        return out, None
    track = obs.track[by_track]
    starts = np.flatnonzero(np.r_[True, track[1:] != track[:-1]])
    ends = np.r_[starts[1:], n]
    t = obs.cols["t_ns"]
    x, y = obs.cols["x_m"], obs.cols["y_m"]
    summaries = []
    n_tr = len(obs.names)
    # per-track extents, from the gathered chunks (the tracks table needs them): free here
    aggs = {"n": np.zeros(n_tr, np.int64), "t0": np.zeros(n_tr, np.int64), "t1": np.zeros(n_tr, np.int64),
            "x0": np.full(n_tr, np.nan), "x1": np.full(n_tr, np.nan), "y0": np.full(n_tr, np.nan),
            "y1": np.full(n_tr, np.nan)}
    seg, key, bounds = _chunks(track[starts], starts, ends, chunk_rows, order_key)

    def gather(a, b):
        # the chunk's rows and extents, in a helper thread while the previous chunk is smoothed
        # (gathers and reductions over large arrays: numpy releases the GIL)
        pos = _positions(seg[a:b], starts, ends)
        rows = by_track[pos]
        tc, xc, yc = t[rows], x[rows], y[rows]
        length = ends[seg[a:b]] - starts[seg[a:b]]
        st = np.cumsum(length) - length
        ext = (np.fmin.reduceat(xc, st), np.fmax.reduceat(xc, st), np.fmin.reduceat(yc, st), np.fmax.reduceat(yc, st))
        return pos, rows, tc, xc, yc, st, length, ext

    done = []
    with Tasks(1, name="smooth-gather") as pool:
        ahead = pool.submit(gather, *bounds[0]) if bounds else None
        for k, (a, b) in enumerate(bounds):
            pos, rows, tc, xc, yc, st, length, ext = ahead.result()
            if k + 1 < len(bounds):
                ahead = pool.submit(gather, *bounds[k + 1])
            trc = track[pos]
            later: list = []
            s = _smooth_tracks(trc, tc, xc, yc, params, _TAIL_WIDTH, _TAIL_MIN_STEPS, derive=False, later=later)
            for fn in later:  # the results' store into s, in the helper thread before what reads s
                done.append(pool.submit(fn))
            tr = track[starts[seg[a:b]]]
            aggs["n"][tr] = length
            aggs["t0"][tr], aggs["t1"][tr] = tc[st], tc[st + length - 1]  # rows are in time order
            aggs["x0"][tr], aggs["x1"][tr], aggs["y0"][tr], aggs["y1"][tr] = ext
            if want_summaries:  # in the helper thread too (whole-array numpy), in chunk order
                summaries.append((tr, pool.submit(fragment_summaries, obs.names[tr], np.full(b - a, sensor, dtype=object),
                                                  obs.track_class[tr], trc, tc, s, velocity_window_s)))
            # the chunk's columns stored, speed and heading worked out, and the chunk reported
            # done, in the helper thread too (after this chunk's summaries): the loop goes on
            done.append(pool.submit(_store_chunk, out, pos if track_order else rows, s, params.heading_min_speed_mps,
                                    on_chunk, int(key[b] - 1) if b < len(seg) else int(key[-1])))
            del pos, rows, tc, xc, yc, s
        summaries = [(tr, f.result()) for tr, f in summaries]
        for f in done:
            f.result()  # an error of a helper task is raised here
    summ = None
    if summaries:
        summ = pd.concat([f for _, f in summaries], ignore_index=True)
        codes = np.concatenate([tr for tr, _ in summaries])
        if (np.diff(codes) < 0).any():  # smoothed out of code order: the summaries back in it
            summ = summ.iloc[np.argsort(codes, kind="stable")].reset_index(drop=True)
    obs.track_aggs = aggs
    return out, summ


def _store_chunk(out: dict, at, s, heading_min_speed_mps: float, on_chunk, key: int) -> None:
    """A smoothed chunk's motion columns into `out` at `at`, then `on_chunk(key)`."""
    for c in MOTION_COLUMNS[:4]:
        out[c][at] = getattr(s, c)
    out["speed_mps"][at], out["heading_deg"][at] = speed_heading(s.vx_mps, s.vy_mps, heading_min_speed_mps)
    if on_chunk is not None:
        on_chunk(key)


def _chunks(codes, starts, ends, chunk_rows: int, order_key):
    """(segments in smoothing order, their keys in that order, chunks as (first, end) ranges of
    that order). By code, chunks of whole tracks starting within `chunk_rows` rows of the
    chunk's first; by `order_key`, a chunk also ends where the key changes once it holds half
    of `chunk_rows`, and reaches to the next change within one and a half."""
    if order_key is None:
        seg = np.arange(starts.size)
        key = codes.astype(np.int64)
    else:
        key_of = np.asarray(order_key, dtype=np.int64)[codes]
        seg = np.argsort(key_of, kind="stable")
        key = key_of[seg]
    length = ends[seg] - starts[seg]
    cum = np.r_[0, np.cumsum(length)]  # rows before each segment of the order
    change = np.flatnonzero(key[1:] != key[:-1]) + 1  # the first segment of each key but the first
    bounds, a = [], 0
    while a < seg.size:
        b = max(int(np.searchsorted(cum[:-1], cum[a] + chunk_rows, side="left")), a + 1)
        if order_key is not None and b < seg.size:
            inside = change[(change > a) & (change <= b) & (cum[change] - cum[a] >= chunk_rows // 2)]
            beyond = change[change > b]
            if inside.size:
                b = int(inside[-1])
            elif beyond.size and cum[beyond[0]] - cum[a] <= chunk_rows + chunk_rows // 2:
                b = int(beyond[0])
        bounds.append((a, b))
        a = b
    return seg, key, bounds


def _positions(segs: np.ndarray, starts: np.ndarray, ends: np.ndarray):
    """The by_track positions of segments `segs`, in that order (a slice when contiguous)."""
    lo, hi = starts[segs], ends[segs]
    if segs.size and (segs.size == 1 or (np.diff(segs) == 1).all()):
        return slice(int(lo[0]), int(hi[-1]))
    length = hi - lo
    return np.arange(int(length.sum())) + np.repeat(lo - (np.cumsum(length) - length), length)


def add_motion(obs: pd.DataFrame, params: SmoothParams = SmoothParams()) -> pd.DataFrame:
    """A copy of a DataFrame sorted by (track_id, t_ns) with smoothed position, velocity, speed
    and heading (see smooth_tracks for what is NaN: e.g. the velocity of a single-sample track)."""
    out = obs.copy()
    if obs.empty:
        for c in MOTION_COLUMNS:
            out[c] = np.zeros(0)
        return out
    codes, _ = pd.factorize(obs["track_id"], sort=False)
    s = smooth_tracks(codes, obs["t_ns"].to_numpy(), obs["x_m"].to_numpy(), obs["y_m"].to_numpy(), params)
    for c in MOTION_COLUMNS:
        out[c] = getattr(s, c)
    return out

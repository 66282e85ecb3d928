"""The ingest's smoothing order: tracks smoothed in the write batches' order (motion.smooth_obs
with order_key) give the same motion, extents and fragment summaries as in code order (to the
smoother's rounding: a track's long tail is solved by scans whose pairing depends on the tracks
beside it, iu_tracks.smooth; bit for bit where no tail is scanned), and each chunk reports the
keys it finished."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from iu_tracks.ingest.georegister import Obs, _track_time_order
from iu_tracks.ingest.motion import MOTION_COLUMNS, _chunks, smooth_obs


def _obs(n_tracks=60, seed=0, even=False):
    rng = np.random.default_rng(seed)
    length = np.full(n_tracks, 100) if even else rng.integers(1, 400, n_tracks)
    track = np.repeat(np.arange(n_tracks), length).astype(np.int32)
    start = rng.integers(0, 5000, n_tracks)
    t = (np.repeat(start, length) + np.concatenate([np.arange(k) for k in length])) * 40_000_000 + 10**18
    order = np.argsort(t, kind="stable")  # the file in time order
    track, t = track[order], t[order]
    x, y = np.cumsum(rng.normal(0, 0.2, t.size)), np.cumsum(rng.normal(0, 0.2, t.size))
    names = np.array([f"cam:{i}" for i in range(n_tracks)], dtype=object)
    obs = Obs(track, names, names.copy(), np.full(n_tracks, "car", dtype=object),
              {"t_ns": t, "x_m": x, "y_m": y}, np.arange(t.size) + 1)
    return obs, _track_time_order(track, t)


@pytest.mark.parametrize("chunk_rows, even", [(500, False), (3000, False), (10**6, False), (10**6, True)])
def test_any_order_same_results(chunk_rows, even):
    obs, by_track = _obs(400 if even else 60, even=even)  # even: no chunk of <= 64 tracks, no tail scan
    ref, ref_summ = smooth_obs(obs, by_track, want_summaries=True, chunk_rows=chunk_rows, track_order=True)
    ref_aggs = obs.track_aggs
    key = np.random.default_rng(1).integers(0, 4, len(obs.names))
    seen = []
    got, summ = smooth_obs(obs, by_track, want_summaries=True, chunk_rows=chunk_rows, track_order=True,
                           order_key=key, on_chunk=seen.append)
    tol = {"rtol": 0.0, "atol": 0.0} if even else {"rtol": 1e-10, "atol": 1e-10}
    for c in MOTION_COLUMNS:
        np.testing.assert_allclose(got[c], ref[c], err_msg=c, **tol)
    if even:
        pd.testing.assert_frame_equal(summ, ref_summ)
    else:
        pd.testing.assert_frame_equal(summ, ref_summ, check_exact=False, rtol=1e-9, atol=1e-9)
    for k, v in ref_aggs.items():
        np.testing.assert_array_equal(obs.track_aggs[k], v, err_msg=k)
    assert seen == sorted(seen) and seen[-1] == key.max()


def test_chunks_end_where_the_key_changes():
    codes = np.arange(6)
    length = np.array([400, 400, 300, 500, 500, 100])
    starts = np.r_[0, np.cumsum(length)[:-1]]
    seg, key, bounds = _chunks(codes, starts, starts + length, 1000, np.array([0, 0, 0, 1, 1, 2]))
    assert bounds == [(0, 3), (3, 5), (5, 6)]  # 1100 rows: within 1.5 chunks to the key's end
    seg, key, bounds = _chunks(codes, starts, starts + length, 1000, None)
    assert bounds == [(0, 3), (3, 5), (5, 6)]
    seg, key, bounds = _chunks(codes, starts, starts + length, 1000, np.array([2, 1, 0, 0, 1, 2]))
    assert seg.tolist() == [2, 3, 1, 4, 0, 5] and key.tolist() == [0, 0, 1, 1, 2, 2]

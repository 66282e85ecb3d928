"""Batch Kalman + RTS smoother (iu_tracks.smooth) against filterpy run per track, in the same run.

Run: .venv/bin/python bench/bench_smooth.py [--tracks 2000 --length 200 --ref-tracks 20] [--wall]
Targets: >= 100x per-track filterpy; >= 5 M samples/s at 1 M samples (ingest as a whole must
reach 1 M observations/s). filterpy is timed on a subset of the tracks and extrapolated per
track (it is too slow for all of them); both smooth exactly the same samples.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from iu_tracks.smooth import SmoothParams, _smooth_tracks, smooth_tracks  # noqa: E402

T0 = 1_750_000_000 * 10**9


def best_of(fn: Callable[[], object], repeat: int = 3) -> float:
    """Best time (s) of ``repeat`` calls: process CPU time, or wall time with ``--wall``.

    Single-threaded numpy either way; CPU time keeps the figures meaningful on a shared, loaded box.
    """
    clock = time.perf_counter if WALL else time.process_time
    times = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return min(times)


WALL = False


def peak_bytes(fn: Callable[[], object]) -> int:
    """Peak traced allocation of one call (numpy reports its buffers to tracemalloc)."""
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def tracks(lengths: np.ndarray, rng: np.random.Generator, missing: float = 0.05):
    """Movers sampled at ~10 Hz with jitter, velocity a random walk, 0.5 m noise, some samples missing."""
    n = int(lengths.sum())
    track = np.repeat(np.arange(lengths.size), lengths)
    first = np.cumsum(lengths) - lengths
    step = rng.integers(80_000_000, 120_000_000, n)
    step[first] = rng.integers(0, 600 * 10**9, lengths.size)  # track start
    t = T0 + np.cumsum(step)
    dt = step / 1e9
    dt[first] = 0.0
    acc = rng.normal(0, 0.5, (2, n)) * np.sqrt(dt)
    acc[:, first] = rng.normal(0, 5, (2, lengths.size))  # initial velocity
    vel = np.cumsum(acc, axis=1)
    vel -= np.repeat(np.cumsum(acc, axis=1)[:, first] - acc[:, first], lengths, axis=1)
    pos = np.cumsum(vel * dt, axis=1)
    pos -= np.repeat(pos[:, first], lengths, axis=1)
    pos += np.repeat(rng.uniform(-500, 500, (2, lengths.size)), lengths, axis=1)
    pos += rng.normal(0, 0.5, pos.shape)
    gone = rng.random(n) < missing
    pos[:, gone] = np.nan
    return track, t, pos[0].copy(), pos[1].copy()


def filterpy_track(t_ns, x, y, q, r):
    """Per-track filterpy KalmanFilter + rts_smoother from the second measurement (as in tests/test_smooth.py)."""
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter, rts_smoother

    vi = np.flatnonzero(~np.isnan(x))
    f, j = vi[0], vi[1]
    tau = (t_ns[j] - t_ns[f]) / 1e9
    h = np.array([[1.0, 0.0], [1.0, -tau]])
    w = np.diag([1 / r**2, 1 / (r**2 + q * tau**3 / 3)])
    p2 = np.linalg.inv(h.T @ w @ h)
    x0, p0 = np.zeros(4), np.zeros((4, 4))
    for ax, z in ((0, x), (2, y)):
        x0[ax : ax + 2] = p2 @ h.T @ w @ np.array([z[j], z[f]])
        p0[ax : ax + 2, ax : ax + 2] = p2
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x, kf.P = x0.copy(), p0.copy()
    kf.H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    kf.R = np.eye(2) * r**2
    xs, ps, fs, qs = [x0], [p0], [], []
    for i in range(j + 1, len(t_ns)):
        dt = (t_ns[i] - t_ns[i - 1]) / 1e9
        F = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1.0]])
        Q = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=q, block_size=2)
        fs.append(F)
        qs.append(Q)
        kf.predict(F=F, Q=Q)
        kf.update(None if np.isnan(x[i]) else np.array([x[i], y[i]]))
        xs.append(kf.x.copy())
        ps.append(kf.P.copy())
    fs.append(np.eye(4))
    qs.append(np.zeros((4, 4)))
    ms, _, _, _ = rts_smoother(np.array(xs), np.array(ps), np.array(fs), np.array(qs))
    return j, ms


def throughput(name: str, data, params: SmoothParams, repeat: int = 3) -> float:
    n = data[0].size
    secs = best_of(lambda: smooth_tracks(*data, params), repeat)
    peak = peak_bytes(lambda: smooth_tracks(*data, params))
    rate = n / secs / 1e6
    print(f"  {name:<46} {n:>9,} samples {secs * 1e3:8.1f} ms {rate:7.2f} M samples/s  peak {peak / n:5.0f} B/sample")
    return rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tracks", type=int, default=2000)
    ap.add_argument("--length", type=int, default=200)
    ap.add_argument("--ref-tracks", type=int, default=20, help="tracks smoothed by filterpy (extrapolated)")
    ap.add_argument("--wall", action="store_true", help="time wall clock instead of process CPU time")
    args = ap.parse_args()
    global WALL
    WALL = args.wall
    print(f"timing {'wall clock' if WALL else 'process CPU time'}; load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores")
    rng = np.random.default_rng(0)
    params = SmoothParams(q_m2ps3=0.5, r_m=0.5)

    # 1. the same tracks through both; filterpy on a subset, extrapolated per track
    data = tracks(np.full(args.tracks, args.length), rng)
    n = data[0].size
    batch_s = best_of(lambda: smooth_tracks(*data, params))
    out = smooth_tracks(*data, params)
    track = data[0]
    ref_rows = int(np.count_nonzero(track < args.ref_tracks))
    clock = time.perf_counter if WALL else time.process_time
    t0 = clock()
    refs = []
    for k in range(args.ref_tracks):
        sl = slice(k * args.length, (k + 1) * args.length)
        refs.append((sl, *filterpy_track(data[1][sl], data[2][sl], data[3][sl], params.q_m2ps3, params.r_m)))
    ref_s = (clock() - t0) / args.ref_tracks * args.tracks
    diff = 0.0
    for sl, j, ms in refs:
        got = np.column_stack((out.x_smooth_m[sl], out.vx_mps[sl], out.y_smooth_m[sl], out.vy_mps[sl]))[j:]
        diff = max(diff, float(np.abs(got - ms).max()))
    ratio = ref_s / batch_s
    print(f"batch smoother vs per-track filterpy: {args.tracks:,} tracks x {args.length} samples ({n:,}), 5% missing")
    print(f"  batch                 {batch_s * 1e3:9.1f} ms  {n / batch_s / 1e6:8.2f} M samples/s")
    print(f"  filterpy (extrapolated from {args.ref_tracks} tracks, {ref_rows:,} samples) "
          f"{ref_s:9.1f} s  {n / ref_s / 1e3:8.2f} k samples/s")
    print(f"  speed-up x{ratio:,.0f}  [target x100: {'met' if ratio >= 100 else 'MISSED'}]")
    print(f"  max |batch - filterpy| over (x, vx, y, vy) from each track's 2nd measurement: {diff:.2e}")

    # 2. throughput at ~1 M samples, and where the time would go without the long-track scans
    print("batch throughput at ~1 M samples (best of 3; peak = traced allocation incl. the outputs):")
    uniform = throughput("5,000 tracks x 200", tracks(np.full(5000, 200), rng), params)
    lengths = np.maximum(1, rng.lognormal(np.log(120), 1.0, 20000).astype(np.int64))
    lengths = lengths[np.cumsum(lengths) <= 1_000_000]
    mixed = throughput(f"{lengths.size:,} tracks, log-normal lengths (max {lengths.max():,})", tracks(lengths, rng), params)
    lengths = np.append(lengths[np.cumsum(lengths) <= 900_000], 100_000)
    throughput("the same + one track of 100,000 samples", tracks(lengths, rng), params)
    print(f"  [target 5 M samples/s: {'met' if min(uniform, mixed) >= 5 else 'MISSED'} "
          f"({uniform:.2f} uniform, {mixed:.2f} log-normal)]")
    long = tracks(np.array([20_000]), rng)
    scan_s = best_of(lambda: smooth_tracks(*long, params))
    loop_s = best_of(lambda: _smooth_tracks(*long, params, 0, 10**9), 1)
    print(f"  one track of 20,000 samples: with tail scans {scan_s * 1e3:.1f} ms, per-step loop only "
          f"{loop_s * 1e3:.1f} ms (x{loop_s / scan_s:.0f})")


if __name__ == "__main__":
    main()

"""Event engine throughput, with baselines measured in the same run.

    python bench/bench_events.py [--quick]

1. Intrinsic + Type I (START, END, STOP, TURN, SPEED_CHANGE, ENTER, EXIT, DWELL, APPROACH, DEPART):
   observations per second for walkers at 10 Hz and at 25 Hz (video rate) against 20 site areas;
   baseline: the same engine called one track at a time (what a per-track loop costs).
2. Type II (MEET, FOLLOW): cost per observation at 1k, 2k, 5k and 10k tracks at constant density
   (the area grows with the number of tracks), relative to 1k; baseline: an all-pairs search
   (every pair of tracks present at a tick, distances at that tick: the same-tick half of the
   candidate search only, so a lower bound of what all pairs cost), timed on a sample of ticks
   and scaled to all ticks.
Times are the best of several repeats; the machine's load average is printed with them.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import shapely

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from iu_tracks.events import engine, pairs  # noqa: E402
from iu_tracks.events.rules import load_rules, rules_from_dict  # noqa: E402

NS = 1_000_000_000
T0 = 1_767_225_600 * NS


def best(f, repeat=3):
    out, ts = None, []
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def walkers(n_tracks, duration_s, rate_hz, area_m, seed=0, stop_every_s=25.0):
    """Straight walkers (1-2 m/s) that stop now and then, 0.3 m noise, one row per sample."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * rate_hz)
    tt = np.arange(n) / rate_hz
    ang = rng.uniform(0, 2 * np.pi, n_tracks)
    sp = rng.uniform(1.0, 2.0, n_tracks)
    phase = rng.uniform(0, stop_every_s, n_tracks)
    # move for 80 % of each period, stand for 20 %
    moving = ((tt[None, :] + phase[:, None]) % stop_every_s) < 0.8 * stop_every_s
    dist = np.cumsum(moving * sp[:, None] / rate_hz, axis=1)
    ox, oy = rng.uniform(0, area_m, n_tracks), rng.uniform(0, area_m, n_tracks)
    x = ox[:, None] + np.cos(ang)[:, None] * dist + rng.normal(0, 0.3, (n_tracks, n))
    y = oy[:, None] + np.sin(ang)[:, None] * dist + rng.normal(0, 0.3, (n_tracks, n))
    start = rng.integers(0, 60, n_tracks) * NS
    t = T0 + start[:, None] + np.round(tt * 1e6).astype(np.int64)[None, :] * 1000
    ids = np.array([f"cam:{i:06d}" for i in range(n_tracks)], dtype=object)
    obs = pd.DataFrame({"track_id": np.repeat(ids, n), "t_ns": t.ravel(), "x_m": x.ravel(), "y_m": y.ravel()})
    tracks = pd.DataFrame({"track_id": ids, "sensor": "cam", "class": "person",
                           "t_start_ns": t[:, 0], "t_end_ns": t[:, -1]})
    return obs, tracks


def areas(area_m, k=20, seed=1):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, area_m, (k, 2))
    return pd.DataFrame({"name": [f"area{i}" for i in range(k)], "kind": "area",
                         "geometry": [shapely.box(x, y, x + 40, y + 30) for x, y in xy]})


def bench_intrinsic(quick):
    rules = rules_from_dict({"MEET": {"enabled": False}, "FOLLOW": {"enabled": False}}, source="bench")
    print("1. intrinsic + Type I")
    for rate in (10, 25):
        n_tracks = 1000 if quick else 2000
        duration = 100.0 if rate == 10 else 40.0
        obs, tracks = walkers(n_tracks, duration, rate, 1000.0)
        objs = areas(1000.0)
        t, ev = best(lambda: engine.extract(obs, tracks, objs, rules))
        # baseline: one track at a time, on 50 tracks, scaled per observation
        ids = tracks["track_id"].to_numpy()[:50]
        parts = [obs[obs["track_id"] == i] for i in ids]
        sub = sum(len(p) for p in parts)
        tb, _ = best(lambda: [engine.extract(p, tracks, objs, rules) for p in parts], repeat=2)
        rate_obs = len(obs) / t
        rate_base = sub / tb
        print(f"   {rate:>2} Hz: {len(obs):>9,} obs, {len(ev):>6,} events in {t:6.3f} s = {rate_obs / 1e6:5.2f} M obs/s"
              f"   (per-track loop: {rate_base / 1e6:5.3f} M obs/s; ratio {rate_obs / rate_base:5.1f}x)")


def all_pairs_same_tick(g, ticks):
    """Baseline: for each sampled tick, distances between every pair of tracks present then."""
    n_pairs = 0
    for k in ticks:
        sel = g["k"] == k
        x, y = g["x"][sel], g["y"][sel]
        d = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
        n_pairs += int((d <= 3.0).sum())
    return n_pairs


def all_pairs_lagged(g, ticks, lag_ticks, chunk=200):
    """Baseline for FOLLOW: for each sampled tick, distances from every sample then to every
    sample of the lag window before it (in chunks, to bound memory)."""
    n_pairs = 0
    for k in ticks:
        a = g["k"] == k
        w = (g["k"] <= k) & (g["k"] >= k - lag_ticks)
        xa, ya, xw, yw = g["x"][a], g["y"][a], g["x"][w], g["y"][w]
        for i in range(0, len(xa), chunk):
            d = np.hypot(xa[i:i + chunk, None] - xw[None, :], ya[i:i + chunk, None] - yw[None, :])
            n_pairs += int((d <= 2.0).sum())
    return n_pairs


def bench_pairs(quick):
    print("2. Type II (MEET + FOLLOW) at constant density (one track per 400 m2), 60 s at 10 Hz")
    rules = load_rules()
    base_cost = None
    sizes = (1000, 2000, 5000) if quick else (1000, 2000, 5000, 10000)
    for n_tracks in sizes:
        area = float(np.sqrt(400.0 * n_tracks))
        obs, tracks = walkers(n_tracks, 60.0, 10, area, seed=n_tracks)
        b = engine.prepare(obs, tracks, rules)
        every = np.ones(b.n_tracks, bool)
        t_grid, g = best(lambda: pairs.resample(b, every), repeat=2)
        t_meet, _ = best(lambda: pairs._meet(b, g, engine.Events(b)), repeat=2)
        t_fol, _ = best(lambda: pairs._follow(b, g, engine.Events(b)), repeat=2)
        out = engine.Events(b)
        pairs.extract(b, out)
        n_ev = sum(len(p["t0"]) for p in out.parts)
        t = t_grid + t_meet + t_fol
        cost = t / len(obs) * 1e9
        base_cost = base_cost or cost
        line = (f"   {n_tracks:>6,} tracks, {len(obs):>9,} obs: {t:6.3f} s (grid {t_grid:.3f}, MEET {t_meet:.3f}, "
                f"FOLLOW {t_fol:.3f}), {n_ev:>5} events, {cost:6.1f} ns/obs = {cost / base_cost:4.2f}x the 1k cost per obs")
        if n_tracks == 5000:
            all_ticks = np.unique(g["k"])
            sample = all_ticks[:: max(1, len(all_ticks) // 12)]
            tb, _ = best(lambda: all_pairs_same_tick(g, sample), repeat=1)
            t_all = tb * len(all_ticks) / len(sample)
            lag_ticks = int(rules.base("FOLLOW").lag_max_s / rules.motion.grid_dt_s)
            mid = all_ticks[len(all_ticks) // 2: len(all_ticks) // 2 + 2]
            tf, _ = best(lambda: all_pairs_lagged(g, mid, lag_ticks), repeat=1)
            t_lag = tf * len(all_ticks) / len(mid)
            line += (f"\n          MEET candidates, all pairs at each tick ({len(sample)} of {len(all_ticks)} ticks timed, "
                     f"scaled): {t_all:8.1f} s vs the index's MEET {t_meet:.3f} s -> {t_all / t_meet:6.0f}x"
                     f"\n          FOLLOW candidates, all pairs over lags 0..{lag_ticks} ticks ({len(mid)} ticks timed, "
                     f"scaled): {t_lag:8.1f} s vs the index's FOLLOW {t_fol:.3f} s -> {t_lag / t_fol:6.0f}x"
                     f"\n          Type II as a whole: {t_all + t_lag:8.1f} s vs {t:.3f} s -> {(t_all + t_lag) / t:6.0f}x")
        print(line)


def calibrate() -> str:
    """How fast this machine is right now: a plain numpy pass, to read the figures against."""
    v = np.random.default_rng(0).random(10_000_000)
    t, _ = best(lambda: np.cumsum(v), repeat=5)
    return f"numpy cumsum of 10M float64: {t * 1e3:.0f} ms (~1 ns per element on an idle core)"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smaller sizes")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cpus; {calibrate()}")
    bench_intrinsic(args.quick)
    bench_pairs(args.quick)
    print(f"load average {os.getloadavg()[0]:.1f}; {calibrate()}")


if __name__ == "__main__":
    main()

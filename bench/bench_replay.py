"""Replay throughput and memory, with baselines measured in the same run.

    python bench/bench_replay.py [--quick] [--obs N] [--big N] [--keep DIR]

A synthetic store (one camera at 25 fps, walkers and cars in two classes, boxes, ground and
WGS84 positions, no chips) is written once, then:
1. store -> .rrd: `write_replay(store, out=...)` for the whole window of N observations (default
   1 million), observations per second, end to end (DuckDB read, grouping, Arrow building,
   send_columns, file written and closed).
2. Baseline A, bare send_columns: the very component arrays the replay sends (boxes, ground
   points and trail segments, map points and trail segments), built beforehand in memory, sent
   with rr.send_columns to an .rrd file. Ratio 1 / A is the replay's overhead.
3. Baseline B, the per-row path: the same data logged with rr.log one row (one instant of one
   entity) at a time, on a subset of the frames, extrapolated to all rows (printed as such).
4. Peak memory of a replay of a --big window (default 10 million observations), measured in a
   fresh subprocess with resource.getrusage (ru_maxrss) and tracemalloc (Python heap peak).
Times are the best of --repeat runs; the machine's load average is printed with them.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from iu_tracks.geo import lvcs_to_geodetic  # noqa: E402
from iu_tracks.store import Site, init_store, writer  # noqa: E402

NS = 1_000_000_000
T0 = 1_767_225_600 * NS
SITE = Site(48.137, 11.575, 519.0)
FPS = 25


def synthetic_block(f0: int, f1: int, per_frame: int = 50, life_frames: int = 750) -> pd.DataFrame:
    """Frames [f0, f1) of the synthetic scene: `per_frame` movers in every frame (25 fps), each
    for `life_frames` frames and then replaced; straight walks (people) and drives (cars) with
    0.05 m noise; boxes through a fixed ground-to-image scale. Deterministic per frame."""
    rng = np.random.default_rng(f0)
    f = np.repeat(np.arange(f0, f1, dtype=np.int64), per_frame)
    lane = np.tile(np.arange(per_frame, dtype=np.int64), f1 - f0)
    phase = (lane * 37) % life_frames
    track_no = ((f + phase) // life_frames) * per_frame + lane
    age = (f + phase) % life_frames
    h = (track_no * 2654435761) % 2**32
    x0 = (h % 1000) / 10.0 - 50.0
    y0 = ((h // 1000) % 1000) / 10.0 - 50.0
    ang = (h % 6283) / 1000.0
    car = (h % 5) == 0
    v = np.where(car, 6.0, 1.3)
    t_s = age / FPS
    n = len(f)
    x = x0 + v * np.cos(ang) * t_s + rng.normal(0, 0.05, n)
    y = y0 + v * np.sin(ang) * t_s + rng.normal(0, 0.05, n)
    llh = lvcs_to_geodetic(SITE.lat0_deg, SITE.lon0_deg, SITE.h0_m).apply(np.column_stack([x, y, np.zeros(n)]))
    w = np.where(car, 90.0, 30.0)
    hh = np.where(car, 50.0, 80.0)
    u = 640 + x * 6.0
    vv = 400 - y * 3.0
    return pd.DataFrame({
        "track_id": "cam:" + pd.Series(track_no).astype(str),
        "sensor": "cam",
        "t": pd.to_datetime(T0 + f * (NS // FPS), utc=True),
        "frame": f + 1,
        "u_px": u, "v_px": vv,
        "box_left_px": u - w / 2, "box_top_px": vv - hh, "box_width_px": w, "box_height_px": hh,
        "x_m": x, "y_m": y, "z_m": 0.0, "lat_deg": llh[:, 0], "lon_deg": llh[:, 1], "h_m": llh[:, 2],
        "speed_mps": v, "class": np.where(car, "car", "person"),
    })


def build_store(path: Path, n_obs: int, per_frame: int = 50, block_frames: int = 40_000) -> None:
    """A store of n_obs synthetic observations (whole frames), written in blocks (bounded memory)."""
    init_store(path, SITE)
    n_frames = -(-n_obs // per_frame)
    with writer(path, "bench") as con:
        con.execute("INSERT INTO sensors VALUES ('cam', 'homography', ?, 1280, 720, now())",
                    [json.dumps({"kind": "homography", "H": [[1 / 6, 0, -640 / 6], [0, -1 / 3, 400 / 3], [0, 0, 1]]})])
        con.execute("CREATE TEMP TABLE _classes (track_id VARCHAR, class VARCHAR)")
        for f0 in range(0, n_frames, block_frames):
            df = synthetic_block(f0, min(f0 + block_frames, n_frames), per_frame)
            cols = [c for c in df.columns if c != "class"]
            con.register("_obs", df)
            con.execute(f"INSERT INTO observations ({', '.join(cols)}) SELECT {', '.join(cols)} FROM _obs")
            con.execute("INSERT INTO _classes SELECT DISTINCT track_id, class FROM _obs")
            con.unregister("_obs")
            del df
        con.execute(
            "INSERT INTO tracks (track_id, sensor, source_id, class, t_start, t_end, n_obs, x_min_m, x_max_m, y_min_m, y_max_m, linked_id) "
            "SELECT o.track_id, 'cam', split_part(o.track_id, ':', 2), any_value(c.class), min(t), max(t), count(*), "
            "min(x_m), max(x_m), min(y_m), max(y_m), o.track_id FROM observations o "
            "JOIN (SELECT DISTINCT * FROM _classes) c USING (track_id) GROUP BY o.track_id"
        )


def best(f, repeat: int):
    ts, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def bare_arrays(store: Path):
    """Everything the replay sends per entity, read and built before timing: (path, times, comps)."""
    import rerun as rr

    from iu_tracks.replay import source
    from iu_tracks.replay.layout import load_layout
    from iu_tracks.replay.source import Scene
    from iu_tracks.replay.stream import ObservationStream

    lay = load_layout()
    con = source.connect(store)
    window, selection = source.resolve_window(con, None, None, None, None, None, 0.0)
    infos = source.read_sensors(con, window, None)
    scene = Scene(window=window, selection=selection, sensors=infos, tracks=source.read_tracks(con, window, None),
                  events=source.read_events(con, window, None), n_obs=0, site=source.read_site(con))
    sends = []

    class Capture:  # stands in for the recording stream: keeps what would be sent
        def send_columns(self, path, times, cols):
            sends.append((path, times, cols))

    stream = ObservationStream(Capture(), lay, scene)
    for lo, hi, _ in source.plan_windows(con, window, None, lay.params.window_rows):
        stream.log_window(source.read_observations(con, lo, hi, None, lay.params.max_gap_s), lo * 1000)
    con.close()
    return sends, rr


def send_bare(sends, out: Path) -> None:
    import rerun as rr

    rec = rr.RecordingStream("bench-bare", recording_id="bare")
    rec.save(str(out))
    for path, times, cols in sends:
        rec.send_columns(path, times, cols)
    rec.flush()
    rec.disconnect()


def per_row(sends, out: Path, max_rows: int) -> tuple[float, int, int]:
    """rr.log one row at a time for the first `max_rows` rows of each entity's sends."""
    import rerun as rr

    from iu_tracks.replay.columns import Batch

    rec = rr.RecordingStream("bench-rows", recording_id="rows")
    rec.save(str(out))
    n_rows = n_inst = 0
    t = time.perf_counter()
    budget = max_rows
    for path, times, cols in sends:
        tcol = times[0].as_arrow_array().cast("int64").to_numpy()
        fcol = times[1].as_arrow_array().to_numpy() if len(times) > 1 else None
        lists = [c.as_arrow_array() for c in cols]
        descs = [c.component_descriptor() for c in cols]
        for i in range(min(len(tcol), budget)):  # the per-row path being measured
            rec.set_time("time", timestamp=np.datetime64(int(tcol[i]), "ns"))
            if fcol is not None:
                rec.set_time("frame", sequence=int(fcol[i]))
            batches = [rr.DescribedComponentBatch(Batch(lst[i].values), d) for lst, d in zip(lists, descs)]
            rec.log(path, batches)
            n_rows += 1
            n_inst += len(lists[0][i].values)
        budget -= min(len(tcol), budget)
        if budget <= 0:
            break
    rec.flush()
    dt = time.perf_counter() - t
    rec.disconnect()
    return dt, n_rows, n_inst


_MEM_CHILD = """
import json, resource, sys, time, tracemalloc
sys.path.insert(0, {repo!r})
tracemalloc.start()
from iu_tracks.replay import write_replay
t = time.perf_counter()
s = write_replay({store!r}, out={out!r})
dt = time.perf_counter() - t
cur, peak = tracemalloc.get_traced_memory()
print(json.dumps({{"seconds": dt, "n": s["n_observations"], "windows": s["windows"], "py_peak": peak,
                  "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}}))
"""


def memory_run(store: Path, out: Path) -> dict:
    code = _MEM_CHILD.format(repo=str(Path(__file__).resolve().parents[1]), store=str(store), out=str(out))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="200k observations, 1M for the memory run")
    ap.add_argument("--obs", type=int, default=1_000_000)
    ap.add_argument("--big", type=int, default=10_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rows", type=int, default=3000, help="rows for the per-row baseline")
    ap.add_argument("--keep", type=Path, help="keep the stores here (reused when present)")
    a = ap.parse_args()
    if a.quick:
        a.obs, a.big, a.repeat = 200_000, 1_000_000, 1
    tmp = Path(tempfile.mkdtemp(prefix="bench-replay-"))
    base = a.keep or tmp
    base.mkdir(parents=True, exist_ok=True)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; rerun-sdk {__import__('rerun').__version__}")
    try:
        store = base / f"store-{a.obs}"
        if not (store / "store.json").exists():
            t = time.perf_counter()
            build_store(store, a.obs)
            print(f"built a store of {a.obs:,} observations in {time.perf_counter() - t:.1f} s")
        from iu_tracks.replay import write_replay

        out = tmp / "replay.rrd"
        dt, summary = best(lambda: write_replay(store, out=out), a.repeat)
        n = summary["n_observations"]
        assert summary["n_boxes"] == n, (summary["n_boxes"], n)
        size = out.stat().st_size
        replay_rate = n / dt
        print(f"1. store -> .rrd   {n:,} obs ({summary['windows']} streamed windows, {len(summary['entities'])} entities) "
              f"in {dt:.2f} s = {replay_rate / 1e6:.2f} M obs/s, {size / 1e6:.0f} MB")
        sends, _ = bare_arrays(store)
        dt_bare, _ = best(lambda: send_bare(sends, tmp / "bare.rrd"), a.repeat)
        bare_rate = n / dt_bare
        print(f"2. bare send_columns of the same arrays: {dt_bare:.2f} s = {bare_rate / 1e6:.2f} M obs/s; "
              f"replay / bare = {replay_rate / bare_rate:.0%}")
        dt_rows, n_rows, n_inst = per_row(sends, tmp / "rows.rrd", a.rows)
        total_rows = sum(len(s[1][0].as_arrow_array()) for s in sends)
        est = dt_rows / n_rows * total_rows
        print(f"3. per-row rr.log: {n_rows:,} rows ({n_inst:,} instances) in {dt_rows:.2f} s; extrapolated to all "
              f"{total_rows:,} rows: {est:.1f} s = {n / est / 1e6:.3f} M obs/s; replay / per-row = {replay_rate / (n / est):.0f}x")
        del sends
        big = base / f"store-{a.big}"
        if not (big / "store.json").exists():
            t = time.perf_counter()
            build_store(big, a.big)
            print(f"built a store of {a.big:,} observations in {time.perf_counter() - t:.1f} s")
        m = memory_run(big, tmp / "big.rrd")
        print(f"4. memory: a {m['n']:,}-observation window ({m['windows']} streamed windows) in {m['seconds']:.1f} s "
              f"= {m['n'] / m['seconds'] / 1e6:.2f} M obs/s; peak RSS {m['maxrss_kb'] / 1024:.0f} MiB, "
              f"Python heap peak {m['py_peak'] / 2**20:.0f} MiB (limit 2048 MiB)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

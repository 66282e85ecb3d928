"""Benchmark of `iu-tracks compact`: query time on a store written by 1,000 small scheduled runs,
before and after compaction, against the same data written in one run. Also the cost of opening
a store (`iu_tracks.store.connect`), against the signature-checked extension loads it replaced.

    python bench/bench_compact.py [--runs 1000] [--rows 2000] [--repeat 5]
    python bench/bench_compact.py --quick          # 100 runs

Each small run is one writer transaction, as an hourly/minutely ingest + extract commits: a batch
of observations of a few tracks, their events and a runs row (generated in DuckDB SQL, no Python
loop per row). The one-run store gets every row in one transaction. Figures: per query, the
median time on each store, and the ratios fragmented / one-run and compacted / one-run; live data
files of each store.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from iu_tracks.commands.compact import compact, file_count  # noqa: E402
from iu_tracks.store import Site, connect, init_store, writer  # noqa: E402

ORIGIN = Site(48.137, 11.575, 519.0)
T0 = "2026-03-02 00:00:00+00"
HZ = 10          # samples per second per track
PER_TRACK = 200  # samples per track (20 s)

QUERIES = {
    "obs per hour": "SELECT date_trunc('hour', t) AS h, count(*), avg(speed_mps) FROM observations GROUP BY 1 ORDER BY 1",
    "window 10 min": "SELECT track_id, count(*) FROM observations WHERE t >= TIMESTAMPTZ '2026-03-02 01:00:00+00' "
                     "AND t < TIMESTAMPTZ '2026-03-02 01:10:00+00' GROUP BY 1",
    "one track": "SELECT t, x_m, y_m FROM observations WHERE track_id = 'cam1:77' ORDER BY t",
    "events per type/h": "SELECT type, date_trunc('hour', t_start), count(*) FROM events GROUP BY 1, 2",
    "runs": "SELECT kind, count(*), max(finished) FROM runs GROUP BY 1",
}


def _write(con, lo: int, hi: int, run: int, n_runs: int = 1) -> None:
    """Observation rows lo..hi (global row numbers), their events, and the rows of runs
    run..run + n_runs - 1, one INSERT per table."""
    con.execute(f"""
        INSERT INTO observations BY NAME
        SELECT 'cam' || (1 + (i // {PER_TRACK}) % 6) || ':' || (i // {PER_TRACK}) AS track_id,
               'cam' || (1 + (i // {PER_TRACK}) % 6) AS sensor,
               TIMESTAMPTZ '{T0}' + to_microseconds(((i // {PER_TRACK}) * 1000000 * {PER_TRACK} // {HZ} // 6)
                                                  + (i % {PER_TRACK}) * (1000000 // {HZ})) AS t,
               (i % {PER_TRACK}) * 0.14 AS x_m, (i // {PER_TRACK}) % 100 * 1.0 AS y_m, 0.0 AS z_m,
               1.4 AS speed_mps, 90.0 AS heading_deg
        FROM range({lo}, {hi}) r(i)""")
    con.execute(f"""
        INSERT INTO events BY NAME
        SELECT 'e' || k AS event_id, CASE WHEN k % 2 = 0 THEN 'START' ELSE 'END' END AS type,
               TIMESTAMPTZ '{T0}' + to_microseconds(k // 2 * 1000000 * {PER_TRACK} // {HZ} // 6) AS t_start,
               TIMESTAMPTZ '{T0}' + to_microseconds(k // 2 * 1000000 * {PER_TRACK} // {HZ} // 6) AS t_end,
               'cam1:' || (k // 2) AS track_a, ['cam1:' || (k // 2)] AS members, '{{}}'::JSON AS attrs,
               1.0 AS score, 'cam1' AS sensor, 'run{run}' AS run_id
        FROM range({2 * lo // PER_TRACK}, {2 * hi // PER_TRACK}) r(k)""")
    con.execute(f"INSERT INTO runs (run_id, kind, started, finished, status) "
                f"SELECT 'run' || r, 'ingest', now(), now(), 'ok' FROM range({run}, {run + n_runs}) t(r)")


def build(store: Path, runs: int, rows: int, one_run: bool) -> float:
    init_store(store, ORIGIN)
    t = time.perf_counter()
    if one_run:
        with writer(store, "bench one run") as con:
            _write(con, 0, runs * rows, 0, runs)
    else:
        for r in range(runs):
            with writer(store, "bench small run") as con:
                _write(con, r * rows, (r + 1) * rows, r)
    return time.perf_counter() - t


def time_queries(store: Path, repeat: int) -> dict[str, float]:
    con = connect(store)
    out = {}
    for name, q in QUERIES.items():
        con.execute(q).fetchall()  # warm: the catalog's metadata, the OS cache
        ts = []
        for _ in range(repeat):
            a = time.perf_counter()
            con.execute(q).fetchall()
            ts.append(time.perf_counter() - a)
        out[name] = statistics.median(ts)
    con.close()
    return out


def open_cost(store: Path, repeat: int) -> tuple[float, float]:
    """Median connect() now, and with the extensions' signatures checked at LOAD (the old way)."""
    import duckdb

    from iu_tracks.store import core, extensions

    def now():
        connect(store).close()

    def signed():
        con = duckdb.connect(config={"autoinstall_known_extensions": False, "autoload_known_extensions": False})
        extensions.load(con)
        con.execute("SET TimeZone = 'UTC'")
        core._attach(con, store, read_only=True)
        con.close()

    res = []
    for f in (now, signed):
        f()
        ts = []
        for _ in range(repeat):
            a = time.perf_counter()
            f()
            ts.append(time.perf_counter() - a)
        res.append(statistics.median(ts))
    return res[0], res[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="small runs (default 1000)")
    ap.add_argument("--rows", type=int, default=2000, help="observations per run (default 2000)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="100 runs")
    args = ap.parse_args(argv)
    runs = 100 if args.quick else args.runs
    root = Path(tempfile.mkdtemp(prefix="iu-bench-compact-"))
    try:
        one, frag = root / "one", root / "frag"
        t_one = build(one, runs, args.rows, one_run=True)
        t_frag = build(frag, runs, args.rows, one_run=False)
        n = connect(one).execute("SELECT count(*) FROM observations").fetchone()[0]
        print(f"{runs} runs x {args.rows} observations = {n:,} rows; write: one run {t_one:.1f} s, "
              f"{runs} small runs {t_frag:.1f} s ({t_frag / runs * 1000:.0f} ms per run)")
        q_one = time_queries(one, args.repeat)
        q_frag = time_queries(frag, args.repeat)
        files_frag = file_count(frag)
        t = time.perf_counter()
        r = compact(frag, keep_days=0.0, grace_hours=0.0)
        t_compact = time.perf_counter() - t
        q_comp = time_queries(frag, args.repeat)
        print(f"live data files: one run {file_count(one)}, small runs {files_frag}, after compact "
              f"{r['files_after']} (compact took {t_compact:.1f} s)")
        print(f"{'query':<20} {'one run':>9} {'small runs':>11} {'compacted':>10} {'small/one':>10} {'compacted/one':>14}")
        for name in QUERIES:
            a, b, c = q_one[name], q_frag[name], q_comp[name]
            print(f"{name:<20} {a * 1000:7.1f}ms {b * 1000:9.1f}ms {c * 1000:8.1f}ms {b / a:9.1f}x {c / a:13.1f}x")
        tot = [sum(q.values()) for q in (q_one, q_frag, q_comp)]
        print(f"{'all queries':<20} {tot[0] * 1000:7.1f}ms {tot[1] * 1000:9.1f}ms {tot[2] * 1000:8.1f}ms "
              f"{tot[1] / tot[0]:9.1f}x {tot[2] / tot[0]:13.1f}x")
        now, signed = open_cost(one, args.repeat)
        print(f"store open (connect, read-only): {now * 1000:.0f} ms; with extension signatures checked "
              f"{signed * 1000:.0f} ms ({signed / now:.1f}x)")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

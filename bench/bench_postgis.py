"""Type II against what an analyst would otherwise run: PostGIS trajectories and ST_CPAWithin.

    python bench/bench_postgis.py [--quick] [--tracks 2000] [--samples 600]

The same tracks (walkers at 10 Hz, 600 samples each, one track per 400 m2, as in bench_events.py)
go two ways:
- PostGIS (Debian's postgresql-15-postgis-3, through `psql` on the local socket): one row per
  track, a LINESTRINGM (M = seconds since the scene's start) with an n-D GiST index
  (gist_geometry_ops_nd: x, y and M), and the self-join
      a.id < b.id AND a.geom &&& ST_Expand(b.geom, d, d, 0, 0) AND ST_CPAWithin(a.geom, b.geom, d)
  with d = MEET.d_meet_m: the pairs that ever come within d of each other at the same time. That
  is only the candidate test of MEET: it says nothing of speeds, durations, FOLLOW or where.
- ours: the whole Type II extraction (engine.extract with MEET and FOLLOW only, from the
  observation frame to the event frame: binning, motion, the grid index, MEET and FOLLOW).
Target: ours >= 50x faster. The load into PostGIS and the index build are timed and printed but
not counted. A scratch database is created and dropped; without psql or PostGIS the benchmark
says so and exits 0.
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_events import NS, best, calibrate, walkers  # noqa: E402

from iu_tracks.events import engine  # noqa: E402
from iu_tracks.events.rules import load_rules, rules_from_dict  # noqa: E402

SOCKET = os.environ.get("PGHOST", "/var/run/postgresql")
TYPE2_ONLY = ("START", "END", "STOP", "TURN", "SPEED_CHANGE", "ENTER", "EXIT", "DWELL", "APPROACH", "DEPART")


class NoPostGIS(Exception):
    pass


def psql(db: str, sql: str, stdin: bytes | None = None) -> str:
    r = subprocess.run(["psql", "-h", SOCKET, "-d", db, "-X", "-q", "-At", "-v", "ON_ERROR_STOP=1", "-c", sql],
                       input=stdin, capture_output=True)
    if r.returncode != 0:
        raise RuntimeError(f"psql failed on {sql[:80]!r}: {r.stderr.decode().strip()}")
    return r.stdout.decode()


def create_db(db: str) -> None:
    if shutil.which("psql") is None:
        raise NoPostGIS("psql is not on PATH (apt-get install -y postgresql-15 postgresql-15-postgis-3)")
    try:
        psql("postgres", f"CREATE DATABASE {db}")
    except RuntimeError as e:
        raise NoPostGIS(f"no PostgreSQL server to use at {SOCKET}: {e}") from None
    try:
        psql(db, "CREATE EXTENSION postgis")
    except RuntimeError as e:
        drop_db(db)
        raise NoPostGIS(f"PostGIS is not installed (apt-get install -y postgresql-15-postgis-3): {e}") from None


def drop_db(db: str) -> None:
    psql("postgres", f"DROP DATABASE IF EXISTS {db}")


def load_tracks(db: str, obs: pd.DataFrame, t0_ns: int) -> float:
    """Points by COPY, then one LINESTRINGM per track (M = seconds since t0_ns) and the n-D index."""
    tid = obs["track_id"].astype("category").cat.codes.to_numpy()
    pts = pd.DataFrame({"id": tid, "m": (obs["t_ns"].to_numpy() - t0_ns) / NS,
                        "x": obs["x_m"].to_numpy(), "y": obs["y_m"].to_numpy()})
    buf = io.BytesIO()
    pts.to_csv(buf, index=False, header=False, float_format="%.4f")
    t = time.perf_counter()
    psql(db, "CREATE TABLE pts (id int, m float8, x float8, y float8)")
    psql(db, "COPY pts FROM STDIN (FORMAT csv)", stdin=buf.getvalue())
    psql(db, "CREATE TABLE tr AS SELECT id, ST_MakeLine(ST_MakePointM(x, y, m) ORDER BY m) AS geom FROM pts GROUP BY id;"
             "CREATE INDEX tr_geom ON tr USING GIST (geom gist_geometry_ops_nd); ANALYZE tr;")
    return time.perf_counter() - t


def cpa_pairs(db: str, d_m: float) -> set:
    sql = ("COPY (SELECT a.id, b.id FROM tr a JOIN tr b ON a.id < b.id "
           f"AND a.geom &&& ST_Expand(b.geom, {d_m}, {d_m}, 0, 0) AND ST_CPAWithin(a.geom, b.geom, {d_m})) TO STDOUT")
    out = psql(db, sql)
    return {tuple(map(int, ln.split("\t"))) for ln in out.splitlines() if ln}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="500 tracks instead of 2000")
    ap.add_argument("--tracks", type=int, default=None, help="number of tracks (default 2000; 500 with --quick)")
    ap.add_argument("--samples", type=int, default=600, help="samples per track at 10 Hz (default 600)")
    args = ap.parse_args()
    n_tracks = args.tracks or (500 if args.quick else 2000)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cpus; {calibrate()}")
    area = float(np.sqrt(400.0 * n_tracks))
    obs, tracks = walkers(n_tracks, args.samples / 10.0, 10, area, seed=n_tracks)
    base = load_rules()
    d = base.base("MEET").d_meet_m
    rules = rules_from_dict({k: {"enabled": False} for k in TYPE2_ONLY}, source="bench: Type II only")
    t_ours, ev = best(lambda: engine.extract(obs, tracks, None, rules), repeat=3)
    n_meet = int((ev["type"] == "MEET").sum())
    print(f"{n_tracks:,} tracks x {args.samples} samples ({len(obs):,} obs), d = {d} m")
    print(f"   ours, whole Type II (MEET + FOLLOW): {t_ours:7.3f} s, {n_meet} MEET, {len(ev) - n_meet} FOLLOW")

    db = f"iu_tracks_bench_{os.getpid()}"
    try:
        create_db(db)
    except NoPostGIS as e:
        print(f"   PostGIS comparison skipped: {e}")
        return 0
    try:
        t_load = load_tracks(db, obs, int(obs["t_ns"].min()))
        version = psql(db, "SELECT postgis_lib_version()").strip()
        t_pg, got = best(lambda: cpa_pairs(db, d), repeat=1)
    finally:
        drop_db(db)
    print(f"   PostGIS {version}: load + LINESTRINGM + n-D GiST index {t_load:6.2f} s (not counted); "
          f"ST_CPAWithin self-join {t_pg:8.2f} s, {len(got):,} pairs within {d} m")
    print(f"   -> ours {t_pg / t_ours:6.1f}x as fast [{'met' if t_pg >= 50 * t_ours else 'MISSED'}: >= 50x]")
    # cross-check: a MEET pair comes within d_meet (on the bins' mean positions) at the same time
    code = {tid: i for i, tid in enumerate(sorted(tracks["track_id"]))}
    meet = ev[ev["type"] == "MEET"]
    ours = {tuple(sorted((code[a], code[b]))) for a, b in zip(meet["track_a"], meet["track_b"])}
    if ours:
        print(f"   {len(ours & got)} of our {len(ours)} MEET pairs are among PostGIS' CPA pairs "
              f"(the others: within d only on noisy raw fixes vs our window means, or the reverse)")
    else:
        print("   (no MEET here: the walkers stand at random times and places, so two rarely stand together; "
              "the CPA pairs are walkers passing within d)")
    print(f"load average {os.getloadavg()[0]:.1f}; {calibrate()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

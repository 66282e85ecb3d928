"""Undoing an ingest: `forget` and `ingest --replace` against the ingest they undo.

A store holds file A (--rows rows: --tracks tracks) and file B (a tenth of A's rows, half of its
tracks continuing A's); then B is forgotten, B ingested again with --replace, and A forgotten.
Each step's wall and CPU time is printed beside the ingest of the same file in the same run (the
baseline): forgetting should cost a fraction of ingesting.

    python bench/bench_forget.py --rows 1000000
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from iu_tracks.ingest import undo  # noqa: E402
from iu_tracks.ingest.pipeline import ingest_file  # noqa: E402
from iu_tracks.ingest.readers import ReadOptions  # noqa: E402
from iu_tracks.store import Site, connect, init_store, transact, writer  # noqa: E402

START_NS = 1780322400 * 10**9


def write_mot(path: Path, frames: range, tracks: range) -> None:
    import numpy as np

    f, i = np.meshgrid(np.asarray(frames), np.asarray(tracks), indexing="ij")
    f, i = f.ravel(), i.ravel()
    x, y = 100 + 0.3 * f + 5 * (i % 50), 200 + 7 * (i // 50)
    cols = [f, i, x, y, np.full(f.size, 30), np.full(f.size, 60), np.ones(f.size, int)]
    np.savetxt(path, np.column_stack(cols + [np.full(f.size, -1)] * 3), fmt="%g", delimiter=",")


def timed(fn):
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rows", type=int, default=1_000_000, help="rows of file A (default 1,000,000)")
    p.add_argument("--tracks", type=int, default=1000, help="tracks of file A (default 1000)")
    args = p.parse_args(argv)
    frames = max(args.rows // args.tracks, 2)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        a, b = d / "a.txt", d / "b.txt"
        write_mot(a, range(1, frames + 1), range(1, args.tracks + 1))
        write_mot(b, range(frames + 1, frames + 1 + frames // 5), range(args.tracks // 2, args.tracks // 2 + args.tracks // 2))
        store = d / "s"
        init_store(store, Site(49.8728, 8.6512, 150.0))
        with writer(store, "bench") as con:
            con.execute("""INSERT INTO sensors VALUES ('cam', 'homography', '{"kind": "homography",
                "H": [[1,0,0],[0,1,0],[0,0,1]]}', NULL, NULL, now())""")
        opts = ReadOptions(fps=10, start_ns=START_NS)
        ra, wa, ca = timed(lambda: ingest_file(store, a, "cam", "mot", opts))
        rb, wb, cb = timed(lambda: ingest_file(store, b, "cam", "mot", opts))
        print(f"load average {os.getloadavg()[0]:.1f}; A {ra.n_written:,} rows, B {rb.n_written:,} rows")
        print(f"  ingest A   {wa:7.2f} s wall {ca:7.2f} s CPU  (baseline)")
        print(f"  ingest B   {wb:7.2f} s wall {cb:7.2f} s CPU  (baseline)")
        _, w, c = timed(lambda: transact(store, lambda con: undo.forget(con, rb.ingest_id)))
        print(f"  forget B   {w:7.2f} s wall {c:7.2f} s CPU  = {w / wb:.2f} x ingest B")
        rb2 = ingest_file(store, b, "cam", "mot", opts)
        _, w, c = timed(lambda: ingest_file(store, b, "cam", "mot", opts, replace=True))
        print(f"  replace B  {w:7.2f} s wall {c:7.2f} s CPU  = {w / wb:.2f} x ingest B (forget {rb2.ingest_id[-8:]} + ingest)")
        ida = ra.ingest_id
        _, w, c = timed(lambda: transact(store, lambda con: undo.forget(con, ida)))
        print(f"  forget A   {w:7.2f} s wall {c:7.2f} s CPU  = {w / wa:.2f} x ingest A")
        n = connect(store).execute("SELECT count(*) FROM observations").fetchone()[0]
        assert n == rb.n_written, n  # B's rows are left
        print(f"  rows left {n:,} (B's)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

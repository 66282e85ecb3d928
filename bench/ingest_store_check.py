"""Are two checkouts' ingests the same? One MOT file ingested by each (`python -m iu_tracks
ingest` in a fresh process, as bench_process runs it), then every stored observation, track and
ingest count compared row by row (ids of the run and times of day aside).

    .venv/bin/python bench/ingest_store_check.py BASELINE_CHECKOUT [--tracks 400] [--work DIR]

Prints, per table, the rows and whether they are identical (bit for bit: floats compared as
their IEEE values) or the largest difference of each float column that differs; exits 1 if any
table differs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_ingest import gen_mot, new_store  # noqa: E402
from bench_process import START_ISO, run  # noqa: E402

# (table, columns compared, order)
TABLES = (
    ("observations", "* EXCLUDE (ingest_id)", "track_id, t"),
    ("tracks", "* EXCLUDE (ingest_id)", "track_id"),
    ("ingests", "file, sha256, sensor, format, n_rows, n_valid, n_rejected", "file"),
)


def ingest(checkout: Path, work: Path, mot: Path, name: str) -> Path:
    store = new_store(work / f"check_{name}")
    run(checkout, ["ingest", str(store), str(mot), "--sensor", "cam", "--format", "mot", "--fps", "25",
                   "--start", START_ISO])
    return store


def compare(this: Path, base: Path) -> bool:
    from iu_tracks.store.core import CATALOG, _raw_connection, attach_statement

    con = _raw_connection(spatial=False)
    for alias, store in (("a", this), ("b", base)):
        con.execute(attach_statement(store, read_only=True).replace(f" AS {CATALOG} (", f" AS {alias} (", 1))
    same = True
    for table, cols, order in TABLES:
        n_a = con.execute(f"SELECT count(*) FROM a.{table}").fetchone()[0]
        n_b = con.execute(f"SELECT count(*) FROM b.{table}").fetchone()[0]
        diff = con.execute(f"SELECT count(*) FROM ((SELECT {cols} FROM a.{table} EXCEPT ALL SELECT {cols} FROM b.{table}) "
                           f"UNION ALL (SELECT {cols} FROM b.{table} EXCEPT ALL SELECT {cols} FROM a.{table}))").fetchone()[0]
        ok = n_a == n_b and diff == 0
        same &= ok
        print(f"   {table:<13} {n_a} / {n_b} rows: {'identical' if ok else f'{diff} rows differ'}")
        if not ok and n_a == n_b:
            names = [r[0] for r in con.execute(f"DESCRIBE SELECT {cols} FROM a.{table}").fetchall()]
            types = [r[1] for r in con.execute(f"DESCRIBE SELECT {cols} FROM a.{table}").fetchall()]
            key = [k.strip() for k in order.split(",")]
            for c, ty in zip(names, types):
                if c in key:
                    continue
                j = " AND ".join(f"x.{k} = y.{k}" for k in key)
                if ty == "DOUBLE":
                    q = f"SELECT count(*), max(abs(x.{c} - y.{c})) FROM a.{table} x JOIN b.{table} y ON {j} " \
                        f"WHERE x.{c} IS DISTINCT FROM y.{c}"
                else:
                    q = f"SELECT count(*), NULL FROM a.{table} x JOIN b.{table} y ON {j} WHERE x.{c} IS DISTINCT FROM y.{c}"
                k, d = con.execute(q).fetchone()
                if k:
                    print(f"      {c}: {k} differ" + (f", largest by {d:.3g}" if d is not None else ""))
    return same


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("baseline", type=Path)
    ap.add_argument("--tracks", type=int, default=2000)
    ap.add_argument("--samples", type=int, default=1500)
    ap.add_argument("--work", type=Path, default=Path("/tmp/ingest_store_check"))
    a = ap.parse_args(argv)
    a.work.mkdir(parents=True, exist_ok=True)
    mot = a.work / f"mot_{a.tracks}x{a.samples}.txt"
    if not mot.exists():
        gen_mot(mot, a.tracks * a.samples, length=a.samples)
    this = ingest(REPO, a.work, mot, "this")
    base = ingest(a.baseline.resolve(), a.work, mot, "base")
    print(f"== stores ingested from {mot.name} by {REPO} and {a.baseline}")
    return 0 if compare(this, base) else 1


if __name__ == "__main__":
    sys.exit(main())

"""Shared parts of the fault suite (bench/bench_faults.py, tests/test_store_faults.py): inputs,
the commands under test, a store's content by value, and concurrent readers checked against
the snapshot they read.

    python bench/_faults.py reader KIND STORE SECONDS    # one reader process (KIND: api, attach)

A reader answers READ_SQL in one statement (one DuckDB transaction: one DuckLake snapshot) and
records the snapshot id beside the answer; `check_answers` then reads each snapshot again with
`--as-of` (a connection attached at SNAPSHOT_VERSION) and compares. A partial view (a commit's
inserts without its deletes, a table read before a commit and another after it) gives an answer
that no snapshot has.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

START = "2026-06-01T14:00:00Z"
ORIGIN = "49.8728,8.6512,150"
IDENTITY_H = "1 0 0\n0 1 0\n0 0 1\n"
# a window of the data for the windowed re-extracts (the inputs span 0 .. frames / 10 s)
WINDOW = ("2026-06-01T14:00:05Z", "2026-06-01T14:00:25Z")

# the answer a reader checks: every table a writer changes, by count and by content of the rows
# read from the files (a count alone may be answered from the catalog's statistics)
READ_SQL = """SELECT (SELECT id FROM ducklake_current_snapshot('lake')) AS snapshot,
 (SELECT count(*) FROM observations) AS obs, (SELECT round(sum(x_m), 2) FROM observations) AS obs_x,
 (SELECT count(*) FROM tracks) AS tracks, (SELECT sum(n_obs) FROM tracks) AS track_obs,
 (SELECT count(*) FROM events) AS events, (SELECT sum(hash(event_id)) % 1000000007 FROM events) AS event_ids,
 (SELECT count(*) FROM event_members) AS members, (SELECT count(*) FROM runs) AS runs,
 (SELECT count(DISTINCT run_id) FROM runs) AS run_ids, (SELECT count(*) FROM ingests) AS ingests"""
FIELDS = ["snapshot", "obs", "obs_x", "tracks", "track_obs", "events", "event_ids", "members", "runs", "run_ids",
          "ingests"]


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "iu_tracks", *map(str, args)]


def write_mot(path, n_tracks: int, n_frames: int, first_id: int = 1, seed: int = 0) -> int:
    """A MOT file of n_tracks x n_frames boxes moving at 5 px/frame (vectorised); the row count."""
    rng = np.random.default_rng(seed)
    frame = np.tile(np.arange(1, n_frames + 1), n_tracks)
    ident = np.repeat(np.arange(first_id, first_id + n_tracks), n_frames)
    left = rng.uniform(0, 1000, n_tracks).repeat(n_frames) + 0.5 * frame
    top = rng.uniform(0, 500, n_tracks).repeat(n_frames) + 0.2 * frame
    one = np.ones_like(left)
    table = np.column_stack([frame, ident, left, top, 30 * one, 60 * one, one, -one, -one, -one])
    np.savetxt(path, table, fmt=["%d", "%d", "%.2f", "%.2f", "%.1f", "%.1f", "%d", "%d", "%d", "%d"], delimiter=",")
    return len(table)


def run(args, timeout=600, check=True) -> subprocess.CompletedProcess:
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    if check and p.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, args))} exited {p.returncode}:\n{p.stderr[-2000:]}")
    return p


def make_store(store: Path, work: Path) -> Path:
    """An empty store with one sensor 'cam' whose homography is the identity."""
    h = work / "H.txt"
    h.write_text(IDENTITY_H)
    run(cli("init", store, "--origin", ORIGIN, "-q"))
    run(cli("sensor", "add", store, "cam", "--homography", h, "-q"))
    return store


def ingest_cmd(store, path) -> list[str]:
    return cli("ingest", store, path, "--sensor", "cam", "--format", "mot", "--fps", "10", "--start", START, "-q")


def extract_cmd(store, windowed: bool = False) -> list[str]:
    return cli("extract", store, "-q", *(("--since", WINDOW[0], "--until", WINDOW[1]) if windowed else ()))


def compact_cmd(store, grace_hours: float = 1.0, keep_days: float = 7.0) -> list[str]:
    return cli("compact", store, "--grace-hours", grace_hours, "--keep-snapshots", keep_days, "-q")


# columns that differ between two runs of the same command (ids and clocks of the run itself)
VOLATILE = {"run_id", "ingest_id", "started", "finished", "command", "details", "added", "created", "linked_id"}


def content(store) -> dict:
    """What the store holds, by value: per table the row count and a digest of its rows sorted,
    without the columns that name or time the run (VOLATILE); runs by (kind, status). Two
    stores with the same content answer every query alike but for run ids and times."""
    from iu_tracks.store import connect

    con = connect(store, spatial=False)
    out = {}
    try:
        for (t,) in con.execute("SHOW TABLES").fetchall():
            cols = [c for (c,) in con.execute(
                "SELECT column_name FROM duckdb_columns() WHERE database_name = 'lake' AND table_name = ? "
                "AND data_type NOT IN ('GEOMETRY', 'BLOB') ORDER BY column_index", [t]).fetchall() if c not in VOLATILE]
            if t == "runs":
                cols = ["kind", "status"]
            body = ", ".join(f'CAST("{c}" AS VARCHAR)' for c in cols) or "1"
            rows = con.execute(f'SELECT {body} FROM "{t}"').fetchall()
            digest = hashlib.sha256(repr(sorted(map(repr, rows))).encode()).hexdigest()[:16]
            out[t] = (len(rows), digest)
    finally:
        con.close()
    return out


# ---- concurrent readers ------------------------------------------------------------------------

def _reader_connection(kind: str, store: str):
    if kind == "api":
        import iu_tracks

        return iu_tracks.connect(store)
    import duckdb

    from iu_tracks.store import attach_statement
    from iu_tracks.store import extensions

    con = duckdb.connect(config=dict(extensions.CONNECTION_CONFIG))  # a plain client: its own ATTACH
    extensions.load(con, ["ducklake", "sqlite"])
    con.execute(attach_statement(store))
    con.execute("USE lake")
    return con


def reader_main(kind: str, store: str, seconds: float) -> None:
    """Query READ_SQL until `seconds` pass; print one JSON answer (or error) a line."""
    con = _reader_connection(kind, store)
    deadline = time.time() + seconds
    while time.time() < deadline:
        try:
            row = con.execute(READ_SQL).fetchone()
            print(json.dumps({"kind": kind, "answer": [_plain(v) for v in row]}), flush=True)
        except Exception as exc:  # noqa: BLE001 - every failure of a reader is a finding
            print(json.dumps({"kind": kind, "error": f"{type(exc).__name__}: {exc}"[:500]}), flush=True)


def _plain(v):
    return v if v is None or isinstance(v, (int, str)) else float(v) if not isinstance(v, int) else int(v)


def sql_answer(store) -> dict:
    """READ_SQL through `iu-tracks sql` (a process per query)."""
    p = run(cli("sql", store, READ_SQL, "--format", "json"), check=False)
    if p.returncode != 0:
        return {"kind": "sql", "error": p.stderr.strip()[-500:]}
    row = json.loads(p.stdout)[0]
    return {"kind": "sql", "answer": [_plain(row[f]) for f in FIELDS]}


def start_readers(store, seconds: float, kinds=("api", "attach")) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, __file__, "reader", k, str(store), str(seconds)], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for k in kinds]


def collect(procs) -> list[dict]:
    out = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=600)
        if p.returncode != 0:
            out.append({"kind": "reader", "error": stderr.strip()[-500:]})
        out += [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    return out


def check_answers(store, answers: list[dict]) -> dict:
    """Each answer against the same query `--as-of` its snapshot: partial views, errors, queries."""
    from iu_tracks.store import connect

    truth, bad, errors = {}, [], [a for a in answers if "error" in a]
    for a in answers:
        if "answer" not in a:
            continue
        s = a["answer"][0]
        if s not in truth:
            con = connect(store, as_of=f"SNAPSHOT_VERSION {int(s)}", spatial=False)
            truth[s] = [_plain(v) for v in con.execute(READ_SQL).fetchone()]
            con.close()
        if a["answer"][1:] != truth[s][1:]:
            bad.append({"kind": a["kind"], "seen": dict(zip(FIELDS, a["answer"])), "snapshot": dict(zip(FIELDS, truth[s]))})
    by_kind = {}
    for a in answers:
        by_kind[a["kind"]] = by_kind.get(a["kind"], 0) + 1
    return {"queries": len(answers), "by_kind": by_kind, "snapshots": len(truth), "partial": bad, "errors": errors}


if __name__ == "__main__" and len(sys.argv) == 5 and sys.argv[1] == "reader":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    reader_main(sys.argv[2], sys.argv[3], float(sys.argv[4]))

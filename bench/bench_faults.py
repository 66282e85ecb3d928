"""The fault suite: kill -9 at random points of ingest, extract and compact; concurrent readers
checked against the snapshot they read during every writer; a full disk.

    python bench/bench_faults.py                       # 50 kills of each writer, readers, disk full
    python bench/bench_faults.py --trials 100 --reader-seconds 300
    python bench/bench_faults.py --quick               # 3 kills each, 20 s of readers (the test's)

Kills: each writer runs once unkilled on a copy of a base store (its "after" state, and its
duration d); then, per trial, on a fresh copy it is killed (SIGKILL) at a uniformly random time
in [0.1 d, 1.1 d], the copy's content (bench/_faults.py `content`: every table's rows by value)
must be the before or the after state, and the same command run again must reach the after
state (convergence). Figures: trials, how many kills landed while the writer held the lock,
before / after / other outcomes, converged.

Readers: two reader processes (the Python API `iu_tracks.connect`, and a plain DuckDB client
with `attach_statement`) and `iu-tracks sql` (a process a query) query the store while a writer
loop runs ingest, an incremental extract, a windowed re-extract and compact; every answer is
checked against the same query `--as-of` the snapshot it read. Target: 0 partial views in >=
5,000 queries (--reader-seconds sets how long; the count depends on the machine's load).

Disk full: the base store copied onto a small tmpfs (`mount -t tmpfs`, needs root; skipped
with the reason otherwise), an ingest bigger than the space left, then an extract and a
compact with the disk full: no traceback, exit status 1 or 0, and the store as before (or,
for a writer that fitted, its after state).

Hook for the reader/TOML fuzz (another part of the suite): `FUZZ_HOOK`, a callable(store,
quick) -> dict of figures, is run last when set (None here).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _faults as F  # noqa: E402

FUZZ_HOOK = None  # callable(store, quick) -> dict: the fuzz of readers and TOML loaders, when it exists


def build_base(work: Path, quick: bool) -> dict:
    """A base store (two ingests, extracted, a windowed re-extract: files, inlined rows, deletions)
    and the inputs of the writers under test."""
    n_frames = 150 if quick else 600
    files = []
    for i in range(8):
        p = work / f"in{i}.txt"
        F.write_mot(p, 8 if i else 12, n_frames, first_id=100 * (i + 1), seed=i)
        files.append(p)
    base = F.make_store(work / "base", work)
    for p in files[:2]:
        F.run(F.ingest_cmd(base, p))
        F.run(F.extract_cmd(base))
    F.run(F.extract_cmd(base, windowed=True))
    big = work / "big.txt"
    F.write_mot(big, 60 if quick else 120, n_frames * 2, first_id=10_000, seed=99)
    return {"base": base, "files": files, "big": big}


def _copy(src: Path, dst: Path) -> Path:
    if dst.exists():
        shutil.rmtree(dst)
    subprocess.run(["cp", "-a", str(src), str(dst)], check=True)
    return dst


def _same_but_runs(a: dict, b: dict) -> bool:
    """Equal content but for the runs table's count (a re-run records its own run)."""
    return {k: v for k, v in a.items() if k != "runs"} == {k: v for k, v in b.items() if k != "runs"}


def _writers(ctx: dict, work: Path) -> dict:
    """Each writer under test: (prepare(store) run before it, command(store))."""
    def pending_ingest(store):
        F.run(F.ingest_cmd(store, ctx["files"][2]))

    return {
        "ingest": (None, lambda s: F.ingest_cmd(s, ctx["big"])),
        "extract": (pending_ingest, lambda s: F.extract_cmd(s)),
        "extract-window": (None, lambda s: F.extract_cmd(s, windowed=True)),
        "compact": (None, lambda s: F.compact_cmd(s, grace_hours=0.0, keep_days=0.0)),
    }


def _lock_held(store: Path) -> bool:
    try:
        return (store / "writer.lock").stat().st_size > 0
    except OSError:
        return False


def kill_trials(ctx: dict, work: Path, trials: int, rng: random.Random, only=None) -> dict:
    out = {}
    for name, (prepare, command) in _writers(ctx, work).items():
        if only and name not in only:
            continue
        start = _copy(ctx["base"], work / f"{name}-start")
        if prepare:
            prepare(start)
        before = F.content(start)
        ref = _copy(start, work / f"{name}-ref")
        t0 = time.perf_counter()
        F.run(command(ref))
        d = time.perf_counter() - t0
        after = F.content(ref)
        stats = {"trials": 0, "held_lock": 0, "before": 0, "after": 0, "other": 0, "converged": 0, "duration_s": d,
                 "failures": []}
        for k in range(trials):
            store = _copy(start, work / f"{name}-trial")
            proc = subprocess.Popen(command(store), cwd=F.ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            deadline = time.perf_counter() + rng.uniform(0.1, 1.1) * d
            held = False
            while proc.poll() is None and time.perf_counter() < deadline:
                held = held or _lock_held(store)
                time.sleep(0.01)
            held = held or _lock_held(store)
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            got = F.content(store)
            stats["trials"] += 1
            stats["held_lock"] += held
            outcome = "before" if got == before else "after" if got == after else "other"
            stats[outcome] += 1
            if outcome == "other":
                stats["failures"].append({"trial": k, "content": got})
            F.run(command(store))  # the scheduler's retry
            if _same_but_runs(F.content(store), after):
                stats["converged"] += 1
            else:
                stats["failures"].append({"trial": k, "not_converged": F.content(store)})
        out[name] = stats
    return out


def reader_phase(ctx: dict, work: Path, seconds: float, per_kind: int = 1) -> dict:
    """Readers during a loop of every writer; each answer checked against its snapshot."""
    store = _copy(ctx["base"], work / "readers")
    procs = F.start_readers(store, seconds, kinds=("api", "attach") * per_kind)
    answers, stop = [], threading.Event()

    def sql_loop():
        while not stop.is_set():
            answers.append(F.sql_answer(store))

    th = threading.Thread(target=sql_loop, daemon=True)
    th.start()
    t_end = time.time() + seconds - 2
    steps, i = {}, 2
    while time.time() < t_end or not steps:  # at least one round of every writer
        cmds = [("ingest", F.ingest_cmd(store, ctx["files"][i % len(ctx["files"])])), ("extract", F.extract_cmd(store)),
                ("extract-window", F.extract_cmd(store, windowed=True)), ("compact", F.compact_cmd(store))]
        for name, cmd in cmds:
            if time.time() >= t_end and steps.get("compact"):
                break
            F.run(cmd)
            steps[name] = steps.get(name, 0) + 1
        i += 1
    stop.set()
    answers += F.collect(procs)
    th.join(timeout=120)
    r = F.check_answers(store, answers)
    r["writer_steps"] = steps
    return r


def _mount_tmpfs(path: Path, size: str) -> str | None:
    """None when mounted; else why not."""
    if os.geteuid() != 0:
        return "not root"
    path.mkdir(parents=True, exist_ok=True)
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, text=True)
    return None if p.returncode == 0 else (p.stderr.strip() or f"mount exited {p.returncode}")


def disk_full(ctx: dict, work: Path) -> dict:
    mnt = work / "tmpfs"
    base_bytes = sum(f.stat().st_size for f in ctx["base"].rglob("*") if f.is_file())
    why = _mount_tmpfs(mnt, f"{base_bytes + (2 << 20)}")
    if why:
        return {"skipped": f"cannot mount a tmpfs: {why}"}
    try:
        store = _copy(ctx["base"], mnt / "store")
        shutil.copy(ctx["files"][3], mnt / "small.txt")
        results = []
        filler = mnt / "filler"
        cases = [("ingest (bigger than the space)", F.ingest_cmd(store, ctx["big"]), 0),
                 ("ingest (disk full)", F.ingest_cmd(store, mnt / "small.txt"), None),
                 ("extract (disk full)", F.extract_cmd(store), None),
                 ("extract-window (disk full)", F.extract_cmd(store, windowed=True), None),
                 ("compact (disk full)", F.compact_cmd(store, grace_hours=0.0, keep_days=0.0), None)]
        for name, cmd, leave in cases:
            if leave is None:  # fill what is left, but for a few kB
                with open(filler, "ab") as fh:
                    free = os.statvfs(mnt).f_bavail * os.statvfs(mnt).f_frsize
                    fh.write(b"\0" * max(0, free - (16 << 10)))
            before = F.content(store)
            p = F.run(cmd, check=False)
            got = F.content(store)
            results.append({"case": name, "exit": p.returncode, "traceback": "Traceback" in p.stderr,
                            "unchanged": got == before, "message": p.stderr.strip().splitlines()[-1:] if p.stderr else []})
        return {"cases": results}
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def report(res: dict) -> None:
    print(f"load average at the start: {res['load_start']}, at the end: {res['load_end']}")
    if "kills" in res:
        print("\nkill -9 (SIGKILL at a random point in [0.1, 1.1] x the unkilled run's duration)")
        print(f"{'writer':<15}{'trials':>7}{'in lock':>9}{'before':>8}{'after':>7}{'other':>7}{'converged':>11}{'run s':>7}")
        for name, s in res["kills"].items():
            print(f"{name:<15}{s['trials']:>7}{s['held_lock']:>9}{s['before']:>8}{s['after']:>7}{s['other']:>7}"
                  f"{s['converged']:>11}{s['duration_s']:>7.1f}")
        tot = sum(s["trials"] for s in res["kills"].values())
        ok = sum(s["before"] + s["after"] for s in res["kills"].values())
        conv = sum(s["converged"] for s in res["kills"].values())
        print(f"total {tot} trials: {100 * ok / max(tot, 1):.1f} % before-or-after, {100 * conv / max(tot, 1):.1f} % "
              f"converged (target 100 % of >= 150)")
    if "readers" in res:
        r = res["readers"]
        print(f"\nreaders: {r['queries']} queries ({r['by_kind']}) over {r['snapshots']} snapshots during "
              f"{r['writer_steps']}: {len(r['partial'])} partial views, {len(r['errors'])} errors "
              "(target 0 partial in >= 5,000)")
        for p in r["partial"][:3] + r["errors"][:3]:
            print("  ", json.dumps(p)[:400])
    if "disk_full" in res:
        d = res["disk_full"]
        print("\ndisk full:", d.get("skipped", ""))
        for c in d.get("cases", []):
            print(f"  {c['case']:<32} exit {c['exit']}  traceback {c['traceback']}  store unchanged {c['unchanged']}  "
                  f"{' '.join(c['message'])[:120]}")
    if "fuzz" in res:
        print("\nfuzz:", res["fuzz"])


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=None, help="kills of each writer (default 50; --quick 3)")
    p.add_argument("--reader-seconds", type=float, default=None, help="readers' run (default 300; --quick 20)")
    p.add_argument("--readers", type=int, default=1, metavar="N",
                   help="reader processes of each kind (API, plain ATTACH; default 1)")
    p.add_argument("--quick", action="store_true", help="small sizes, for the test and development")
    p.add_argument("--only", choices=["kills", "readers", "disk_full"], action="append", help="run only these parts")
    p.add_argument("--writers", nargs="+", choices=["ingest", "extract", "extract-window", "compact"],
                   help="kill only these writers (default: all)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", type=Path, help="also write the figures here")
    args = p.parse_args(argv)
    trials = args.trials if args.trials is not None else (3 if args.quick else 50)
    seconds = args.reader_seconds if args.reader_seconds is not None else (20.0 if args.quick else 300.0)
    parts = set(args.only or ["kills", "readers", "disk_full"])
    res = {"load_start": Path("/proc/loadavg").read_text().split()[:3]}
    with tempfile.TemporaryDirectory(prefix="iu-faults-") as tmp:
        work = Path(tmp)
        ctx = build_base(work, args.quick)
        if "kills" in parts:
            res["kills"] = kill_trials(ctx, work, trials, random.Random(args.seed), args.writers)
        if "readers" in parts:
            res["readers"] = reader_phase(ctx, work, seconds, args.readers)
        if "disk_full" in parts:
            res["disk_full"] = disk_full(ctx, work)
        if FUZZ_HOOK is not None:
            res["fuzz"] = FUZZ_HOOK(ctx["base"], args.quick)
    res["load_end"] = Path("/proc/loadavg").read_text().split()[:3]
    report(res)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1, default=str))
    return res


if __name__ == "__main__":
    main()

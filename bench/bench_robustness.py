"""Events on trackers we never tuned for: strict per-type F1 and identity quality over a grid of
tracker behaviours, on a site family that is not the demo's (iu_tracks.sim.robust).

Run: .venv/bin/python bench/bench_robustness.py [--quick] [--seeds 101,102,103] [--minutes 3]

Each setting generates the sites of the seeds, writes the tracker's MOT file (10 columns with no
class, or the 9-column form with the class column, ingested with --link), and runs the real
command line: init, sensor add, objects import, ingest, extract (default rules), events export.
The exported events are scored strictly (iu_tracks.sim.robust_run.score: each event on its own,
actors through the linked ids, interval IoU >= 0.5, point events within 2 s); TP/FP/FN are
summed over the seeds before F1. Identity: IDF1 and ID switches of the linked tracks against the
movers (motmetrics, over the frames the tracker saw each mover).

Seeds: the linker's parameters were chosen on seeds 1-3 (TUNE_SEEDS); the figures reported are
on the held-out seeds 101-103 (REPORT_SEEDS), unless --seeds says otherwise.
Targets: F1 >= 0.95 for every type at gaps up to 4 s with new ids, 30 % dropout, 0.3 m noise
(CONVOY with the class column; without it CONVOY needs class inference); >= 0.85 at 8 s gaps.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from iu_tracks.sim.robust import EVENT_TYPES, TrackerModel, make_site  # noqa: E402
from iu_tracks.sim.robust_run import identity, run_cli, score  # noqa: E402

TUNE_SEEDS = (1, 2, 3)
REPORT_SEEDS = (101, 102, 103)
BASE = TrackerModel(gap_s=4.0, max_gaps=2, new_id=True, dropout=0.3, noise_m=0.3, with_class=True, jitter_s=0.0)


def grid(quick: bool) -> list[tuple[str, TrackerModel]]:
    """One factor at a time around BASE (the target setting), plus the class column absent."""
    out = [("base: gap 4 s, new ids, 30 % dropout, 0.3 m, class", BASE),
           ("base without the class column", replace(BASE, with_class=False))]
    gaps = (0.0, 2.0, 8.0) if quick else (0.0, 1.0, 2.0, 8.0, 15.0)
    out += [(f"gap {g:g} s", replace(BASE, gap_s=g)) for g in gaps]
    if quick:
        return out
    out += [(f"dropout {d:.0%}", replace(BASE, dropout=d)) for d in (0.0, 0.1, 0.2, 0.4)]
    out += [("same id after a gap", replace(BASE, new_id=False))]
    out += [(f"noise {n:g} m", replace(BASE, noise_m=n)) for n in (0.1, 0.6, 1.0)]
    out += [(f"jitter {j * 1000:g} ms", replace(BASE, jitter_s=j)) for j in (0.02, 0.05)]
    out += [("gap 8 s without the class column", replace(BASE, gap_s=8.0, with_class=False)),
            ("gap 15 s without the class column", replace(BASE, gap_s=15.0, with_class=False)),
            ("5 Hz frame rate (never tuned on)", replace(BASE, fps=5.0)),
            ("5 Hz, gap 8 s", replace(BASE, fps=5.0, gap_s=8.0)),
            ("5 Hz, gap 8 s, no class column", replace(BASE, fps=5.0, gap_s=8.0, with_class=False)),
            ("30 Hz frame rate", replace(BASE, fps=30.0))]
    return out


def run_setting(tracker: TrackerModel, seeds, minutes: float, work: Path) -> dict:
    """Summed per-type counts, F1 and the identity measures of one setting over `seeds`."""
    counts, ids = [], []
    for seed in seeds:
        site = make_site(seed, minutes=minutes, tracker=tracker, fps=tracker.fps)
        out = run_cli(site, Path(tempfile.mkdtemp(dir=work)), link=True if tracker.with_class else None)
        counts.append(score(site, out).per_type.set_index("type")[["n_truth", "n_pred", "tp"]])
        ids.append(identity(site, out["store"]))
    tot = sum(counts)
    prec = (tot["tp"] / tot["n_pred"]).where(tot["n_pred"] > 0, 1.0)
    rec = (tot["tp"] / tot["n_truth"]).where(tot["n_truth"] > 0, 1.0)
    f1 = (2 * prec * rec / (prec + rec)).fillna(0.0)
    idf = pd.DataFrame(ids)
    return {"f1": f1, "n_truth": tot["n_truth"], "idf1": float(idf["idf1"].mean()),
            "switches": int(idf["num_switches"].sum())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer settings, one seed, 2-minute sites")
    ap.add_argument("--seeds", default=None, help="comma-separated seeds (default: the held-out REPORT_SEEDS)")
    ap.add_argument("--minutes", type=float, default=None)
    ap.add_argument("--only", default=None, help="comma-separated substrings: run only the settings whose name has one")
    args = ap.parse_args(argv)
    seeds = tuple(int(s) for s in args.seeds.split(",")) if args.seeds else (REPORT_SEEDS[:1] if args.quick else REPORT_SEEDS)
    minutes = args.minutes or (2.0 if args.quick else 3.0)
    print(f"seeds {seeds} ({'held out' if set(seeds) <= set(REPORT_SEEDS) else 'includes tuning seeds'}), "
          f"{minutes:g}-minute sites; load {open('/proc/loadavg').read().split()[0]}")
    head = f"{'setting':<52}" + "".join(f"{t:>8}" for t in EVENT_TYPES) + f"{'ALL':>7}{'IDF1':>7}{'IDsw':>6}{'s':>6}"
    print(head)
    with tempfile.TemporaryDirectory() as tmp:
        only = [o.strip() for o in args.only.split(",")] if args.only else None
        for name, tracker in grid(args.quick):
            if only and not any(o in name for o in only):
                continue
            t0 = time.perf_counter()
            r = run_setting(tracker, seeds, minutes, Path(tmp))
            cells = "".join(f"{r['f1'].get(t, float('nan')):>8.3f}" for t in EVENT_TYPES)
            print(f"{name:<52}{cells}{r['f1']['ALL']:>7.3f}{r['idf1']:>7.3f}{r['switches']:>6d}"
                  f"{time.perf_counter() - t0:>6.0f}", flush=True)
    print("truth events per type (summed over the seeds, last setting): "
          + ", ".join(f"{t} {int(r['n_truth'].get(t, 0))}" for t in EVENT_TYPES))
    print(f"load {open('/proc/loadavg').read().split()[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

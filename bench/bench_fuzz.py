"""Fuzz every registered reader (each shipped ingest profile) and every TOML loader (profiles,
rule sets, layouts) with hypothesis: >= 10,000 cases, printing how many ended in a traceback
(target 0), in a valid row lost, a line unaccounted for, or a bad value kept (targets 0).

The strategies and checks are tests/fuzz_inputs.py's (the suite runs a few hundred of the same
cases). Generation only (no shrinking): each failure kind's first case is printed as it came.

    python bench/bench_fuzz.py                 # 10,000 cases: 2/3 readers, 1/3 TOML loaders
    python bench/bench_fuzz.py --cases 1000    # quicker
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402

from fuzz_inputs import (Tally, check_reader, check_toml, file_strategy, load_doc, mutated_doc,  # noqa: E402
                         reader_targets, toml_targets)


def _run(n: int, strategy, check) -> None:
    """`check(value)` on n generated values (no shrinking, no example database)."""
    @settings(max_examples=n, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def case(value):
        check(value)
    case()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=10_000, help="cases in all (default 10,000)")
    args = ap.parse_args(argv)
    readers, tomls = reader_targets(), toml_targets()
    per_reader = max(1, -(-2 * args.cases // 3 // len(readers)))  # rounded up: at least --cases in all
    per_toml = max(1, -(-(args.cases - per_reader * len(readers)) // len(tomls)))
    tally = Tally()
    rows = []
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name, target in readers.items():
            before, t0 = dict(tally.found), time.perf_counter()
            n0 = tally.cases
            _run(per_reader, file_strategy(target), lambda v, t=target, nm=name: tally.add(nm, check_reader(t, v[0], v[1], tmp)))
            rows.append((f"reader {name}", tally.cases - n0, _delta(before, tally.found), time.perf_counter() - t0))
        for name, (path, loader) in tomls.items():
            before, t0 = dict(tally.found), time.perf_counter()
            n0 = tally.cases
            d = tmp / name.replace(":", "-")
            d.mkdir()
            _run(per_toml, mutated_doc(load_doc(path)),
                 lambda doc, p=path, ld=loader, nm=name, dd=d: tally.add(nm, check_toml(p, ld, doc, dd)))
            rows.append((f"toml {name}", tally.cases - n0, _delta(before, tally.found), time.perf_counter() - t0))
    wall = time.perf_counter() - t_all
    print(f"{'target':28s} {'cases':>7s} {'s':>6s}  found")
    for name, n, found, s in rows:
        print(f"{name:28s} {n:7d} {s:6.1f}  {found or '-'}")
    print()
    for (kind, target), detail in tally.first.items():
        print(f"first {kind} ({target}):\n{detail}\n")
    load = open("/proc/loadavg").read().split()[:3] if os.path.exists("/proc/loadavg") else ["?"]
    print(f"cases: {tally.cases} in {wall:.0f} s ({tally.cases / wall:.0f}/s, load {' '.join(load)})")
    print(f"tracebacks: {tally.found.get('traceback', 0)} (target 0)")
    for kind in ("refused", "lost", "unaccounted", "bad value"):
        print(f"{kind}: {tally.found.get(kind, 0)} (target 0)")
    return 0


def _delta(before: dict, after: dict) -> dict:
    return {k: v - before.get(k, 0) for k, v in after.items() if v - before.get(k, 0)}


if __name__ == "__main__":
    sys.exit(main())

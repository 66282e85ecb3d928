"""VIRAT 2.0 facility entering / exiting from the shipped rule set alone (events/virat.toml, the
doors of events/sites/virat.toml): the store of bench/virat_facility.py, built through the CLI in
this process, scored against VIRAT's own annotations."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from helpers import run_main

BENCH = Path(__file__).resolve().parents[2] / "bench" / "virat_facility.py"


def _bench():
    spec = importlib.util.spec_from_file_location("virat_facility", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_facility_events_reach_the_target(shared_data, tmp_path, capsys):
    V = _bench()

    def cli(*args):
        ran = run_main(capsys, *args)
        assert ran.returncode in (0, 3), (args, ran.stderr)  # 3: some rows rejected, the rest landed
        return ran.stdout

    store = tmp_path / "virat"
    cs = V.build(store, shared_data / "virat", cli=cli)
    doc = V.score(store, cs, shared_data / "virat", cli=cli)
    per = {r["type"]: r for r in doc["per_type"]}
    tp = per["ENTER"]["tp"] + per["EXIT"]["tp"]
    n_pred = per["ENTER"]["n_pred"] + per["EXIT"]["n_pred"]
    assert per["ENTER"]["n_truth"] == 6 and per["EXIT"]["n_truth"] == 8
    assert tp / 14 >= 0.8 and tp / n_pred >= 0.6, (per["ENTER"], per["EXIT"])

"""The fault suite in small (bench/bench_faults.py --quick): kill -9 of every writer, readers
checked against the snapshot they read during every writer, a full disk where a tmpfs can be
mounted. The bench runs the same with >= 50 kills of each writer and >= 5,000 queries."""

from __future__ import annotations

import sys

from helpers import REPO

sys.path.insert(0, str(REPO / "bench"))

import bench_faults  # noqa: E402


def test_kills_readers_and_a_full_disk_leave_only_whole_commits(tmp_path):
    # ingest's kills are tested in test_store_safety; the readers run during every writer
    res = bench_faults.main(["--quick", "--trials", "1", "--reader-seconds", "10", "--writers", "extract", "compact"])
    assert set(res["kills"]) == {"extract", "compact"}
    for name, s in res["kills"].items():
        assert s["trials"] == 1 and s["other"] == 0 and s["converged"] == 1, (name, s["failures"])
    r = res["readers"]
    assert set(r["by_kind"]) == {"api", "attach", "sql"}, r["errors"][:3]
    assert set(r["writer_steps"]) == {"ingest", "extract", "extract-window", "compact"}
    assert r["partial"] == [] and r["errors"] == []
    d = res["disk_full"]
    if "skipped" not in d:
        for c in d["cases"]:
            assert c["exit"] in (0, 1) and not c["traceback"] and (c["unchanged"] or c["exit"] == 0), c
        assert any(c["exit"] == 1 for c in d["cases"])  # the disk did fill

"""Extraction on a Dask LocalCluster of 2 workers gives the events of the in-process executor."""

from __future__ import annotations

import json
import math

import pytest
from helpers import run_cli

from iu_tracks.store import connect

distributed = pytest.importorskip("distributed", reason="dask[distributed] is not installed")

COLUMNS = "event_id, type, t_start, t_end, track_a, track_b, object, members, attrs, score"


def _events(store):
    rows = connect(store).execute(f"SELECT {COLUMNS} FROM events ORDER BY event_id").fetchall()
    return [(*r[:8], json.loads(r[8]), r[9]) for r in rows]


def _same_attrs(a: dict, b: dict) -> bool:
    """Attributes are means and sums: the partitions add them in another order (1e-9 relative)."""
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and isinstance(y, float):
            if not math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-9):
                return False
        elif x != y:
            return False
    return True


@pytest.fixture(scope="module")
def small_site(tmp_path_factory):
    from iu_tracks.sim import write_site

    out = tmp_path_factory.mktemp("dask")
    site = write_site(out / "site", seed=3, minutes=3.0, n_people=40, n_vehicles=20)
    store = out / "store"
    o = site.origin
    run_cli("init", store, "--origin", f"{o[0]},{o[1]},{o[2]}", check=0)
    for s in site.sensors:
        run_cli("sensor", "add", store, s.name, "--homography", s.homography_path, "--size",
                f"{s.width_px}x{s.height_px}", check=0)
    run_cli("objects", "import", store, site.objects_geojson, check=0)
    for s in site.sensors:
        run_cli("ingest", store, s.mot_path, "--sensor", s.name, "--format", "mot", "--fps", s.fps,
                "--start", s.start_iso, check=0)
    return store


def test_dask_executor_gives_the_local_events(small_site, tmp_path):
    import shutil

    local, dask = tmp_path / "local", tmp_path / "dask"
    shutil.copytree(small_site, local)
    shutil.copytree(small_site, dask)
    run_cli("extract", local, "--since", "2026-06-01T14:00:00Z", "--until", "2026-06-01T15:00:00Z", check=0)
    p = run_cli("extract", dask, "--since", "2026-06-01T14:00:00Z", "--until", "2026-06-01T15:00:00Z",
                "--executor", "dask", "--workers", "2", "--partition-s", "40", check=0)
    assert "Traceback" not in p.stderr
    a, b = _events(local), _events(dask)
    assert len(a) == len(b) > 50
    for x, y in zip(a, b):
        assert x[:8] == y[:8] and x[9] == y[9], (x, y)
        assert _same_attrs(x[8], y[8]), (x, y)
    runs = connect(dask).execute("SELECT count(*) FROM runs WHERE kind = 'extract'").fetchone()[0]
    assert runs == 1  # gathered and committed once


def test_partitions_cover_each_window_once():
    import numpy as np

    from iu_tracks.events.distributed import NEG, NS, POS, partitions

    ext = {"a": (10 * NS, 100 * NS), "b": (0, 5 * NS)}
    parts = partitions({"a": (NEG, POS), "b": (2 * NS, 4 * NS)}, ext, 30.0)
    a = [p["a"] for p in parts if "a" in p]
    assert a[0][0] == NEG and a[-1][1] == POS and all(x[1] == y[0] for x, y in zip(a, a[1:]))
    assert [p["b"] for p in parts if "b" in p] == [(2 * NS, 4 * NS)]
    assert all(len(p) == 1 for p in parts) and np.all([x[0] < x[1] for x in a])

"""The language end to end on a real store: `extract` with a door composite (APPEAR / VANISH,
object binding, absence), `explain` of the composite, `evaluate --map` with CSV, JSON and VIRAT
truth; the pixel site file through a homography (known answers)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from evscenes import NS, Scene, mover
from evstore import scene_store
from helpers import run_cli

from iu_tracks.errors import ConfigError, InputError
from iu_tracks.events.evaluate import apply_map, parse_map, read_truth_json, read_virat_truth_files
from iu_tracks.events.sitefile import load_site, objects_frame, to_ground
from iu_tracks.resources import folder
from iu_tracks.store import connect

RULES = """
[APPEAR]
enabled = true
[VANISH]
enabled = true
d_m = 1.0
[composite.FACILITY_ENTER]
roles = { person = ["person"] }
track_a = "person"
object = "gone"
[composite.FACILITY_ENTER.events.gone]
type = "VANISH"
actor = "person"
object_kind = "entrance"
[composite.FACILITY_ENTER.events.back]
type = "START"
absent = true
after = "gone.end"
within_s = 3
near = "gone"
d_max_m = 2
"""


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lang")
    sc = Scene()
    sc.objects.append(("door", "entrance", shapely.box(0, 0, 2, 1)))
    sc.objects.append(("gate", "gate", shapely.box(100, 0, 102, 1)))
    sc.add(mover("cam:1", "person", 0, (1, -14.0), 0, [("cruise", 14 / 1.4, 1.4)], v0=1.4))    # into the door
    sc.add(mover("cam:2", "person", 30, (101, -14.0), 0, [("cruise", 14 / 1.4, 1.4)], v0=1.4))  # into the gate
    sc.add(mover("cam:3", "person", 60, (1, -14.0), 0, [("cruise", 14 / 1.4, 1.4)], v0=1.4))   # lost at the door:
    sc.add(mover("cam:4", "person", 71.5, (1, 0.5), 180, [("cruise", 10, 1.4)], v0=1.4))      # ... found again
    path, obs, tracks = scene_store(tmp / "store", sc, np.random.default_rng(0), noise_m=0.05, dropout=0.0)
    rules = tmp / "door.toml"
    rules.write_text(RULES)
    run_cli("extract", path, "--rules", rules, "--quiet", check=0)
    end1 = int(obs[obs["track_id"] == "cam:1"]["t_ns"].max())
    return path, tmp, end1


def _one(path, sql):
    return connect(path, read_only=True).execute(sql).fetchall()


def test_extract_writes_the_composite_with_its_object(store):
    path, _, end1 = store
    rows = _one(path, "SELECT event_id, track_a, object, epoch_ns(t_start) FROM events WHERE type = 'FACILITY_ENTER'")
    assert [(r[1], r[2]) for r in rows] == [("cam:1", "door")]
    assert abs(rows[0][3] - end1) < NS
    vanish = _one(path, "SELECT track_a, object FROM events WHERE type = 'VANISH' ORDER BY 1")
    assert vanish == [("cam:1", "door"), ("cam:2", "gate"), ("cam:3", "door")]  # the gate is no entrance


def test_explain_prints_the_tree(store):
    path, _, _ = store
    eid = _one(path, "SELECT event_id FROM events WHERE type = 'FACILITY_ENTER'")[0][0]
    out = run_cli("explain", path, eid[:10], check=0).stdout
    assert out.startswith(f"FACILITY_ENTER {eid}") and "person = cam:1" in out and "object: door" in out
    assert "gone: VANISH" in out and "@ door" in out and "absent(back): held" in out
    doc = json.loads(run_cli("explain", path, eid, "--json", check=0).stdout)
    assert [b["type"] for b in doc["bound"]] == ["VANISH"] and doc["bound"][0]["label"] == "gone"
    assert run_cli("explain", path, "nosuchid", check=1).stderr.count("no event") == 1


def test_evaluate_maps_the_composite(store):
    path, tmp, end1 = store
    t = str(np.datetime64(end1, "ns").astype("datetime64[ms]")) + "Z"
    truth = tmp / "truth.json"
    truth.write_text(json.dumps([{"type": "ENTER", "t_start": t, "track_a": "cam:1", "object": "door"}]))
    rep = tmp / "r.json"
    run_cli("evaluate", path, "--truth", truth, "--map", "FACILITY_ENTER=ENTER", "--json", rep, "-q", check=0)
    row = next(r for r in json.loads(rep.read_text())["per_type"] if r["type"] == "ENTER")
    assert row["tp"] == 1 and row["n_pred"] == 1 and row["n_truth"] == 1
    csv = tmp / "truth.csv"
    csv.write_text(f"type,t_start,track_a,object\nENTER,{t},cam:1,\n")
    run_cli("evaluate", path, "--truth", csv, "--truth-format", "csv", "--map", "FACILITY_ENTER=ENTER",
            "--any-object", "--json", rep, "-q", check=0)
    assert next(r for r in json.loads(rep.read_text())["per_type"] if r["type"] == "ENTER")["tp"] == 1
    assert "expected PREDICTED_TYPE=TRUTH_TYPE" in run_cli("evaluate", path, "--truth", csv, "--map", "X", check=1).stderr


def test_map_and_json_readers(tmp_path):
    import pandas as pd

    P = pd.DataFrame({"type": ["ENTER", "FACILITY_ENTER", "STOP"], "x": [1, 2, 3]})
    assert apply_map(P, parse_map(["facility_enter=ENTER"]))[["type", "x"]].values.tolist() == [["ENTER", 2], ["STOP", 3]]
    with pytest.raises(InputError, match="mapped twice"):
        parse_map(["A=B", "a=C"])
    bad = tmp_path / "t.json"
    bad.write_text('{"events": [{"type": "STOP"}]}')
    with pytest.raises(InputError, match="event 1: needs type, track_a and t_start"):
        read_truth_json(bad)
    bad.write_text("[1, ")
    with pytest.raises(InputError, match="invalid JSON"):
        read_truth_json(bad)


def test_site_file_through_the_homography(tmp_path):
    """events/sites/virat.toml: pixel (880, 256) of scene 0100 is (7.41, 10.44) m through VIRAT's matrix."""
    site = load_site(folder("events") / "sites" / "virat.toml")
    assert np.allclose(to_ground(site["0100"], np.array([[880.0, 256.0]])), [[7.41, 10.44]], atol=0.01)
    # scene 0102 is placed 1 km east
    g = to_ground(site["0102"], np.array([[742.0, 412.0]]))
    assert np.allclose(g, [[1001.77, 8.40]], atol=0.01)
    f = objects_frame(site, 38.9, -77.0, 0.0)
    assert set(f["kind"]) == {"entrance"} and f["geometry"].map(lambda x: x.area > 0.5).all()
    bad = tmp_path / "s.toml"
    bad.write_text('[scene.a]\nhomography = [[1, 0], [0, 1]]\nfront_px = [0, 0]\n')
    with pytest.raises(ConfigError, match="homography: expected finite numbers in the shape"):
        load_site(bad)


def test_virat_truth_with_store_ids(shared_data):
    ann = shared_data / "virat" / "annotations"
    t0 = 1_767_225_600 * NS
    T = read_virat_truth_files(ann, {"0100": "v0100"}, 23.976, {"0100": t0, "010003_01": t0 + 3600 * NS})
    fac = T[T["type"].isin(["ENTER", "EXIT"])]
    assert len(fac) == 10 and fac["object"].isna().all() and fac["track_b"].isna().all()  # scene 0100: 4 + 6
    one = T[T["event_id"] == "VIRAT_S_010003_01_000111_000137:11"].iloc[0]
    assert one["track_a"] == "v0100:010003_01.13" and one["t_start_ns"] == t0 + 3600 * NS + round(192 / 23.976 * NS)

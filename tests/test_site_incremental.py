"""Extract's association is incremental (iu_tracks.site.site_events): hour after hour it recomputes
only the site tracks the read touches, and must end where one full extract of the same data does
(same site_tracks, site_track_links and events, same ids), a track re-linked or forgotten between
runs included; a run that changes nothing writes nothing different."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from iu_tracks import cli, geo
from iu_tracks.events.rules import load_rules
from iu_tracks.events.runner import run_extract
from iu_tracks.ingest.pipeline import ingest_file
from iu_tracks.ingest.readers import ReadOptions
from iu_tracks.sim.observe import write_mot
from iu_tracks.sim.scene import ORIGIN
from iu_tracks.sim.six import observe_hour, plan_day, six_cameras
from iu_tracks.site.worldlines import AssociationParams
from iu_tracks.store import Site, connect, init_store, writer

NEG = np.iinfo(np.int64).min
CAMS = ("cam1", "cam2")
ROWS = "SELECT * EXCLUDE (run_id) FROM site_tracks ORDER BY site_track_id"
LINKS = "SELECT * EXCLUDE (run_id) FROM site_track_links ORDER BY site_track_id, kind, track_a, track_b, t_start"
EVENTS = "SELECT event_id, type, track_a, track_b, t_start, t_end FROM events ORDER BY event_id"


def _read(store, sql) -> pd.DataFrame:
    con = connect(store)
    try:
        df = con.execute(sql).fetch_df()
    finally:
        con.close()
    for c in ("members", "sensors"):  # lists (of structs): compared as text
        if c in df:
            df[c] = [json.dumps(list(v), default=str) for v in df[c]]
    return df


def _state(store) -> tuple[pd.DataFrame, ...]:
    return _read(store, ROWS), _read(store, LINKS), _read(store, EVENTS)


def _assert_same(a, b) -> None:
    for x, y in zip(a, b):
        pd.testing.assert_frame_equal(x, y)


def _assert_counts(details, state) -> None:
    """An association's counts (the last one's, less the rows replaced, plus the new) are the store's."""
    rows, links, _ = state
    kinds = links["kind"].value_counts()
    assert [details[k] for k in ("site_tracks", "multi_member", "overlaps", "handoffs")] == [
        len(rows), int((rows["n_members"] > 1).sum()), kinds.get("overlap", 0), kinds.get("handoff", 0)]


def _full(store, tmp, name) -> tuple[pd.DataFrame, ...]:
    """The state one full extract of the store's data gives (every site track computed, no
    stored one used), on a copy."""
    copy = tmp / name
    shutil.copytree(store.parent, copy)
    run_extract(copy / store.name, rules_path="sim", since_ns=NEG)
    return _state(copy / store.name)


def _last_association(store) -> dict:
    return json.loads(_read(store, "SELECT details FROM runs WHERE kind = 'associate' ORDER BY started DESC "
                                  "LIMIT 1")["details"][0])


def _hours():
    """Two hours of two overlapping cameras of the six-camera site (a few dozen movers), one
    cam1 track cut in two by a 1.5 s gap: its second part arrives with the next hour, so the
    linker re-links the stored track (its linked id changes) between the two extracts."""
    cams = tuple(c for c in six_cameras() if c.name in CAMS)
    plan = plan_day(1, 2, 7, 150.0, 100.0)
    h7, h8 = observe_hour(plan, 7, cams), observe_hour(plan, 8, cams)
    o = h7["cam1"]
    k = o.groupby("id").size().idxmax()
    f = o.loc[o["id"] == k, "frame"]
    mid = int(f.median())
    late = o[(o["id"] == k) & (o["frame"] > mid + 15)].assign(id=k + 50_000)
    h7["cam1"] = o[(o["id"] != k) | (o["frame"] <= mid)]
    h8["cam1"] = pd.concat([h8["cam1"], late]).sort_values(["frame", "id"], kind="stable")
    return plan, cams, [h7, h8], (f"cam1:{k}", f"cam1:{k + 50_000}")


@pytest.fixture(scope="module")
def hourly(tmp_path_factory):
    """The store after each hour's ingest (linking) and extract; the state after each extract."""
    root = tmp_path_factory.mktemp("site_incremental")
    plan, cams, hours, cut = _hours()
    store = root / "inc" / "store"
    init_store(store, Site(*ORIGIN))
    with writer(store, "test") as con:
        for c in cams:
            d = geo.HomographySensor.from_matrix(c.H, image_size=(c.width_px, c.height_px)).to_dict()
            con.execute("INSERT INTO sensors VALUES (?, 'homography', ?, ?, ?, now())",
                        [c.name, json.dumps(d), c.width_px, c.height_px])
    opts = ReadOptions(fps=plan.fps, start_ns=plan.start_ns)
    states, ingests, details = [], {}, []
    for h, obs in zip((7, 8), hours):
        for name, o in obs.items():
            path = root / f"{name}-{h}.txt"
            write_mot(o, path)
            ingests[name, h] = ingest_file(store, path, name, "mot", opts, link=True).ingest_id
        run_extract(store, rules_path="sim")
        states.append(_state(store))
        details.append(_last_association(store))
    return store, states, ingests, details, cut


def test_hour_by_hour_ends_as_one_full_extract(hourly, tmp_path):
    store, states, _, details, _ = hourly
    rows, links, _ = states[-1]
    assert len(rows) > 50 and (rows["n_members"] > 1).sum() > 10 and len(links) > 10
    assert details[1]["recomputed"] < details[1]["site_tracks"]  # the second hour kept stored site tracks
    _assert_counts(details[1], states[-1])
    _assert_same(states[-1], _full(store, tmp_path, "full"))


def test_a_track_relinked_between_runs(hourly):
    store, states, _, _, (a, b) = hourly
    linked = _read(store, f"SELECT linked_id FROM tracks WHERE track_id = '{a}'")["linked_id"][0]
    assert linked == f"{a}+{b}"  # the stored track a became the chain a+b
    before = {m["track_id"] for ms in states[0][0]["members"] for m in json.loads(ms)}
    after = {m["track_id"] for ms in states[1][0]["members"] for m in json.loads(ms)}
    assert a in before and a not in after and linked in after


def test_extracting_again_changes_nothing(hourly, tmp_path):
    store, states, _, _, _ = hourly
    copy = tmp_path / "again"
    shutil.copytree(store.parent, copy)
    s = copy / store.name
    run_extract(s, rules_path="sim")  # nothing new
    _assert_same(_state(s), states[-1])
    # a window of the second hour associated again: the read's site tracks recomputed, the same rows
    run_extract(s, rules_path="sim", since_ns=pd.Timestamp("2026-06-01T08:20:00Z").value,
                until_ns=pd.Timestamp("2026-06-01T08:40:00Z").value)
    d = _last_association(s)
    assert 0 < d["recomputed"] < d["site_tracks"]
    _assert_same(_state(s)[:2], states[-1][:2])
    _assert_counts(d, states[-1])


def test_a_forgotten_ingest_gives_the_full_extract_of_what_is_left(hourly, tmp_path):
    store, states, ingests, _, _ = hourly
    copy = tmp_path / "forget"
    shutil.copytree(store.parent, copy)
    s = copy / store.name
    gone = set(_read(s, f"SELECT track_id FROM tracks WHERE ingest_id = '{ingests['cam2', 8]}'")["track_id"])
    assert cli.main(["forget", str(s), "--ingest", ingests["cam2", 8], "--quiet"]) == 0
    run_extract(s, rules_path="sim")
    after = _state(s)
    members = {m["track_id"] for ms in after[0]["members"] for m in json.loads(ms)}
    was = {m["track_id"] for ms in states[-1][0]["members"] for m in json.loads(ms)}
    assert gone & was and not gone & members
    _assert_counts(_last_association(s), after)
    _assert_same(after, _full(s, tmp_path, "full"))


def test_a_run_reads_only_the_site_tracks_its_window_can_touch(hourly, tmp_path):
    """The association reads the stored site tracks that end within a hand-off gap of what the
    run reads, not the day's history: a window late in the second hour reads a few of them and
    leaves the rest as stored."""
    store, states, _, details, _ = hourly
    assert 0 < details[1]["stored_read"] < details[0]["site_tracks"] + details[1]["site_tracks"]
    copy = tmp_path / "late"
    shutil.copytree(store.parent, copy)
    s = copy / store.name
    since = pd.Timestamp("2026-06-01T08:45:00Z")
    run_extract(s, rules_path="sim", since_ns=since.value, until_ns=pd.Timestamp("2026-06-01T08:50:00Z").value)
    d = _last_association(s)
    # what the run reads: the rules' margin before the window, back to the start of every track
    # alive there, less a hand-off gap; the site tracks it may touch end a hand-off gap before that
    read_from = since - pd.Timedelta(seconds=load_rules("sim").margin_s())
    tracks = _read(s, "SELECT t_start, t_end FROM tracks")
    read_from = min(read_from, tracks.loc[tracks["t_end"] >= read_from, "t_start"].min())
    gap = pd.Timedelta(seconds=AssociationParams().max_gap_s)
    rows = states[-1][0]
    near = int((rows["t_end"] >= read_from - 2 * gap).sum())
    assert 0 < d["stored_read"] <= near < len(rows) * 2 // 3
    _assert_same(_state(s)[:2], states[-1][:2])


def test_extract_of_several_sensors_loads_no_scipy_package(hourly, tmp_path):
    """The association (its gates, assignment, hand-off pairs and groups) and the composites'
    chains run on numpy and scipy's compiled assignment module alone (iu_tracks.numeric): an
    extract of a store of two cameras, as a user runs it, imports none of scipy's packages, whose
    imports cost ~1.5 s of start-up."""
    store = hourly[0]
    copy = tmp_path / "copy"
    shutil.copytree(store.parent, copy)
    code = ("import sys; from iu_tracks.events.runner import run_extract; import numpy as np; "
            f"s = run_extract({str(copy / store.name)!r}, rules_path='sim', since_ns=int(np.iinfo(np.int64).min)); "
            "print(s['site']['site_tracks'] if s.get('site') else 0); "
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('scipy.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.splitlines()
    assert int(out[0]) > 50  # site tracks were made
    packages = {m.split(".")[1] for m in out[1].split()} - {"_lib", "_cyutility", "_distributor_init", "__config__",
                                                             "version", "optimize"}
    assert not packages, packages
    assert [m for m in out[1].split() if m.startswith("scipy.optimize")] in ([], ["scipy.optimize._lsap"])

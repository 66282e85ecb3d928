"""Fragment linking wired into ingest, end to end: generated scenes with planted detection gaps
(iu_tracks.sim, fragment=True) whose truth names every linked track, ingested as MOT files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import run_cli

from iu_tracks import geo
from iu_tracks.ingest.pipeline import ingest_file
from iu_tracks.ingest.readers import ReadOptions
from iu_tracks.sim import default_cameras, make_scene, observe, write_mot
from iu_tracks.store import Site, connect, init_store, writer


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    """A 3-minute scene seen by one camera, with fragments: (scene, camera, observations, dir)."""
    d = tmp_path_factory.mktemp("link")
    scene = make_scene(3, minutes=3.0, n_people=80, n_vehicles=30, fps=10)
    cam = default_cameras()[0]
    obs = observe(scene, cam, noise_px=1.0, fragment=True, rng=np.random.default_rng(5))
    write_mot(obs, d / "cam.mot")
    return scene, cam, obs, d


def make_store(path, scene, cam):
    init_store(path, Site(*scene.origin))
    m = geo.HomographySensor.from_matrix(cam.H, 0.0, (cam.width_px / 2, cam.height_px / 2)).to_dict()
    with writer(path, "test") as con:
        con.execute("INSERT INTO sensors VALUES (?, 'homography', ?, ?, ?, now())",
                    [cam.name, json.dumps(m), cam.width_px, cam.height_px])
    return path


def links(linked_ids) -> set[tuple[str, str]]:
    """Consecutive (earlier, later) fragment pairs of the linked tracks."""
    out = set()
    for lid in set(linked_ids):
        parts = lid.split("+")
        out |= set(zip(parts[:-1], parts[1:]))
    return out


def precision_recall(pred, truth):
    tp = len(pred & truth)
    return tp / max(len(pred), 1), tp / max(len(truth), 1)


def stored_links(store):
    con = connect(store)
    try:
        return dict(con.execute("SELECT track_id, linked_id FROM tracks").fetchall())
    finally:
        con.close()


def test_linking_recovers_the_planted_tracks(planted, tmp_path):
    scene, cam, obs, d = planted
    truth = links(obs["linked_id"])
    assert len(truth) > 50  # the scene plants enough gaps to measure
    store = make_store(tmp_path / "s", scene, cam)
    r = ingest_file(store, d / "cam.mot", cam.name, "mot", ReadOptions(fps=10, start_ns=scene.start_ns), link=True)
    got = stored_links(store)
    p, rc = precision_recall(links(got.values()), truth)
    print(f"\nlinking on planted gaps: {len(truth)} true links, precision {p:.3f}, recall {rc:.3f}")
    assert p >= 0.9 and rc >= 0.9
    assert r.n_linked == sum(1 for v in got.values() if "+" in v)
    # a linked id is its fragments joined with '+' in time order, and every fragment of it says so
    con = connect(store)
    for lid, members, starts in con.execute("""SELECT linked_id, list(track_id ORDER BY t_start), list(t_start ORDER BY t_start)
                                               FROM tracks GROUP BY linked_id""").fetchall():
        assert lid == "+".join(members)
        assert starts == sorted(starts)
    # the fragments stay queryable, and so does the linked track
    n_frag, n_linked = con.execute("SELECT count(*), count(DISTINCT linked_id) FROM tracks").fetchone()
    assert n_frag == obs["id"].nunique() and n_linked < n_frag
    per_linked = con.execute("""SELECT k.linked_id, count(*) FROM observations o JOIN tracks k USING (track_id)
                                GROUP BY 1""").fetchall()
    assert sum(n for _, n in per_linked) == len(obs)


def test_linking_across_two_ingests_matches_one(planted, tmp_path):
    """The file ingested in two halves by time: the second ingest links its fragments to the
    first's (re-smoothing their stored ends) and the chains come out as from one ingest."""
    scene, cam, obs, d = planted
    half = obs["frame"].max() // 2
    a, b = obs[obs["frame"] <= half], obs[obs["frame"] > half]
    write_mot(a, tmp_path / "a.mot")
    write_mot(b, tmp_path / "b.mot")
    whole = make_store(tmp_path / "whole", scene, cam)
    ingest_file(whole, d / "cam.mot", cam.name, "mot", ReadOptions(fps=10, start_ns=scene.start_ns), link=True)
    split = make_store(tmp_path / "split", scene, cam)
    for f in ("a.mot", "b.mot"):
        ingest_file(split, tmp_path / f, cam.name, "mot", ReadOptions(fps=10, start_ns=scene.start_ns), link=True)
    one, two = links(stored_links(whole).values()), links(stored_links(split).values())
    truth = links(obs["linked_id"])
    p, rc = precision_recall(two, truth)
    assert p >= 0.9 and rc >= 0.9
    assert len(one ^ two) <= 0.05 * len(one)
    # some chains do cross the cut: the second ingest linked into the first one's tracks
    cut_ns = scene.start_ns + int(half / 10 * 1e9)
    con = connect(split)
    crossing = con.execute("""SELECT count(DISTINCT linked_id) FROM tracks WHERE linked_id LIKE '%+%'
                              GROUP BY linked_id HAVING min(t_start) < make_timestamptz(?) AND max(t_end) > make_timestamptz(?)""",
                           [cut_ns // 1000, cut_ns // 1000]).fetchall()
    assert len(crossing) > 0


def test_no_link_and_the_demo_path(planted, tmp_path):
    """The simulated tracker writes the 9-column (ground-truth) form: `iu-tracks ingest` does not
    link it by default (annotated ids are identities) and says so; --link links (the demo's
    path); link=False does not."""
    scene, cam, obs, d = planted
    store = tmp_path / "linked"
    run_cli("init", store, "--origin", ",".join(map(str, scene.origin)), check=0)
    np.savetxt(tmp_path / "H.txt", cam.H)
    run_cli("sensor", "add", store, cam.name, "--homography", tmp_path / "H.txt",
            "--size", f"{cam.width_px}x{cam.height_px}", check=0)
    args = ("--sensor", cam.name, "--format", "mot", "--fps", "10", "--start", "2026-06-01T14:00:00Z")
    p = run_cli("ingest", store, d / "cam.mot", *args, check=0)
    got = stored_links(store)
    assert all(k == v for k, v in got.items()) and "linking off: annotated ids (--link links them)" in p.stderr
    store = tmp_path / "asked"
    run_cli("init", store, "--origin", ",".join(map(str, scene.origin)), check=0)
    run_cli("sensor", "add", store, cam.name, "--homography", tmp_path / "H.txt",
            "--size", f"{cam.width_px}x{cam.height_px}", check=0)
    p = run_cli("ingest", store, d / "cam.mot", *args, "--link", check=0)
    got = stored_links(store)
    assert sum(1 for v in got.values() if "+" in v) > 50 and "linking on: " in p.stderr
    plain = make_store(tmp_path / "plain", scene, cam)
    r = ingest_file(plain, d / "cam.mot", cam.name, "mot", ReadOptions(fps=10, start_ns=scene.start_ns), link=False)
    got = stored_links(plain)
    assert r.n_linked == 0 and all(k == v for k, v in got.items()) and len(got) == obs["id"].nunique()

"""Replays of real stores: each dataset of ../shared/data through the real ingest (its shipped
profile, smoothing, linking, the ingest's Parquet layout), then replayed whole and over a window
in its middle, by the files and by SQL. Each recording passes `rerun rrd verify` and is read back
with rerun's reader; its instances per entity are counted against SQL on the store.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_ingest_datasets import START_NS, homography, make_store
from test_replay import Recording, verify

from iu_tracks import geo
from iu_tracks.ingest.pipeline import ingest_file
from iu_tracks.ingest.readers import ReadOptions
from iu_tracks.ingest.sensors import GroundModel
from iu_tracks.replay import entities as E
from iu_tracks.replay import write_replay
from iu_tracks.store import connect


def mot(data: Path, tmp: Path) -> Path:
    """TUD-Stadtmitte ground truth: one camera, boxes, an identity homography (pixels as metres)."""
    s = make_store(tmp / "mot", (49.8728, 8.6512, 150.0), {"cam": (geo.HomographySensor.from_matrix(np.eye(3)), (640, 480))})
    ingest_file(s, data / "motchallenge-tud" / "TUD-Stadtmitte" / "gt.txt", "cam", "mot", ReadOptions(fps=25.0, start_ns=START_NS))
    return s


def virat(data: Path, tmp: Path) -> Path:
    """Two VIRAT clips of one scene an hour apart (a window across the gap): boxes, ground, map."""
    h = homography(data / "virat" / "homography" / "VIRAT_0100_homography_img2world.txt", (640, 360))
    s = make_store(tmp / "virat", (42.0, -71.0, 30.0), {"v0100": (h, (1280, 720))})
    clips = sorted((data / "virat" / "annotations").glob("VIRAT_S_0100*.viratdata.objects.txt"))[:2]
    for i, f in enumerate(clips):
        ingest_file(s, f, "v0100", "virat", ReadOptions(fps=23.976, start_ns=START_NS + i * 3600 * 10**9))
    return s


def sdd(data: Path, tmp: Path) -> Path:
    """Stanford Drone nexus / video5: a top-down camera, boxes through a scale, lost rows skipped."""
    scale = 0.0318
    H = np.array([[scale, 0, 0], [0, -scale, 0], [0, 0, 1.0]])
    s = make_store(tmp / "sdd", (37.4275, -122.1697, 30.0), {"drone": (geo.HomographySensor.from_matrix(H), None)})
    ingest_file(s, data / "sdd" / "nexus" / "video5" / "annotations.txt", "drone", "sdd", ReadOptions(start_ns=START_NS))
    return s


def ais(data: Path, tmp: Path) -> Path:
    """AIS positions of 256 vessels over four days (a ground tracker in lat/lon, irregular
    sampling, rejected duplicate rows)."""
    s = make_store(tmp / "ais", (30.5, 32.4, 0.0), {"ais": (GroundModel(), None)})
    ingest_file(s, data / "ais-suez-evergiven" / "boat-positions.csv", "ais", "ais-suez", ReadOptions())
    return s


def eth(data: Path, tmp: Path) -> Path:
    """ETH seq_eth pedestrians on the ground plane (metres, 15 fps, no boxes)."""
    s = make_store(tmp / "eth", (47.3769, 8.5417, 410.0), {"eth": (GroundModel(), None)})
    ingest_file(s, data / "eth-ewap" / "seq_eth" / "obsmat.txt", "eth", "obsmat", ReadOptions(fps=15.0, start_ns=START_NS))
    return s


DATASETS = {"mot": mot, "virat": virat, "sdd": sdd, "ais": ais, "eth": eth}


@pytest.fixture(scope="module", params=sorted(DATASETS))
def real_store(request, shared_data, tmp_path_factory):
    return request.param, DATASETS[request.param](shared_data, tmp_path_factory.mktemp(request.param))


def expected(store: Path, lo_ns: int | None = None, hi_ns: int | None = None) -> dict[str, int]:
    """Instances per entity the store says a replay of [lo_ns, hi_ns] (both included) holds: a
    box per observation with a whole box, a ground point per one with x/y, a map point per one
    with lat/lon; entities per sensor and track class (unknown where the track has none)."""
    where = "" if lo_ns is None else f"WHERE epoch_ns(o.t) BETWEEN {int(lo_ns)} AND {int(hi_ns)}"
    con = connect(store)
    try:
        rows = con.execute(f"""
            SELECT o.sensor, coalesce(k.class, 'unknown'),
                   count(*) FILTER (WHERE box_left_px IS NOT NULL AND box_top_px IS NOT NULL
                                    AND box_width_px IS NOT NULL AND box_height_px IS NOT NULL),
                   count(*) FILTER (WHERE x_m IS NOT NULL AND y_m IS NOT NULL),
                   count(*) FILTER (WHERE lat_deg IS NOT NULL AND lon_deg IS NOT NULL)
            FROM observations o LEFT JOIN tracks k USING (track_id) {where} GROUP BY ALL""").fetchall()
        camera = {r[0] for r in con.execute("SELECT name FROM sensors WHERE kind <> 'ground'").fetchall()}
    finally:
        con.close()
    out: dict[str, int] = {}
    for sensor, cls, boxes, ground, lonlat in rows:
        if sensor in camera and boxes:
            out[E.camera_boxes(sensor, cls)] = boxes
        if ground:
            out[E.ground_positions(sensor, cls)] = ground
        if lonlat:
            out[E.map_positions(sensor, cls)] = lonlat
    return out


def counted(path: Path) -> dict[str, int]:
    """Instances per mover entity (camera boxes, ground and map positions) in the recording at
    `path`, read back with rerun's reader."""
    rec = Recording(path)
    out = {}
    for entity in rec.entities:
        if "/boxes/" in entity and entity.startswith("/cameras/"):
            comp = "Boxes2D:centers"
        elif entity.startswith("/ground/lvcs/tracks/") and entity.endswith("/positions"):
            comp = "Points2D:positions"
        elif entity.startswith("/map/tracks/") and entity.endswith("/positions"):
            comp = "GeoPoints:positions"
        else:
            continue
        n = rec.instances(entity, comp)
        if n:
            out[entity] = n
    return out


def _quantiles(store: Path, q0: float, q1: float) -> tuple[int, int]:
    """The times (ns) of the observations at quantiles q0 and q1 of the store's time order."""
    con = connect(store)
    try:
        return tuple(con.execute("SELECT quantile_disc(epoch_ns(t), ?), quantile_disc(epoch_ns(t), ?) FROM observations",
                                 [q0, q1]).fetchone())
    finally:
        con.close()


def test_a_whole_real_store_replays_with_an_instance_per_observation(real_store, tmp_path):
    name, store = real_store
    out = tmp_path / f"{name}.rrd"
    s = write_replay(store, out=out)
    verify(out)
    want = expected(store)
    assert want and counted(out) == want
    con = connect(store)
    n_obs, n_tracks = con.execute("SELECT (SELECT count(*) FROM observations), (SELECT count(*) FROM tracks)").fetchone()
    con.close()
    assert (s["n_observations"], s["n_tracks"]) == (n_obs, n_tracks)


def test_a_window_in_the_middle(real_store, tmp_path):
    """From the 30 % to the 70 % observation (VIRAT's window spans the hour between its clips):
    both ends are instants with observations, included."""
    name, store = real_store
    lo, hi = _quantiles(store, 0.3, 0.7)
    want = expected(store, lo, hi)
    assert want and sum(want.values()) < sum(expected(store).values())
    out = tmp_path / f"{name}.rrd"
    write_replay(store, out=out, start_ns=lo, end_ns=hi)
    verify(out)
    assert counted(out) == want


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(a=st.floats(-0.1, 1.1), b=st.floats(-0.1, 1.1), one_instant=st.booleans())
def test_any_window_holds_the_observations_sql_counts(real_store, a, b, one_instant):
    """Any window, before, across or after the data, or a single instant with observations: the
    recording holds exactly the instances SQL counts there (an empty window: none, and it reads)."""
    _, store = real_store
    t0, t1 = _quantiles(store, 0.0, 1.0)
    lo, hi = sorted((t0 + int((t1 - t0) * a), t0 + int((t1 - t0) * b)))
    if one_instant:
        lo = hi = _quantiles(store, min(max(a, 0.0), 1.0), 1.0)[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "w.rrd"
        write_replay(store, out=out, start_ns=lo, end_ns=hi)
        assert counted(out) == expected(store, lo, hi)

"""Every dataset in ../shared/data through its shipped profile: counts and known values, each
checked against an independent reading of the file (csv module / numpy), read in place."""

from __future__ import annotations

import csv
import json
import re
from collections import Counter, defaultdict
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli

from iu_tracks import geo
from iu_tracks.ingest.pipeline import ingest_file
from iu_tracks.ingest.readers import ReadOptions
from iu_tracks.ingest.sensors import GroundModel
from iu_tracks.store import Site, connect, init_store, writer

START = "2026-06-01T14:00:00Z"
START_NS = 1780322400 * 10**9


def make_store(path: Path, origin, sensors: dict) -> Path:
    """A store with sensors given as model objects, stored as `iu-tracks sensor add` stores them."""
    init_store(path, Site(*origin))
    with writer(path, "test") as con:
        for name, (model, size) in sensors.items():
            d = model.to_dict(embed_terrain=True)
            con.execute("INSERT INTO sensors VALUES (?, ?, ?, ?, ?, now())",
                        [name, d["kind"], json.dumps(d), *(size or (None, None))])
    return path


def homography(path, front=None):
    return geo.HomographySensor.from_matrix(geo.read_h_txt(path), 0.0, front)


def q(store, sql, params=None):
    con = connect(store)
    try:
        return con.execute(sql, params or []).fetchall()
    finally:
        con.close()


def obsmat(path: Path) -> np.ndarray:
    return np.loadtxt(path)  # frame id x z y vx vz vy


# -- ETH / UCY obsmat ----------------------------------------------------------------------------

@pytest.mark.parametrize("seq, fps, n_rows, n_ids", [("seq_eth", 15.0, 8908, 360), ("seq_hotel", 25.0, 6544, 390)])
def test_eth_obsmat(shared_data, tmp_path, seq, fps, n_rows, n_ids):
    f = shared_data / "eth-ewap" / seq / "obsmat.txt"
    m = obsmat(f)
    assert len(m) == n_rows and len(np.unique(m[:, 1])) == n_ids  # the data is what SOURCE.md says
    s = make_store(tmp_path / "s", (47.3769, 8.5417, 410.0), {"eth": (GroundModel(), None)})
    r = ingest_file(s, f, "eth", "obsmat", ReadOptions(fps=fps, start_ns=START_NS))
    assert (r.n_rows, r.n_valid, r.n_rejected, r.n_tracks) == (n_rows, n_rows, 0, n_ids)
    # known values: positions exact, frame f at start + f / fps
    i = 0
    frame, ident, x, y = int(m[i, 0]), int(m[i, 1]), m[i, 2], m[i, 4]
    row = q(s, "SELECT frame, epoch_us(t), x_m, y_m, z_m FROM observations WHERE track_id = ? AND frame = ?",
            [f"eth:{ident}", frame])[0]
    assert row[0] == frame and row[1] == START_NS // 1000 + round(frame / fps * 1e6)
    assert row[2:] == (x, y, 0.0)
    # the smoother's speeds agree with the annotators' velocities (columns 6 and 8): a wrong
    # clock or a wrong axis would not
    got = dict(((k, f_), v) for k, f_, v in q(s, "SELECT track_id, frame, speed_mps FROM observations "
                                                 "WHERE speed_mps IS NOT NULL"))
    ref = np.hypot(m[:, 5], m[:, 7])
    pairs = [(got[(f"eth:{int(a)}", int(b))], v) for a, b, v in zip(m[:, 1], m[:, 0], ref)
             if (f"eth:{int(a)}", int(b)) in got and v > 0.5]
    est, want = np.array(pairs).T
    assert len(pairs) > 0.5 * n_rows
    assert np.median(np.abs(est - want) / want) < 0.15


def test_ucy_zara01_obsmat(shared_data, tmp_path):
    f = shared_data / "ucy-crowds" / "zara01" / "obsmat.txt"
    m = obsmat(f)
    s = make_store(tmp_path / "s", (35.17, 33.36, 150.0), {"zara": (GroundModel(), None)})
    r = ingest_file(s, f, "zara", "obsmat", ReadOptions(start_ns=START_NS))  # the profile's 25 fps
    assert (r.n_valid, r.n_rejected, r.n_tracks) == (len(m), 0, 148)
    lo_x, hi_x, lo_y, hi_y = q(s, "SELECT min(x_m), max(x_m), min(y_m), max(y_m) FROM observations")[0]
    assert (lo_x, hi_x, lo_y, hi_y) == (m[:, 2].min(), m[:, 2].max(), m[:, 4].min(), m[:, 4].max())
    assert -7.36 < lo_x < -7.34 and 20.72 < hi_y < 20.74  # SOURCE.md's extent
    # frames 1..9011 every 10 at 25 fps: 0.4 s steps
    steps = q(s, "SELECT DISTINCT epoch_us(t) - epoch_us(lag(t) OVER (PARTITION BY track_id ORDER BY t)) AS d "
                 "FROM observations QUALIFY d IS NOT NULL")
    assert {d for (d,) in steps} >= {400_000}


def test_ucy_students03_pixels_through_h_old_give_obsmat(shared_data, tmp_path):
    """obsmat_px.txt through H-old.txt is obsmat.txt (SOURCE.md: max error 5e-7): a ready-made
    georegistration check of the image-point path."""
    d = shared_data / "ucy-crowds" / "students03"
    s = make_store(tmp_path / "s", (35.17, 33.36, 150.0),
                   {"px": (homography(d / "H-old.txt"), None), "m": (GroundModel(), None)})
    r_px = ingest_file(s, d / "obsmat_px.txt", "px", "obsmat-px", ReadOptions(start_ns=START_NS))
    r_m = ingest_file(s, d / "obsmat.txt", "m", "obsmat", ReadOptions(start_ns=START_NS))
    assert (r_px.n_valid, r_m.n_valid) == (21859, 21846)
    assert r_px.n_tracks == 428
    diff = q(s, """SELECT count(*), max(abs(a.x_m - b.x_m)), max(abs(a.y_m - b.y_m))
                   FROM observations a JOIN observations b
                     ON a.sensor = 'px' AND b.sensor = 'm' AND a.t = b.t
                    AND split_part(a.track_id, ':', 2) = split_part(b.track_id, ':', 2)""")[0]
    assert diff[0] == 21846
    assert diff[1] < 1e-5 and diff[2] < 1e-5


def test_ucy_zara01_splines(shared_data, tmp_path):
    d = shared_data / "ucy-crowds" / "zara01"
    text = (d / "annotation.vsp").read_text().splitlines()
    points = [ln for ln in text if "(2D point" in ln]
    s = make_store(tmp_path / "s", (35.17, 33.36, 150.0), {"zara": (homography(d / "H.txt"), None)})
    r = ingest_file(s, d / "annotation.vsp", "zara", "vsp", ReadOptions(start_ns=START_NS))
    assert int(text[0].split()[0]) == 148
    assert (r.n_valid, r.n_rejected, r.n_tracks) == (len(points), 0, 148)
    # SOURCE.md: vsp (279, -123) maps through H.txt to (0.60, 2.60); it is spline 1's first point
    x, y, frame = q(s, "SELECT x_m, y_m, frame FROM observations WHERE track_id = 'zara:1' ORDER BY t LIMIT 1")[0]
    assert (x, y, frame) == (pytest.approx(0.60, abs=0.005), pytest.approx(2.60, abs=0.005), 0)


# -- Stanford Drone Dataset ----------------------------------------------------------------------

def sdd_scales(path: Path) -> dict:
    scales, scene, video = {}, None, None
    for line in path.read_text().splitlines():  # the file is small YAML: scene -> video -> scale
        if re.match(r"^\S.*:\s*$", line):
            scene = line.strip().rstrip(":")
        elif re.match(r"^\s{3}\S.*:\s*$", line):
            video = line.strip().rstrip(":")
        elif "scale:" in line:
            scales[(scene, video)] = float(line.split(":")[1])
    return scales


@pytest.mark.parametrize("scene, video, n_tracks", [("nexus", "video5", 45), ("deathCircle", "video2", 35)])
def test_sdd(shared_data, tmp_path, scene, video, n_tracks):
    f = shared_data / "sdd" / scene / video / "annotations.txt"
    rows = [ln.split() for ln in f.read_text().splitlines() if ln.strip()]
    lost = sum(1 for r in rows if r[6] == "1")
    labels = Counter()
    for r in rows:
        labels[(r[0], r[9].strip('"'))] += 0
    by_label = Counter(lab for _, lab in labels)
    scale = sdd_scales(shared_data / "sdd" / "estimated_scales.yaml")[(scene, video)]
    H = np.array([[scale, 0, 0], [0, -scale, 0], [0, 0, 1.0]])
    s = make_store(tmp_path / "s", (37.4275, -122.1697, 30.0),
                   {"drone": (geo.HomographySensor.from_matrix(H), None)})
    r = ingest_file(s, f, "drone", "sdd", ReadOptions(start_ns=START_NS))
    assert (r.n_rows, r.n_skipped, r.n_valid, r.n_rejected) == (len(rows), lost, len(rows) - lost, 0)
    assert r.skip_reasons == {"lost (outside the view)": lost}
    assert r.n_tracks == n_tracks == len({k for k, _ in labels})
    classes = dict(q(s, "SELECT class, count(*) FROM tracks GROUP BY class"))
    want = Counter()
    names = {"Pedestrian": "person", "Skater": "person", "Biker": "bicycle", "Cart": "vehicle", "Car": "vehicle",
             "Bus": "vehicle"}
    for lab, n in by_label.items():
        want[names[lab]] += n
    assert classes == dict(want)
    # a top-down view: the box centre through the scale (image rows run south)
    first = next(r for r in rows if r[6] == "0")
    xmin, ymin, xmax, ymax, frame = (float(v) for v in first[1:6])
    x, y, t = q(s, "SELECT x_m, y_m, epoch_us(t) FROM observations WHERE track_id = ? AND frame = ?",
                [f"drone:{first[0]}", int(frame)])[0]
    assert (x, y) == (pytest.approx((xmin + xmax) / 2 * scale), pytest.approx(-(ymin + ymax) / 2 * scale))
    assert t == START_NS // 1000 + round(frame / 30 * 1e6)  # 0-based frames, the profile's 30 fps


# -- lat/lon CSV: AIS and BODS -------------------------------------------------------------------

def test_ais_suez(shared_data, tmp_path):
    """The profile's duplicates = 'mean': a vessel's fixes in one minute (the file's clock) become
    one row at the first's line, their mean; nothing is rejected, every merged row is counted."""
    f = shared_data / "ais-suez-evergiven" / "boat-positions.csv"
    rows = list(csv.DictReader(open(f, encoding="utf-8-sig")))
    by_key = defaultdict(list)
    for r in rows:
        by_key[(r["ID"], r["ais_pos_timestamp"])].append((float(r["latitude"]), float(r["longitude"])))
    merged = len(rows) - len(by_key)
    # the reject policy kept one row per minute of identical fixes and none of differing ones
    assert len(rows) - sum(1 for v in by_key.values() if len(set(v)) == 1) == 696
    s = tmp_path / "s"
    run_cli("init", s, "--origin", "30.5,32.4,0", check=0)
    run_cli("sensor", "add", s, "ais", "--ground", check=0)
    p = run_cli("ingest", s, f, "--sensor", "ais", "--format", "ais-suez")
    assert p.returncode == 0, p.stderr
    n, n_tr, lat0, lat1, lon0, lon1, t0, t1 = q(s, """SELECT count(*), count(DISTINCT track_id), min(lat_deg), max(lat_deg),
        min(lon_deg), max(lon_deg), min(t), max(t) FROM observations""")[0]
    assert (n, n_tr) == (len(by_key), 256)
    assert q(s, "SELECT n_rows, n_valid, n_rejected FROM ingests")[0] == (len(rows), len(by_key), 0)
    assert 29.77 <= lat0 and lat1 <= 31.81 and 32.0 <= lon0 and lon1 <= 32.8
    assert (t0, t1) == (datetime(2021, 3, 20, tzinfo=timezone.utc), datetime(2021, 3, 24, 12, 52, tzinfo=timezone.utc))
    details = json.loads(q(s, "SELECT details FROM runs WHERE kind = 'ingest'")[0][0])
    assert details["skipped"] == merged and sum(details["skip_reasons"].values()) == merged
    # every stored position is its minute's mean, computed here row by row
    got = q(s, """SELECT split_part(track_id, ':', 2), strftime(t, '%d/%m/%Y %H:%M'), lat_deg, lon_deg
                  FROM observations""")
    assert len(got) == len(by_key)
    for vid, when, lat, lon in got:
        fixes = by_key[(vid, when)]
        assert (lat, lon) == (pytest.approx(sum(a for a, _ in fixes) / len(fixes), abs=1e-12),
                              pytest.approx(sum(b for _, b in fixes) / len(fixes), abs=1e-12))


def test_bods_bus(shared_data, tmp_path):
    f = shared_data / "bods-liverpool-bus" / "route14_outbound.csv"
    rows = list(csv.DictReader(open(f)))
    trips = {(r["vehicle_id"], r["trip_id"]) for r in rows}
    s = make_store(tmp_path / "s", (53.4084, -2.9916, 50.0), {"bus": (GroundModel(), None)})
    r = ingest_file(s, f, "bus", "bods", ReadOptions())
    assert (r.n_rows, r.n_valid, r.n_rejected, r.n_tracks) == (1533, 1533, 0, len(trips))
    assert len(trips) == 16 and len({v for v, _ in trips}) == 8  # SOURCE.md: 8 vehicles, 16 trips
    ts = sorted(r["timestamp"] for r in rows)
    t0, t1 = q(s, "SELECT min(t), max(t) FROM observations")[0]
    assert t0.strftime("%Y-%m-%d %H:%M:%S") == ts[0] and t1.strftime("%Y-%m-%d %H:%M:%S") == ts[-1]
    one = rows[1]
    got = q(s, "SELECT lat_deg, lon_deg, epoch_us(t) FROM observations WHERE track_id = ? AND t = ?::TIMESTAMPTZ",
            [f"bus:{one['vehicle_id']}-{one['trip_id']}", one["timestamp"] + "Z"])[0]
    assert got[:2] == (float(one["latitude"]), float(one["longitude"]))
    # buses in a city: median speed while moving between 2 and 15 m/s
    med = q(s, "SELECT median(speed_mps) FROM observations WHERE speed_mps > 1")[0][0]
    assert 2 < med < 15


# -- VIRAT events + mapping ----------------------------------------------------------------------

def test_virat_events_and_objects(shared_data, tmp_path):
    ann = shared_data / "virat" / "annotations"
    s = make_store(tmp_path / "s", (42.0, -71.0, 30.0), {
        "v0100": (homography(shared_data / "virat/homography/VIRAT_0100_homography_img2world.txt", (640, 360)), (1280, 720)),
        "v0102": (homography(shared_data / "virat/homography/VIRAT_0102_homography_img2world.txt", (640, 360)), (1280, 720))})
    want_types = Counter()
    want_members = {}
    clip_start = {}
    with_objects = set()
    for i, ev in enumerate(sorted(ann.glob("*.viratdata.events.txt"))):
        clip = ev.name[len("VIRAT_S_"):len("VIRAT_S_") + 9]
        sensor = "v0100" if clip.startswith("0100") else "v0102"
        opts = ReadOptions(fps=23.976, start_ns=START_NS + i * 3600 * 10**9)
        clip_start[ev.name.split(".viratdata")[0]] = opts.start_ns
        if i < 2:  # the objects of two clips: members must name their tracks (the spine tests the rest)
            ingest_file(s, ev.with_name(ev.name.replace(".events.", ".objects.")), sensor, "virat", opts)
            with_objects.add(ev.name.split(".viratdata")[0])
        r = ingest_file(s, ev, sensor, "virat-events", opts)
        for line in ev.with_name(ev.name.replace(".events.", ".mapping.")).read_text().splitlines():
            v = line.split()
            if v:
                want_types[int(v[1])] += 1
                want_members[(clip, int(v[0]))] = {f"{sensor}:{clip}.{j}" for j, flag in enumerate(v[6:]) if flag == "1"}
        assert r.n_rejected == 0
    names = {9: "VIRAT_CARRYING", 11: "VIRAT_ENTERING_FACILITY", 12: "VIRAT_EXITING_FACILITY", 7: "VIRAT_GESTURING",
             10: "VIRAT_RUNNING"}
    got = dict(q(s, "SELECT type, count(*) FROM events GROUP BY type"))
    assert got == {names[k]: v for k, v in want_types.items()}
    assert sum(got.values()) == 66 and got["VIRAT_CARRYING"] == 50  # SOURCE.md
    members = {(json.loads(a)["clip"][len("VIRAT_S_"):len("VIRAT_S_") + 9], json.loads(a)["virat_event_id"]): set(m)
               for a, m in q(s, "SELECT attrs, members FROM events")}
    assert members == want_members
    # every member of the clips whose objects were ingested is a stored track
    named = q(s, """SELECT count(*), count(k.track_id) FROM events e JOIN event_members m USING (event_id)
                    LEFT JOIN tracks k USING (track_id) WHERE json_extract_string(e.attrs, '$.clip') IN
                    (SELECT unnest(?::VARCHAR[]))""", [sorted(with_objects)])[0]
    assert named[0] > 0 and named[0] == named[1]
    # event times are their frames on the clip's clock (0-based frames)
    for attrs, t0, t1 in q(s, "SELECT attrs, epoch_us(t_start), epoch_us(t_end) FROM events"):
        a = json.loads(attrs)
        start_us = clip_start[a["clip"]] // 1000
        assert t0 == start_us + round(a["start_frame"] / 23.976 * 1e6)
        assert t1 == start_us + round(a["end_frame"] / 23.976 * 1e6)
    # object ids restart in every clip: tracks are named per clip, so two clips share a sensor
    want_tracks = sum(len({ln.split()[0] for ln in (ann / f"{c}.viratdata.objects.txt").read_text().splitlines()
                           if ln.strip()}) for c in with_objects)
    assert q(s, "SELECT count(*) FROM tracks")[0][0] == want_tracks

"""The mover class where the input has none (iu_tracks.ingest.classify) and tracks.class_source.

Real labels: VIRAT objects (oblique camera, homography) and SDD (top-down drone) carry classes;
they are read, georegistered, hidden from the classifier, and its answers are counted against them.
MOTChallenge TUD-Stadtmitte (all people; its ground truth has ground coordinates, so a homography
is fitted to them): the ground truth and a tracker's output, classified. Planted: a MOT tracker
file without classes ingested into a store (person-sized boxes walking, vehicle-sized boxes
driving); class_source is input / default / inferred as the input says; a store whose tracks
table predates class_source gets the column from its next ingest.

What was looked at: VIRAT's misses were examined (session 11) and the frame-edge rule came from
them (boxes cut by the frame); VIRAT is no longer fully held out. SDD was examined for its low
score but nothing was changed for it; TUD did not drive any change.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iu_tracks import geo
from iu_tracks.ingest import classify
from iu_tracks.ingest.pipeline import georegister, ingest_file
from iu_tracks.ingest.profile import find_profile
from iu_tracks.ingest.readers import ReadOptions, reader_for
from iu_tracks.store import Site, connect, init_store, writer

T0 = 1780322400 * 10**9


def _inferred(path, profile, model, image_point, opts, image_size=None):
    """(truth class, inferred class) per track of a labelled file, its labels hidden."""
    p = reader_for(find_profile(profile, None)).read(path, opts)
    obs, _ = georegister(p.rows, "s", model, Site(0.0, 0.0, 0.0), p.rejects, image_point)
    c = obs.cols
    ev = classify.evidence(obs.track, len(obs.names), c["t_ns"], c["x_m"], c["y_m"],
                           (c["box_left_px"], c["box_top_px"], c["box_width_px"], c["box_height_px"]), model,
                           image_point, obs.by_track, image_size)
    return pd.DataFrame({"truth": obs.track_class, "got": classify.decide(ev, image_point)})


def _accuracy(df: pd.DataFrame) -> tuple[float, int]:
    pv = df[df["truth"].isin(["person", "vehicle"])]
    return float((pv["truth"] == pv["got"]).mean()), len(pv)


def test_virat_classes_from_size_and_speed(shared_data):
    """VIRAT's 199 person / vehicle tracks (190 / 9), 1280 x 720 frames. Thresholds derived from
    physical sizes (classify.py), none fitted here; but VIRAT's misses were looked at when the
    frame-edge rule and the person-width rule were added, so it is not fully held out. Measured
    0.955 (182 people, 8 vehicles right; the target 0.95): every miss an abstention `unknown`, no
    person taken for a vehicle or the reverse. Of the 8 people `unknown`: 7 seen only in boxes cut
    by the frame, standing still (no size, no speed); one jogging (2.3 m/s) in a box 1.03 m wide,
    aspect 1.23 (the band between a person's and a car's width, squat). The vehicle `unknown`: a
    parked car 1.22 m wide, aspect 0.85 (the band, squat). Before the person-width rule (a box no
    wider than a person, 1.0 m, is a person whatever its shape): 0.920, with 7 squat people 0.37-0.99
    m wide left to a speed they did not have (standing, sitting, or hidden below the waist). Before
    the frame-edge rule: 0.935."""
    ann = shared_data / "virat" / "annotations"
    if not ann.is_dir():
        pytest.skip(f"no VIRAT annotations at {ann}")
    parts = []
    for f in sorted(ann.glob("*.viratdata.objects.txt")):
        scene = f.name[len("VIRAT_S_"):len("VIRAT_S_") + 4]
        h = shared_data / "virat" / "homography" / f"VIRAT_{scene}_homography_img2world.txt"
        model = geo.HomographySensor.from_matrix(geo.read_h_txt(h), 0.0, (640, 360))
        parts.append(_inferred(f, "virat", model, "foot", ReadOptions(fps=23.976, start_ns=T0), (1280, 720)))
    df = pd.concat(parts)
    acc, n = _accuracy(df)
    print(f"\nVIRAT inferred class: accuracy {acc:.3f} on {n} person / vehicle tracks\n"
          + pd.crosstab(df["truth"], df["got"]).to_string())
    assert n >= 150 and acc >= 0.945
    swapped = df["truth"].isin(["person", "vehicle"]) & df["got"].isin(["person", "vehicle"]) & (df["truth"] != df["got"])
    assert not swapped.any()


def test_sdd_top_down_footprints(shared_data):
    """SDD (top-down; the annotators' boxes are loose, the scale estimated), held out: measured
    0.585 on 65 person / vehicle tracks of nexus video5 and deathCircle video2 (vehicles 30 of 31;
    25 of 34 people's boxes are longer than the 2.25 m split between a person's footprint and a
    car's length, so they read as vehicles). Looked at, nothing changed: the annotators' boxes are
    loose (people's median 1.6 x 2.5 m, cars' 2.4 x 5.0 m against a car's 1.8 x 4.5 m), a margin
    no physical size gives; the shorter side against the 1.3 m width split would score 0.60."""
    root = shared_data / "sdd"
    if not root.is_dir():
        pytest.skip(f"no SDD at {root}")
    text = (root / "estimated_scales.yaml").read_text()
    parts = []
    for scene, video in (("nexus", "video5"), ("deathCircle", "video2")):
        scale = float(re.search(scene + r":\n(?:.*\n)*?\s+" + video + r":\n\s+scale: ([0-9.]+)", text).group(1))
        model = geo.HomographySensor.from_matrix(np.array([[scale, 0, 0], [0, -scale, 0], [0, 0, 1.0]]))
        parts.append(_inferred(root / scene / video / "annotations.txt", "sdd", model, "centre",
                               ReadOptions(start_ns=T0)))
    df = pd.concat(parts)
    acc, n = _accuracy(df)
    print(f"\nSDD inferred class: accuracy {acc:.3f} on {n} person / vehicle tracks\n"
          + pd.crosstab(df["truth"], df["got"]).to_string())
    assert n >= 60 and acc >= 0.55
    assert ((df["truth"] == "vehicle") & (df["got"] == "vehicle")).sum() >= 28


def test_tud_people_from_size_and_speed(shared_data):
    """TUD-Stadtmitte (640 x 480, 25 fps; everyone a pedestrian), a check that drove no change:
    the homography is fitted to the ground truth's ground coordinates (the sensor model, not the
    labels). Measured: the ground truth's 10 tracks all `person`; the tracker output's 12 tracks
    11 `person`, one `unknown` (a 7-row fragment whose foot point jumps 10 m/s), none `vehicle`."""
    d = shared_data / "motchallenge-tud" / "TUD-Stadtmitte"
    if not (d / "gt.txt").is_file():
        pytest.skip(f"no TUD-Stadtmitte at {d}")
    gt = np.loadtxt(d / "gt.txt", delimiter=",")
    fit = geo.fit_homography(np.column_stack([gt[:, 2] + gt[:, 4] / 2, gt[:, 3] + gt[:, 5]]), gt[:, 7:9])
    model = geo.HomographySensor(fit.transform)
    got = {f: _inferred(d / f, "mot", model, "foot", ReadOptions(fps=25.0, start_ns=T0), (640, 480))["got"]
           for f in ("gt.txt", "test.txt")}
    print("\nTUD-Stadtmitte inferred class: " + ", ".join(f"{f} {g.value_counts().to_dict()}" for f, g in got.items()))
    assert (got["gt.txt"] == "person").all() and len(got["gt.txt"]) == 10
    assert (got["test.txt"] == "person").sum() >= 10 and not (got["test.txt"] == "vehicle").any()


def test_boxes_cut_by_the_frame_are_not_sizes():
    """A box within EDGE_PX of the frame is cut by it: it gives no size (the track's other boxes
    do); without the image size every box counts."""
    model = geo.HomographySensor.from_matrix(np.diag([0.025, 0.025, 1.0]))
    # track 0: a car cut by the frame's left edge (a 30 px sliver), then whole (180 px); track 1: only cut
    track = np.array([0, 0, 0, 0, 1, 1])
    left = np.array([0.0, 0.0, 400.0, 410.0, 1250.0, 1252.0])
    w = np.array([30.0, 30.0, 180.0, 180.0, 30.0, 28.0])
    top, h = np.full(6, 300.0), np.full(6, 80.0)
    t = np.arange(6, dtype=np.int64) * 10**8
    wm, _, _ = classify.box_sizes(track, 2, (left, top, w, h), model, t, "foot", (1280, 720))
    assert wm[0] == pytest.approx(4.5) and np.isnan(wm[1])
    wm, _, _ = classify.box_sizes(track, 2, (left, top, w, h), model, t, "foot")
    assert wm[0] == pytest.approx(0.75) and wm[1] == pytest.approx(0.7)


def test_decide_on_known_evidence():
    """The rules on hand-made evidence: sizes decide where there are boxes, speeds where not."""
    nan = np.nan
    ev = classify.Evidence(
        width_m=np.array([0.6, 2.0, 1.2, 0.6, nan, nan, nan, nan, 0.5, 1.1, 1.1]),
        height_m=np.array([1.7, 1.5, 1.0, 1.7, nan, nan, nan, nan, 0.5, 1.0, 1.6]),
        aspect=np.array([2.8, 0.75, 0.8, 2.8, nan, nan, nan, nan, 1.0, 0.9, 1.45]),
        speed_p50_mps=np.array([1.3, 0.0, 5.0, 6.0, 1.3, 9.0, 0.0, nan, 0.0, 0.0, 0.0]),
        speed_p90_mps=np.array([1.6, 0.1, 6.0, 7.0, 1.6, 10.0, 0.0, nan, 0.0, 0.0, 0.0]))
    # the last three: squat and no wider than a person (standing, half hidden); squat in the band
    # between a person's and a car's width (speed decides: none); tall in the band
    assert list(classify.decide(ev)) == ["person", "vehicle", "vehicle", "unknown", "person", "vehicle",
                                         "unknown", "unknown", "person", "unknown", "person"]


def _store(tmp_path, scale=0.025):
    s = tmp_path / "s"
    init_store(s, Site(49.87, 8.65, 150.0))
    model = geo.HomographySensor.from_matrix(np.diag([scale, scale, 1.0]))
    with writer(s, "test") as con:
        d = model.to_dict(embed_terrain=True)
        con.execute("INSERT INTO sensors VALUES (?, ?, ?, ?, ?, now())", ["cam", d["kind"], json.dumps(d), 1280, 720])
    return s


def _mot_file(path, with_class: bool, id0: int = 1):
    """Two walkers (30 x 80 px boxes = 0.75 x 2 m at 1.4 m/s) and two cars (180 x 80 px = 4.5 x 2 m,
    8 m/s), 10 fps for 20 s, 0.025 m per pixel; MOT tracker output (10 columns) or ground truth (9)."""
    lines = []
    for tid, (w, h, v) in enumerate([(30, 80, 1.4), (30, 80, 1.4), (180, 80, 8.0), (180, 80, 8.0)], start=id0):
        for f in range(1, 201):
            left = 100 + (f - 1) * 0.1 * v / 0.025
            top = 200 + 150 * (tid - id0)
            rest = f"1,{1 if w < 100 else 3},1" if with_class else "1,-1,-1,-1"
            lines.append(f"{f},{tid},{left:.1f},{top:.1f},{w},{h},{rest}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _tracks(store):
    con = connect(store)
    try:
        return con.execute("SELECT track_id, class, class_source FROM tracks ORDER BY track_id").fetchall()
    finally:
        con.close()


def test_ingest_infers_the_class_and_says_so(tmp_path):
    s = _store(tmp_path)
    opts = ReadOptions(fps=10.0, start_ns=T0)
    ingest_file(s, _mot_file(tmp_path / "trk.txt", False), "cam", "mot", opts, link=False)
    assert _tracks(s) == [("cam:1", "person", "inferred"), ("cam:2", "person", "inferred"),
                          ("cam:3", "vehicle", "inferred"), ("cam:4", "vehicle", "inferred")]
    s2 = _store(tmp_path / "b")
    ingest_file(s2, _mot_file(tmp_path / "gt.txt", True), "cam", "mot", opts, link=False)
    assert {(c, src) for _, c, src in _tracks(s2)} == {("person", "input"), ("vehicle", "input")}
    s3 = _store(tmp_path / "c")
    ingest_file(s3, _mot_file(tmp_path / "trk.txt", False), "cam", "mot", ReadOptions(fps=10.0, start_ns=T0,
                                                                                    default_class="person"), link=False)
    assert {(c, src) for _, c, src in _tracks(s3)} == {("person", "default")}


def test_older_store_gets_the_column(tmp_path):
    """A tracks table without class_source (a store made before it): the next ingest adds the
    column; the rows written before hold NULL there."""
    s = _store(tmp_path)
    opts = ReadOptions(fps=10.0, start_ns=T0)
    ingest_file(s, _mot_file(tmp_path / "a.txt", False), "cam", "mot", opts, link=False)
    with writer(s, "test") as con:
        con.execute("ALTER TABLE tracks DROP COLUMN class_source")
    ingest_file(s, _mot_file(tmp_path / "b.txt", False, id0=11), "cam", "mot", opts, link=False)
    rows = _tracks(s)
    assert [r[2] for r in rows if r[0] in ("cam:1", "cam:2", "cam:3", "cam:4")] == [None] * 4
    assert {(r[1], r[2]) for r in rows if r[0] in ("cam:11", "cam:12", "cam:13", "cam:14")} == {
        ("person", "inferred"), ("vehicle", "inferred")}


@given(st.lists(st.tuples(st.integers(0, 7), st.floats(0, 50, allow_nan=False)), min_size=1, max_size=200))
@settings(max_examples=60, deadline=None)
def test_per_track_quantiles_equal_a_sort_per_track(rows):
    tr = np.array([r[0] for r in rows], np.int64)
    v = np.array([r[1] for r in rows])
    q50, q90 = classify._quantiles(tr, v, 8, (0.5, 0.9))
    for k in range(8):
        r = np.sort(v[tr == k])
        if not len(r):
            assert np.isnan(q50[k]) and np.isnan(q90[k])
        else:
            assert q50[k] == r[int(np.floor(0.5 * (len(r) - 1)))] and q90[k] == r[int(np.floor(0.9 * (len(r) - 1)))]

"""Inputs that must not corrupt: the bad-input matrix (every valid row lands, every bad one is
reported with its line), per-column ranges, undecodable bytes, duplicate policies, names,
GeoJSON limits and deep documents."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from iu_tracks import geo
from iu_tracks.errors import ConfigError, InputError
from iu_tracks.ingest.duplicates import resolve
from iu_tracks.ingest.pipeline import ingest_file
from iu_tracks.ingest.profile import load_profile, profile_from_dict
from iu_tracks.ingest.readers import MotReader, ReadOptions, TableReader
from iu_tracks.ingest.sensors import GroundModel
from iu_tracks.names import MAX_NAME_LEN, check_name
from iu_tracks.site.objects import features_to_frame, read_geojson
from iu_tracks.store import Site, connect, init_store, writer

START_NS = 1_767_225_600 * 10**9  # 2026-01-01
ORIGIN = (49.8728, 8.6512, 150.0)


def _store(path, sensors):
    init_store(path, Site(*ORIGIN))
    with writer(path, "test") as con:
        for name, model in sensors.items():
            d = model.to_dict()
            con.execute("INSERT INTO sensors VALUES (?, ?, ?, 640, 480, now())", [name, d["kind"], json.dumps(d)])
    return path


def _q(store, sql):
    con = connect(store)
    try:
        return con.execute(sql).fetchall()
    finally:
        con.close()


def _matrix_file(path, good: list[bytes], bad: list[tuple[bytes, str]], seed: int) -> tuple[dict, dict]:
    """Valid and bad lines interleaved at random; returns {line: good row} and {line: reason regex}."""
    rows = [(g, None) for g in good] + list(bad)
    order = np.random.default_rng(seed).permutation(len(rows))
    lines, want_good, want_bad = [], {}, {}
    for n, i in enumerate(order, 1):
        text, why = rows[i]
        lines.append(text)
        (want_good if why is None else want_bad)[n] = text if why is None else why
    path.write_bytes(b"\n".join(lines) + b"\n")
    return want_good, want_bad


def _check_reported(rejects: list[str], name: str, want_bad: dict, header: int = 0) -> None:
    """Each bad line reported once, with its line number and a reason matching the expected one."""
    got = {int(m[1]) - header: m[2] for m in (re.match(rf".*{re.escape(name)}:(\d+): (.*)", x) for x in rejects)}
    assert set(got) == set(want_bad)
    for line, why in want_bad.items():
        assert re.search(why, got[line]), (line, got[line], why)


MOT_BAD = [
    (b"99999999999999999999,1,10,10,5,5,1,-1,-1,-1", r"frame is out of range .*2\^53"),
    (b"9223372036854775807,1,10,10,5,5,1,-1,-1,-1", r"frame is out of range"),
    (b"1000000000000000,1,10,10,5,5,1,-1,-1,-1", r"frame = 1000000000000000 .*before 2262"),
    (b"0,1,10,10,5,5,1,-1,-1,-1", r"frame = 0 \(expected >= 1"),
    (b"2.5,1,10,10,5,5,1,-1,-1,-1", r"frame is not an integer: '2.5'"),
    (b"3,1.2e29,10,10,5,5,1,-1,-1,-1", r"id is out of range"),
    (b"3,-4,10,10,5,5,1,-1,-1,-1", r"id = -4 \(expected >= 0\)"),
    (b"3,7,1e400,10,5,5,1,-1,-1,-1", r"bb_left is out of range .*'1e400'"),
    (b"3,7,1e300,10,5,5,1,-1,-1,-1", r"bb_left = 1e\+300 \(expected an image coordinate"),
    (b"3,7,10,nan,5,5,1,-1,-1,-1", r"bb_top is not a finite number: 'nan'"),
    (b"3,7,10,10,0,5,1,-1,-1,-1", r"bb_width = 0 \(expected > 0\)"),
    (b"3,7,10,10,5,abc,1,-1,-1,-1", r"bb_height is not a number: 'abc'"),
    (b"3,7,10,10,5,,1,-1,-1,-1", r"bb_height is not a number: ''"),
    (b"3,7,10,10,5", r"too few columns: 5"),
    (b"3,7,10,10,5,5,1,-1,-1,-1,9", r"too many columns: 11"),
    (b"3,7,10,10,5,5,1,-1,-1,caf\xe9", r"not UTF-8 text: byte 0xe9 at column 26"),
    (b"\xff\xfe3,7,10,10,5,5,1,-1,-1,-1", r"not UTF-8 text: byte 0xff at column 1"),
    (b"3,7,10,10,5,5,1e999,-1,-1,-1", r"conf is out of range"),
]


@pytest.mark.parametrize("seed", [0, 1])
def test_bad_input_matrix_mot(tmp_path, seed):
    """Every kind of bad MOT row, mixed at random with valid ones: each valid row is stored (its
    frame, id and box exactly), each bad one is reported once, with its line and its reason."""
    good = [f"{f},{i},{10 * i + f}.5,{20 + f},{5 + i},{9 + f},0.9,-1,-1,-1".encode() for f in range(1, 31)
            for i in (1, 2)]
    want_good, want_bad = _matrix_file(tmp_path / "m.txt", good, MOT_BAD, seed)
    s = _store(tmp_path / "s", {"cam": geo.HomographySensor.from_matrix(np.eye(3), 0.0, (1, 1))})
    r = ingest_file(s, tmp_path / "m.txt", "cam", "mot", ReadOptions(fps=10, start_ns=START_NS))
    assert (r.n_rows, r.n_valid, r.n_rejected) == (len(good) + len(MOT_BAD), len(good), len(MOT_BAD))
    _check_reported(r.rejects, "m.txt", want_bad)
    stored = _q(s, "SELECT frame, split_part(track_id, ':', 2), box_left_px, box_top_px FROM observations")
    expect = {(int(t.split(b",")[0]), t.split(b",")[1].decode(), float(t.split(b",")[2]), float(t.split(b",")[3]))
              for t in want_good.values()}
    assert set(stored) == expect and len(stored) == len(expect)


CSV_PROFILE = {"source": {"kind": "csv", "header": True}, "columns": {"id": "id", "time": "t", "x_m": "x", "y_m": "y",
                                                                      "class": "kind"},
               "time": {"base": "epoch_s"}, "coords": {"frame": "lvcs"}}
CSV_BAD = [
    (b'a,1e400,1,2,car', r"time \(column 't'\) is out of range"),
    (b'a,1e12,1,2,car', r"time \(column 't'\) = 1000000000000 \(expected a time between 1677"),
    (b'a,-1e11,1,2,car', r"expected a time between 1677"),
    (b'a,soon,1,2,car', r"time \(column 't'\) is not a number: 'soon'"),
    (b'a,1767225700,1e300,2,car', r"x_m \(column 'x'\) = 1e\+300 \(expected metres within 20,000 km"),
    (b'a,1767225700,inf,2,car', r"x_m \(column 'x'\) is not a finite number: 'inf'"),
    (b'a\x00b,1767225700,1,2,car', r"id \(column 'id'\) = 'a\\x00b' \(expected no control characters"),
    (b',1767225700,1,2,car', r"id \(column 'id'\) is empty"),
    (b'"a,1767225700,1,2,car', r"unbalanced quotes"),
    (b'\xe9t\xe9,1767225700,1,2,car', r"not UTF-8 text: byte 0xe9 at column 1"),
    (b'a,1767225700,1,2', r"too few columns: 4"),
]


@pytest.mark.parametrize("seed", [0, 1])
def test_bad_input_matrix_table(tmp_path, seed):
    """The generic reader: times past int64 ns, metres beyond the Earth, control characters in
    ids, quotes and bytes, mixed with valid rows (quoted, unquoted, non-ASCII ids)."""
    good = [f'{i},{START_NS // 10**9 + f},{f}.25,{-f},"car"'.encode() for f in range(20) for i in ("b", "é7")]
    want_good, want_bad = _matrix_file(tmp_path / "d.csv", good, CSV_BAD, seed)
    data = (tmp_path / "d.csv").read_bytes()
    (tmp_path / "d.csv").write_bytes(b"id,t,x,y,kind\n" + data)
    s = _store(tmp_path / "s", {"gps": GroundModel()})
    prof = profile_from_dict(CSV_PROFILE, "test profile", "csvtest")
    r = ingest_file(s, tmp_path / "d.csv", "gps", None, ReadOptions(), profile=prof)
    assert (r.n_valid, r.n_rejected) == (len(good), len(CSV_BAD))
    _check_reported(r.rejects, "d.csv", want_bad, header=1)
    stored = _q(s, "SELECT split_part(track_id, ':', 2), epoch(t)::BIGINT, x_m FROM observations")
    expect = {(t.split(b",")[0].decode(), int(t.split(b",")[1]), float(t.split(b",")[2])) for t in want_good.values()}
    assert set(stored) == expect and len(stored) == len(expect)


def test_iso_times_beyond_int64_ns_are_rejected(tmp_path):
    prof = profile_from_dict({**CSV_PROFILE, "time": {"base": "iso"}}, "test", "iso")
    f = tmp_path / "d.csv"
    f.write_text("id,t,x,y,kind\na,2026-01-01T00:00:00Z,1,2,car\na,9999-12-31T00:00:00Z,1,2,car\n"
                 "a,1500-01-01 00:00,1,2,car\n")
    p = TableReader(prof).read(f, ReadOptions())
    assert list(p.rows["line"]) == [2]
    assert [m.split(": ", 1)[1] for m in p.rejects.messages(f)] == [
        "time (column 't') is outside 1677-09-22..2262-04-11 UTC (the range of int64 nanoseconds): "
        f"{v!r}" for v in ("9999-12-31T00:00:00Z", "1500-01-01 00:00")]


def test_a_file_of_latin1_keeps_its_ascii_lines(tmp_path):
    f = tmp_path / "m.txt"
    f.write_bytes(b"1,1,1,1,2,2,1,-1,-1,-1\n" + b"2,1,1,1,2,2,1,-1,-1,caf\xe9\n" * 3 + b"3,1,1,1,2,2,1,-1,-1,-1\n")
    p = MotReader().read(f, ReadOptions(fps=1, start_ns=0))
    assert list(p.rows["frame"]) == [1, 3] and p.rejects.rejected.sum() == 3


def test_mot_class_column_out_of_range_is_a_reject_not_an_index_error(tmp_path):
    f = tmp_path / "gt.txt"
    f.write_text("1,1,1,1,2,2,1,1,1\n2,1,1,1,2,2,1,1e400,1\n3,1,1,1,2,2,1,1e15,1\n4,1,1,1,2,2,1,-3,1\n")
    p = MotReader().read(f, ReadOptions(fps=1, start_ns=0))
    assert list(p.rows["frame"]) == [1]
    assert [m.split(": ", 1)[1].split(" ")[0] for m in p.rejects.messages(f)] == ["class"] * 3


# -- duplicate policies ------------------------------------------------------------------------

def _dups(tmp_path, policy):
    prof = profile_from_dict({**CSV_PROFILE, "duplicates": policy}, "test", "dup")
    f = tmp_path / "d.csv"
    f.write_text("id,t,x,y,kind\na,10,1,2,car\na,10,3,6,car\nb,10,5,5,car\na,11,0,0,car\na,10,5,1,car\nb,10,5,5,car\n")
    from iu_tracks.ingest.readers import reader_for

    return reader_for(prof).read(f, ReadOptions()), f


def test_duplicates_mean_and_first(tmp_path):
    p, _ = _dups(tmp_path, "mean")
    rows = p.rows.sort_values("line")
    assert list(rows["line"]) == [2, 4, 5]
    assert (rows["x_m"].tolist(), rows["y_m"].tolist()) == ([3.0, 5.0, 0.0], [3.0, 5.0, 0.0])
    assert p.n_skipped == 3 and sum(p.skip_reasons.values()) == 3 and not p.rejects.rejected.any()
    p, _ = _dups(tmp_path, "first")
    assert sorted(p.rows["line"]) == [2, 4, 5] and sorted(p.rows["x_m"]) == [0.0, 1.0, 5.0]


def test_duplicates_reject_is_the_pipelines(tmp_path):
    p, f = _dups(tmp_path, "reject")
    assert len(p.rows) == 6  # the reader keeps them: the pipeline rejects them (test_ingest_pipeline)
    assert resolve(p, "reject") is p and len(p.rows) == 6


def test_mean_longitude_across_the_antimeridian(tmp_path):
    prof = profile_from_dict({**CSV_PROFILE, "columns": {"id": "id", "time": "t", "lat_deg": "y", "lon_deg": "x"},
                              "coords": {"frame": "wgs84"}, "duplicates": "mean"}, "test", "dup")
    f = tmp_path / "d.csv"
    f.write_text("id,t,x,y\na,10,179.5,1\na,10,-179.7,3\n")
    p = TableReader(prof).read(f, ReadOptions())
    p = resolve(p, "mean")
    assert p.rows["lon_deg"].tolist() == [pytest.approx(179.9)] and p.rows["lat_deg"].tolist() == [2.0]


@pytest.mark.parametrize("bad", ["keep", 1, ["mean"]])
def test_duplicates_policy_is_validated(bad):
    with pytest.raises(ConfigError, match="duplicates"):
        profile_from_dict({**CSV_PROFILE, "duplicates": bad}, "test", "dup")


def test_ais_profile_declares_mean():
    from iu_tracks.ingest.profile import shipped_profiles

    assert load_profile(shipped_profiles()["ais-suez"]).duplicates == "mean"


# -- names, GeoJSON, deep documents -------------------------------------------------------------

@pytest.mark.parametrize("name", ["cam1", "v0100", "zara_01", "a.b-c", "x" * MAX_NAME_LEN])
def test_good_names(name):
    assert check_name(name, "sensor") == name


@pytest.mark.parametrize("name", ["", "..", "a..b", "a/b", "a b", "cam\n", "x" * (MAX_NAME_LEN + 1), "café",
                                  ".x", "-x", "a:b", "a\x00b", None, 3])
def test_bad_names(name):
    with pytest.raises(InputError, match="sensor name"):
        check_name(name, "sensor")


def _fc(features):
    return {"type": "FeatureCollection", "features": features}


def _point(name, lon, lat):
    return {"type": "Feature", "properties": {"name": name}, "geometry": {"type": "Point", "coordinates": [lon, lat]}}


def test_swapped_lon_lat_is_refused_with_a_hint(tmp_path):
    f = tmp_path / "o.geojson"
    f.write_text(json.dumps(_fc([_point("gate", 8.652, 49.873), _point("lot", 49.873, 8.652)])))
    feats = read_geojson(f)
    with pytest.raises(InputError, match=r"feature 1 \('lot'\) reaches \d,\d{3}\.\d km .* 50 km .*lon/lat swapped\?"):
        features_to_frame(feats, f, *ORIGIN)
    near = features_to_frame(feats[:1], f, *ORIGIN)
    assert len(near) == 1
    far = _fc([_point("tower", 8.652 + 0.2, 49.873)])  # ~14 km east: within 50 km, not within 10
    f.write_text(json.dumps(far))
    assert len(features_to_frame(read_geojson(f), f, *ORIGIN)) == 1
    with pytest.raises(InputError, match="beyond the limit of 10 km"):
        features_to_frame(read_geojson(f), f, *ORIGIN, max_distance_m=10e3)


@pytest.mark.parametrize("name", ["gate A", "../x", "a\nb", "x" * 5000])
def test_object_names_are_checked(tmp_path, name):
    f = tmp_path / "o.geojson"
    f.write_text(json.dumps(_fc([_point(name, 8.652, 49.873)])))
    with pytest.raises(InputError, match=r"feature 0: object name"):
        read_geojson(f)


@pytest.mark.parametrize("doc", ["[" * 100_000 + "]" * 100_000, '{"type": "FeatureCollection", "features": '
                                 + "[" * 50_000 + "]" * 50_000 + "}", "[1, 2]", '"text"', "{", ""])
def test_deep_or_odd_geojson_is_an_input_error(tmp_path, doc):
    f = tmp_path / "o.geojson"
    f.write_text(doc)
    with pytest.raises(InputError):
        read_geojson(f)


@pytest.mark.parametrize("loader", ["profile", "rules", "layout"])
def test_deep_toml_is_a_config_error(tmp_path, loader):
    from iu_tracks.events.rules import load_rules
    from iu_tracks.replay.layout import load_layout

    f = tmp_path / "x.toml"
    f.write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    load = {"profile": load_profile, "rules": load_rules, "layout": load_layout}[loader]
    with pytest.raises(ConfigError, match="nested too deeply"):
        load(f)
    f.write_bytes(b"name = \"caf\xe9\"\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load(f)


def test_a_character_split_across_two_lines_rejects_both(tmp_path):
    """'\\xc3' ending one line and '\\xa9' starting the next are 'é' only if the newline between them
    is ignored: both lines are bad (found by the fuzz: a line-end-free decode let them through)."""
    f = tmp_path / "m.txt"
    f.write_bytes(b"1,1,1,1,2,2,1,-1,-1,-1\n2,1,1,1,2,2,1,-1,-1,x\xc3\n\xa92,1,1,1,2,2,1,-1,-1,-1\n3,1,1,1,2,2,1,-1,-1,-1\n")
    p = MotReader().read(f, ReadOptions(fps=1, start_ns=0))
    assert list(p.rows["frame"]) == [1, 3]
    assert [m.split(": ", 1)[1] for m in p.rejects.messages(f)] == [
        "not UTF-8 text: byte 0xc3 at column 22", "not UTF-8 text: byte 0xa9 at column 1"]

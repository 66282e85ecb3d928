"""The image-only sensor model (geo/image_only.py): pixels kept as pixels, parameters carried into
pixels by one scale, and the store's rules for it (sensor add, objects import --sensor)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from helpers import run_main
from hypothesis import given, settings
from hypothesis import strategies as st

from iu_tracks import geo
from iu_tracks.errors import InputError
from iu_tracks.events.in_pixels import rules_in_pixels
from iu_tracks.events.rules import load_rules
from iu_tracks.geo.sensors_image_only import ImageOnlySensor, scale_power
from iu_tracks.link import LinkParams
from iu_tracks.smooth import SmoothParams
from iu_tracks.store import connect

finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(finite, finite), min_size=1, max_size=20))
def test_pixels_go_to_x_u_y_minus_v_and_back(uv):
    m = ImageOnlySensor((640, 480), 108.0)
    uv = np.array(uv)
    g = m.image_to_ground(uv)
    assert np.array_equal(g[:, 0], uv[:, 0]) and np.array_equal(g[:, 1], -uv[:, 1]) and not g[:, 2].any()
    assert np.array_equal(m.ground_to_image(g), uv)


def test_nan_rows_stay_nan_and_the_model_round_trips_through_its_dict():
    m = ImageOnlySensor((640, 480), 108.0)
    g, ok = m.image_to_ground_with_mask([[1.0, 2.0], [np.nan, 3.0]])
    assert ok.tolist() == [True, False] and np.isnan(g[1]).all()
    d = json.loads(json.dumps(m.to_dict()))
    assert d == {"kind": "image_only", "image_size": [640, 480], "px_per_m": 108.0}
    back = geo.model_from_dict(d)
    assert isinstance(back, ImageOnlySensor) and back.image_size == (640, 480) and back.px_per_m == 108.0
    for bad in ((0, 480), (640, -1)):
        with pytest.raises(InputError, match="each side"):
            ImageOnlySensor(bad)
    for s in (0.0, -3.0, float("nan"), float("inf")):
        with pytest.raises(InputError, match="px_per_m"):
            ImageOnlySensor((640, 480), s)


def test_metre_parameters_are_scaled_by_their_unit_suffix():
    m = ImageOnlySensor((640, 480), 50.0)
    assert [scale_power(k) for k in ("d_m", "v_mps", "a_mps2", "q_m2ps3", "d_m2ps", "t_s", "a_deg", "gate_prob")] \
        == [1, 1, 1, 2, 2, 0, 0, 0]
    sp = m.in_pixels(SmoothParams(q_m2ps3=1.0, r_m=0.5, heading_min_speed_mps=0.3))
    assert (sp.q_m2ps3, sp.r_m, sp.heading_min_speed_mps) == (2500.0, 25.0, 15.0)
    lp, base = m.in_pixels(LinkParams()), LinkParams()
    for f in dataclasses.fields(base):
        a, b = getattr(base, f.name), getattr(lp, f.name)
        assert b == (a * 50.0 ** scale_power(f.name) if scale_power(f.name) and not isinstance(a, bool) else a), f.name


def test_the_rules_name_the_image_only_kind_as_the_model_does():
    from iu_tracks.events import in_pixels
    from iu_tracks.geo import sensors_image_only

    assert in_pixels.KIND == sensors_image_only.KIND


def test_a_rule_set_in_pixels_scales_lengths_and_speeds_only_and_has_its_own_hash():
    rules = load_rules()
    px = rules_in_pixels(rules, ImageOnlySensor((640, 480), 100.0))
    stop, stop_px = rules.base("STOP"), px.base("STOP")
    assert stop_px.v_stop_mps == pytest.approx(100 * stop.v_stop_mps) and stop_px.t_min_s == stop.t_min_s
    assert px.base("ENTER").depth_m == pytest.approx(100 * rules.base("ENTER").depth_m)
    assert px.base("TURN").angle_min_deg == rules.base("TURN").angle_min_deg
    assert px.motion == rules.motion  # times only
    # overrides too (default.toml's vehicle STOP thresholds)
    for ov, ov_px in zip(rules.overrides, px.overrides, strict=True):
        for (name, ch), (name_px, ch_px) in zip(ov.sections, ov_px.sections, strict=True):
            for (k, v), (_, v_px) in zip(ch, ch_px, strict=True):
                assert v_px == (v * 100.0 if scale_power(k) and not isinstance(v, bool) else v), (name, k)
    assert px.sha256 != rules.sha256
    assert px.sha256 != rules_in_pixels(rules, ImageOnlySensor((640, 480), 101.0)).sha256
    assert px.name.endswith("(in px, 100 px/m)")


def test_an_image_only_camera_has_a_store_of_its_own(tmp_path, capsys):
    s = tmp_path / "s"
    run_main(capsys, "init", s, "--origin", "0,0,0", check=0)
    assert "needs --size" in run_main(capsys, "sensor", "add", s, "cam1", "--image-only", check=2).stderr
    assert "--px-per-m goes with --image-only" in run_main(capsys, "sensor", "add", s, "g", "--ground", "--px-per-m",
                                                           "3", check=2).stderr
    run_main(capsys, "sensor", "add", s, "cam1", "--image-only", "--size", "640x480", "--px-per-m", "90", check=0)
    err = run_main(capsys, "sensor", "add", s, "gps", "--ground", check=1).stderr
    assert "holds the image-only camera 'cam1'" in err
    err = run_main(capsys, "sensor", "add", s, "cam2", "--image-only", "--size", "640x480", check=1).stderr
    assert "store of its own" in err
    run_main(capsys, "sensor", "add", s, "cam1", "--image-only", "--size", "320x240", check=0)  # replacing itself is fine
    gj = tmp_path / "lonlat.geojson"  # lon/lat objects mean nothing to pixel tracks
    gj.write_text(json.dumps({"type": "Feature", "properties": {"name": "p"},
                              "geometry": {"type": "Point", "coordinates": [0.001, 0.001]}}))
    assert "import them with --sensor cam1" in run_main(capsys, "objects", "import", s, gj, check=2).stderr
    con = connect(s)
    assert con.execute("SELECT name, kind, image_width_px FROM sensors").fetchall() == [("cam1", "image_only", 320)]
    assert json.loads(con.execute("SELECT model_json FROM sensors").fetchone()[0])["px_per_m"] == 100.0
    con.close()


def test_objects_drawn_in_a_calibrated_cameras_pixels_go_to_the_ground(tmp_path, capsys):
    """--sensor with a homography camera: the pixels go through H (here ground = (u / 10, -v / 10))."""
    s = tmp_path / "s"
    run_main(capsys, "init", s, "--origin", "49.8728,8.6512,150", check=0)
    h = tmp_path / "H.txt"
    h.write_text("0.1 0 0\n0 -0.1 0\n0 0 1\n")
    run_main(capsys, "sensor", "add", s, "cam", "--homography", h, "--size", "640x480", check=0)
    gj = tmp_path / "zones.geojson"
    gj.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"name": "box", "kind": "zone"},
         "geometry": {"type": "Polygon", "coordinates": [[[100, 200], [300, 200], [300, 400], [100, 400], [100, 200]]]}}]}))
    run_main(capsys, "objects", "import", s, gj, "--sensor", "cam", check=0)
    con = connect(s)
    wkt, lon_lat, props = con.execute("SELECT ST_AsText(geometry), ST_AsText(ST_Centroid(geometry_wgs84)), properties "
                                      "FROM objects").fetchone()
    con.close()
    assert wkt == "POLYGON ((10 -20, 30 -20, 30 -40, 10 -40, 10 -20))"
    lon, lat = (float(x) for x in lon_lat.removeprefix("POINT (").rstrip(")").split())
    assert lat < 49.8728 and lon > 8.6512  # 30 m south, 20 m east of the origin
    assert json.loads(props)["pixels_of"] == "cam"
    # a pixel above the horizon does not reach the ground
    h.write_text("1 0 0\n0 1 0\n0 0.01 1\n")
    run_main(capsys, "sensor", "add", s, "cam", "--homography", h, "--front-px", "0,0", check=0)
    gj.write_text(json.dumps({"type": "Feature", "properties": {"name": "sky"},
                              "geometry": {"type": "Point", "coordinates": [10, -150]}}))
    assert "does not reach the ground" in run_main(capsys, "objects", "import", s, gj, "--sensor", "cam", check=1).stderr

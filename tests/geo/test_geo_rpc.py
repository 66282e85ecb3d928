"""RPC00B: a model fitted to a satellite-like pinhole; forward/inverse, box, denominators, text."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iu_tracks.errors import InputError
from iu_tracks.geo import (
    FrameCamera,
    RpcModel,
    RpcSensor,
    Terrain,
    fit_rpc,
    lvcs_to_geodetic,
    read_rpc_txt,
    write_rpc_txt,
)
from iu_tracks.geo.rpc import rpc_terms

ORIGIN = (35.0, 139.0, 50.0)


@pytest.fixture(scope="module")
def satellite(look_at) -> tuple[FrameCamera, RpcModel]:  # noqa: ANN001
    """A pinhole 500 km up, 20 deg off nadir, and an RPC fitted to it over a 40 km x 40 km box."""
    centre = np.array([0.0, -500e3 * np.tan(np.radians(20.0)), 500e3])
    cam = FrameCamera.from_centre([[1e5, 0, 5000.0], [0, 1e5, 5000.0], [0, 0, 1.0]], look_at(centre, [0, 0, 0]), centre)
    rng = np.random.default_rng(0)
    lv = np.column_stack([rng.uniform(-20e3, 20e3, 4000), rng.uniform(-20e3, 20e3, 4000), rng.uniform(-200, 2000, 4000)])
    geo = lvcs_to_geodetic(*ORIGIN).apply(lv)
    model, res = fit_rpc(geo, cam.project(lv))
    assert res.max() < 1e-3  # a pinhole is close to rational in lat/lon/h over this box
    return cam, model


def test_terms_order_is_rpc00b() -> None:
    L, P, H = np.array([2.0]), np.array([3.0]), np.array([5.0])
    t = rpc_terms(L, P, H)[0]
    expected = [1, 2, 3, 5, 6, 10, 15, 4, 9, 25, 30, 8, 18, 50, 12, 27, 75, 20, 45, 125]
    np.testing.assert_array_equal(t, expected)


def test_forward_known_answer() -> None:
    # line = L + P (num terms 2 and 3), sample = 2 H over a denominator 1 + 0.5 L
    num_l = np.zeros(20)
    num_l[[1, 2]] = 1.0
    num_s = np.zeros(20)
    num_s[3] = 2.0
    den = np.zeros(20)
    den[0], den[1] = 1.0, 0.5
    os_ = dict(LINE_OFF=100.0, SAMP_OFF=200.0, LAT_OFF=10.0, LONG_OFF=20.0, HEIGHT_OFF=0.0,
               LINE_SCALE=50.0, SAMP_SCALE=60.0, LAT_SCALE=0.1, LONG_SCALE=0.2, HEIGHT_SCALE=500.0)
    m = RpcModel(os_, num_l, den, num_s, den)
    # lat 10.05 -> P 0.5, lon 20.1 -> L 0.5, h 250 -> H 0.5: den = 1.25
    uv = m.ground_to_image([[10.05, 20.1, 250.0]])
    np.testing.assert_allclose(uv, [[200.0 + 60.0 * 1.0 / 1.25, 100.0 + 50.0 * 1.0 / 1.25]], rtol=1e-14)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31))
def test_forward_inverse_round_trip(satellite: tuple[FrameCamera, RpcModel], seed: int) -> None:
    _, model = satellite
    rng = np.random.default_rng(seed)
    lv = np.column_stack([rng.uniform(-19e3, 19e3, 200), rng.uniform(-19e3, 19e3, 200), rng.uniform(0, 1500, 200)])
    geo = lvcs_to_geodetic(*ORIGIN).apply(lv)
    uv = model.ground_to_image(geo)
    back = model.image_to_ground(uv, geo[:, 2])
    assert np.isfinite(back).all()
    np.testing.assert_allclose(model.ground_to_image(back), uv, rtol=0, atol=1e-3)
    np.testing.assert_allclose(back[:, :2], geo[:, :2], rtol=0, atol=1e-8)  # ~1 mm


def test_rpc_agrees_with_its_camera(satellite: tuple[FrameCamera, RpcModel]) -> None:
    cam, model = satellite
    lv = np.array([[0.0, 0.0, 0.0], [10e3, -5e3, 300.0]])
    np.testing.assert_allclose(model.ground_to_image(lvcs_to_geodetic(*ORIGIN).apply(lv)), cam.project(lv), atol=1e-3)


def test_outside_box_is_nan(satellite: tuple[FrameCamera, RpcModel]) -> None:
    _, model = satellite
    g = lvcs_to_geodetic(*ORIGIN).apply([[0.0, 0.0, 0.0], [0.0, 0.0, 9000.0], [80e3, 0.0, 0.0]])
    uv, ok = model.ground_to_image(g), None
    ok = np.isfinite(uv).all(1)
    assert ok.tolist() == [True, False, False]
    assert np.isnan(model.image_to_ground([[-1e6, 5000.0]], 0.0)).all()


def test_denominator_near_zero_is_nan() -> None:
    num = np.zeros(20)
    num[0] = 1.0
    den = np.zeros(20)
    den[1] = 1.0  # den = L: zero on the meridian lon = LONG_OFF
    os_ = dict(LINE_OFF=0.0, SAMP_OFF=0.0, LAT_OFF=0.0, LONG_OFF=0.0, HEIGHT_OFF=0.0,
               LINE_SCALE=1.0, SAMP_SCALE=1.0, LAT_SCALE=1.0, LONG_SCALE=1.0, HEIGHT_SCALE=1.0)
    m = RpcModel(os_, num, den, num, den)
    out = m.ground_to_image([[0.0, 0.0, 0.0], [0.0, 1e-13, 0.0], [0.0, 0.5, 0.0]])
    assert np.isnan(out[:2]).all() and not np.isinf(out).any()
    np.testing.assert_allclose(out[2], [2.0, 2.0])


def test_text_round_trip_and_errors(satellite: tuple[FrameCamera, RpcModel], tmp_path) -> None:  # noqa: ANN001
    _, model = satellite
    p = tmp_path / "rpc.txt"
    write_rpc_txt(model, p)
    back = read_rpc_txt(p)
    np.testing.assert_array_equal(back.line_num, model.line_num)
    assert back.offsets_scales == model.offsets_scales
    text = p.read_text().replace("SAMP_DEN_COEFF_7:", "XSAMP_DEN_COEFF_7:")
    p.write_text(text)
    with pytest.raises(InputError, match="SAMP_DEN_COEFF_7"):
        read_rpc_txt(p)
    p.write_text("LINE_OFF: abc pixels\n")
    with pytest.raises(InputError, match=r"rpc.txt:1: LINE_OFF value 'abc'"):
        read_rpc_txt(p)


def test_rpc_sensor_plane_and_terrain(satellite: tuple[FrameCamera, RpcModel]) -> None:
    _, model = satellite
    rng = np.random.default_rng(9)
    truth = np.column_stack([rng.uniform(-5e3, 5e3, 300), rng.uniform(-5e3, 5e3, 300), np.full(300, 120.0)])
    plane = RpcSensor(model, ORIGIN, 120.0)
    uv = plane.ground_to_image(truth)
    np.testing.assert_allclose(plane.image_to_ground(uv), truth, atol=1e-3)

    x = np.linspace(-6e3, 6e3, 121)
    xx, yy = np.meshgrid(x, x)
    ter = Terrain(100.0 + 80.0 * np.sin(xx / 900.0) * np.cos(yy / 1300.0), -6e3, -6e3, 100.0, 100.0)
    on_ter = truth.copy()
    on_ter[:, 2] = ter.height_at(truth[:, :2])
    sensor = RpcSensor(model, ORIGIN, ter)
    got = sensor.image_to_ground(sensor.ground_to_image(on_ter))
    ok = np.isfinite(got).all(1)
    assert ok.mean() > 0.97  # a few lines of sight may graze a hill before the true point
    np.testing.assert_allclose(got[ok], on_ter[ok], atol=1e-3)


@pytest.mark.parametrize("half_m", [10.0, 1000.0])
@pytest.mark.parametrize("dem", [False, True])
def test_rpc_image_to_ground_over_its_whole_height_range(look_at, half_m: float, dem: bool) -> None:  # noqa: ANN001
    """An RPC fitted over +-10 m (a local fit, where the line of sight sampled at the box's edges
    gave NaN for every row) or +-1,000 m maps image points back onto a plane or a DEM spanning
    most of its height range, to the micrometre."""
    centre = np.array([0.0, -500e3 * np.tan(np.radians(20.0)), 500e3])
    cam = FrameCamera.from_centre([[1e5, 0, 5000.0], [0, 1e5, 5000.0], [0, 0, 1.0]], look_at(centre, [0, 0, 0]), centre)
    rng = np.random.default_rng(int(half_m))
    lv = np.column_stack([rng.uniform(-5e3, 5e3, 3000), rng.uniform(-5e3, 5e3, 3000), rng.uniform(-half_m, half_m, 3000)])
    model, res = fit_rpc(lvcs_to_geodetic(*ORIGIN).apply(lv), cam.project(lv))
    assert res.max() < 1e-4
    truth = np.column_stack([rng.uniform(-4e3, 4e3, 200), rng.uniform(-4e3, 4e3, 200), np.zeros(200)])
    if dem:
        x = np.linspace(-6e3, 6e3, 121)
        xx, yy = np.meshgrid(x, x)
        ground = Terrain(0.8 * half_m * np.sin(xx / 900.0) * np.cos(yy / 1300.0), -6e3, -6e3, 100.0, 100.0)
        truth[:, 2] = ground.height_at(truth[:, :2])
        assert np.ptp(truth[:, 2]) > half_m  # the points span most of the range
    else:
        ground = 0.6 * half_m
        truth[:, 2] = ground
    sensor = RpcSensor(model, ORIGIN, ground)
    got = sensor.image_to_ground(sensor.ground_to_image(truth))
    ok = np.isfinite(got).all(1)
    assert ok.mean() > (0.97 if dem else 0.999)  # a DEM's hill may hide a few points
    np.testing.assert_allclose(got[ok], truth[ok], atol=1e-4)

"""LVCS <-> ECEF <-> WGS84: known answers, round trips, and a cross-check against pyproj."""

from __future__ import annotations

import numpy as np
import pyproj
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iu_tracks.errors import InputError
from iu_tracks.geo import ecef_to_geodetic, geodetic_to_ecef, geodetic_to_lvcs, lvcs_to_ecef, lvcs_to_geodetic

WGS84_B = 6356752.314245179


def test_ecef_known_answers() -> None:
    out = geodetic_to_ecef().apply([[0.0, 0.0, 0.0], [0.0, 90.0, 0.0], [90.0, 0.0, 0.0], [-90.0, 0.0, 100.0]])
    np.testing.assert_allclose(
        out,
        [[6378137.0, 0.0, 0.0], [0.0, 6378137.0, 0.0], [0.0, 0.0, WGS84_B], [0.0, 0.0, -WGS84_B - 100.0]],
        rtol=0,
        atol=1e-6,
    )
    back = ecef_to_geodetic().apply([[6378137.0, 0.0, 0.0], [0.0, 0.0, 6356752.314245]])
    np.testing.assert_allclose(back, [[0.0, 0.0, 0.0], [90.0, 0.0, 0.0]], atol=1e-6)


def test_lvcs_origin_maps_to_origin() -> None:
    t = lvcs_to_geodetic(51.4779, -0.0015, 45.0)  # Greenwich
    np.testing.assert_allclose(t.apply([[0.0, 0.0, 0.0]]), [[51.4779, -0.0015, 45.0]], atol=1e-9)
    # 1 km east of the origin stays at the origin's latitude to first order, and rises (the
    # tangent plane leaves the ellipsoid): h = 45 + ~1000^2 / (2 R) = 45.078 m
    east = t.apply([[1000.0, 0.0, 0.0]])[0]
    assert east[1] > -0.0015 and abs(east[0] - 51.4779) < 1e-5
    assert east[2] == pytest.approx(45.0 + 1000.0**2 / (2 * 6.39e6), abs=2e-3)


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-90.0, 90.0),
    st.floats(-180.0, 180.0),
    st.floats(-500.0, 5000.0),
    st.integers(0, 2**32 - 1),
)
def test_lvcs_geodetic_round_trip(lat0: float, lon0: float, h0: float, seed: int) -> None:
    pts = np.random.default_rng(seed).uniform(-20000.0, 20000.0, size=(64, 3))
    fwd = lvcs_to_geodetic(lat0, lon0, h0)
    geo = fwd.apply(pts)
    back = fwd.inverse().apply(geo)
    np.testing.assert_allclose(back, pts, rtol=0, atol=1e-6)
    np.testing.assert_allclose(geodetic_to_lvcs(lat0, lon0, h0).apply(geo), pts, rtol=0, atol=1e-6)


@pytest.mark.parametrize("origin", [(45.0, 7.0, 300.0), (-33.9, 151.2, 10.0), (89.9, 45.0, 0.0), (0.0, 179.99, -50.0)])
def test_lvcs_matches_pyproj_topocentric(origin: tuple[float, float, float]) -> None:
    lat0, lon0, h0 = origin
    rng = np.random.default_rng(7)
    geo = np.column_stack(
        [lat0 + rng.uniform(-0.1, 0.1, 500).clip(-90 - lat0, 90 - lat0), lon0 + rng.uniform(-0.1, 0.1, 500), rng.uniform(-100, 2000, 500)]
    )
    pipe = pyproj.Transformer.from_pipeline(
        f"+proj=pipeline +step +proj=axisswap +order=2,1 +step +proj=unitconvert +xy_in=deg +xy_out=rad "
        f"+step +proj=cart +ellps=WGS84 +step +proj=topocentric +ellps=WGS84 +lat_0={lat0} +lon_0={lon0} +h_0={h0}"
    )
    e, n, u = pipe.transform(geo[:, 0], geo[:, 1], geo[:, 2])
    ours = geodetic_to_lvcs(lat0, lon0, h0).apply(geo)
    np.testing.assert_allclose(ours, np.column_stack([e, n, u]), rtol=0, atol=1e-6)


def test_ecef_to_geodetic_matches_pyproj() -> None:
    rng = np.random.default_rng(11)
    n = 20000
    ecef = rng.normal(size=(n, 3))
    # near the surface, where pyproj's own iteration is exact to well below 1e-9 deg
    ecef *= (6.37e6 + rng.uniform(-2e4, 2e4, n))[:, None] / np.linalg.norm(ecef, axis=1)[:, None]
    ours = ecef_to_geodetic().apply(ecef)
    tr = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
    lon, lat, h = tr.transform(ecef[:, 0], ecef[:, 1], ecef[:, 2])
    np.testing.assert_allclose(ours[:, 0], lat, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ours[:, 1], lon, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ours[:, 2], h, rtol=0, atol=1e-5)  # pyproj's own height error is ~4e-6 m


def test_ecef_to_geodetic_exact_against_closed_form_forward() -> None:
    rng = np.random.default_rng(12)
    n = 20000
    geo = np.column_stack(
        [np.degrees(np.arcsin(rng.uniform(-1, 1, n))), rng.uniform(-180, 180, n), rng.uniform(-1e4, 4e7, n)]
    )
    back = ecef_to_geodetic().apply(geodetic_to_ecef().apply(geo))
    np.testing.assert_allclose(back[:, :2], geo[:, :2], rtol=0, atol=1e-11)
    np.testing.assert_allclose(back[:, 2], geo[:, 2], rtol=1e-14, atol=1e-7)


def test_ecef_near_centre_is_nan_with_mask() -> None:
    pts = np.array([[1000.0, 2000.0, 3000.0], [6378137.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    out, ok = ecef_to_geodetic().apply_with_mask(pts)
    assert ok.tolist() == [False, True, False]
    assert np.isnan(out[~ok]).all() and not np.isinf(out).any()


def test_lvcs_ecef_consistent_with_lvcs_geodetic() -> None:
    pts = np.random.default_rng(2).uniform(-1000, 1000, (100, 3))
    via_ecef = lvcs_to_ecef(10.0, 20.0, 30.0).then(ecef_to_geodetic()).apply(pts)
    np.testing.assert_allclose(via_ecef, lvcs_to_geodetic(10.0, 20.0, 30.0).apply(pts), atol=1e-9)
    np.testing.assert_allclose(lvcs_to_ecef(10.0, 20.0, 30.0).inverse().apply(lvcs_to_ecef(10, 20, 30).apply(pts)), pts, atol=1e-7)


@pytest.mark.parametrize("lat", [90.0001, -91.0, float("nan"), 1e9])
def test_origin_latitude_validated(lat: float) -> None:
    with pytest.raises(InputError, match="latitude"):
        lvcs_to_geodetic(lat, 0.0, 0.0)
    with pytest.raises(InputError, match="latitude"):
        geodetic_to_lvcs(lat, 0.0, 0.0)


def test_point_latitude_validated_and_nan_rows_pass() -> None:
    t = geodetic_to_lvcs(0.0, 0.0, 0.0)
    with pytest.raises(InputError, match=r"row 1 has latitude 95\.0"):
        t.apply([[0.0, 0.0, 0.0], [95.0, 0.0, 0.0]])
    out, ok = t.apply_with_mask([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    assert ok.tolist() == [True, False] and np.isnan(out[1]).all()


def test_utm_known_answers_and_round_trip() -> None:
    from iu_tracks.geo import geodetic_to_utm, utm_zone

    # on a central meridian easting is the false easting; at the equator northing is 0 (north)
    # or the 10,000 km false northing (south); at 45 N it is k0 times the meridian arc
    # (4,984,944.378 m on WGS84) = 4,982,950.40 m.
    out = geodetic_to_utm(31).apply([[0.0, 3.0, 12.0], [45.0, 3.0, 0.0]])
    np.testing.assert_allclose(out[0], [500000.0, 0.0, 12.0], atol=1e-6)
    np.testing.assert_allclose(out[1], [500000.0, 4982950.40, 0.0], atol=0.01)
    south = geodetic_to_utm(1, south=True).apply([[-1e-9, -177.0, 0.0]])
    np.testing.assert_allclose(south[0, :2], [500000.0, 10_000_000.0], atol=1e-3)
    rng = np.random.default_rng(3)
    geo = np.column_stack([rng.uniform(40, 50, 500), rng.uniform(6, 12, 500), rng.uniform(0, 3000, 500)])
    t = geodetic_to_utm(32)
    np.testing.assert_allclose(t.inverse().apply(t.apply(geo)), geo, atol=1e-9)
    assert utm_zone(60.0, 5.0) == (32, False)  # the Norway exception
    assert utm_zone(78.0, 10.0) == (33, False)  # Svalbard
    assert utm_zone(-33.9, 151.2) == (56, True)
    with pytest.raises(InputError, match="zone"):
        geodetic_to_utm(61)

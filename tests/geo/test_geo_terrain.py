"""Terrain: bilinear heights, exact first ray hits (against brute force), misses and no-data."""

from __future__ import annotations

import numpy as np
import pytest

from iu_tracks.errors import InputError
from iu_tracks.geo import Terrain


def _rough_terrain(nodata: bool = False) -> Terrain:
    rng = np.random.default_rng(5)
    h = rng.uniform(0.0, 8.0, (30, 40))
    if nodata:
        h[10:13, 20:23] = np.nan
    return Terrain(h, x0_m=-100.0, y0_m=-50.0, dx_m=5.0, dy_m=4.0)


def _brute_first_hit(ter: Terrain, o: np.ndarray, d: np.ndarray, t_max: float, n: int = 100_001) -> float:
    t = np.linspace(0.0, t_max, n)
    p = o + d * t[:, None]
    f = p[:, 2] - ter.height_at(p[:, :2])
    below = np.flatnonzero(f <= 0)
    return float(t[below[0]]) if below.size else float("nan")


def test_height_at_known_values() -> None:
    ter = Terrain([[0.0, 1.0], [2.0, 5.0]], 0.0, 0.0, 1.0, 1.0)
    out = ter.height_at([[0.0, 0.0], [1.0, 0.0], [0.5, 0.5], [0.25, 0.75], [2.0, 0.0]])
    # centre: mean of the corners; (0.25, 0.75): 0*.75*.25 + 1*.25*.25 + 2*.75*.75 + 5*.25*.75
    np.testing.assert_allclose(out[:4], [0.0, 1.0, 2.0, 0.0625 + 1.125 + 0.9375])
    assert np.isnan(out[4])


def test_negative_spacing_is_flipped_consistently() -> None:
    h = np.array([[0.0, 1.0], [2.0, 5.0]])
    a = Terrain(h, 0.0, 1.0, 1.0, -1.0)  # rows run south, as in most rasters
    b = Terrain(h[::-1], 0.0, 0.0, 1.0, 1.0)
    pts = np.random.default_rng(0).uniform(0, 1, (20, 2))
    np.testing.assert_allclose(a.height_at(pts), b.height_at(pts))


def test_rays_hit_the_bilinear_surface_exactly_and_first() -> None:
    ter = _rough_terrain()
    rng = np.random.default_rng(6)
    n = 400
    o = np.column_stack([rng.uniform(-150, 150, n), rng.uniform(-80, 120, n), rng.uniform(15, 60, n)])
    target = np.column_stack([rng.uniform(-100, 95, n), rng.uniform(-50, 66, n), np.zeros(n)])
    d = target - o
    hit = ter.intersect(o, d)
    ok = np.isfinite(hit).all(1)
    assert ok.mean() > 0.9
    np.testing.assert_allclose(ter.height_at(hit[ok, :2]), hit[ok, 2], atol=1e-9)
    # points are on their rays
    t = (hit[ok, 2] - o[ok, 2]) / d[ok, 2]
    np.testing.assert_allclose(o[ok] + d[ok] * t[:, None], hit[ok], atol=1e-9)
    # and first: a dense march along the ray finds no earlier crossing
    for k in np.flatnonzero(ok)[:20]:
        tb = _brute_first_hit(ter, o[k], d[k], 1.0)
        tk = (hit[k, 2] - o[k, 2]) / d[k, 2]
        assert tk <= tb + 1e-5 and tb - tk < 2e-5


def test_grazing_ray_finds_the_ridge_not_the_far_side() -> None:
    h = np.zeros((3, 5))
    h[:, 2] = 10.0  # a ridge along x = 2
    ter = Terrain(h, 0.0, 0.0, 1.0, 1.0)
    hit = ter.intersect([[0.0, 1.0, 9.0]], [[1.0, 0.0, 0.0]])
    # height along y=1 rises 10 m per metre from x=1 to 2: reaches z=9 at x=1.9
    np.testing.assert_allclose(hit, [[1.9, 1.0, 9.0]], atol=1e-12)


def test_misses_below_start_and_nodata_are_nan() -> None:
    ter = _rough_terrain(nodata=True)
    o = np.array(
        [
            [0.0, 0.0, 100.0],  # pointing up: misses
            [0.0, 0.0, -10.0],  # starts below the surface
            [-500.0, 0.0, 20.0],  # passes beside the DEM
            [2.5 - 100 + 105.0, 40.0 - 50.0 + 4.0, 50.0],  # straight down into the no-data hole
            [-50.0, 0.0, 100.0],  # straight down onto valid ground
        ]
    )
    d = np.array([[0.1, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    hit = ter.intersect(o, d)
    assert np.isnan(hit[:4]).all()
    assert np.isfinite(hit[4]).all() and not np.isinf(hit).any()
    np.testing.assert_allclose(hit[4, 2], ter.height_at([[-50.0, 0.0]])[0], atol=1e-12)


def test_bad_terrain_raises() -> None:
    with pytest.raises(InputError, match="2-D"):
        Terrain(np.zeros(5), 0, 0, 1, 1)
    with pytest.raises(InputError, match="spacing"):
        Terrain(np.zeros((3, 3)), 0, 0, 0.0, 1)
    with pytest.raises(InputError, match="inf"):
        Terrain(np.full((3, 3), np.inf), 0, 0, 1, 1)


def test_dict_round_trip_keeps_nodata() -> None:
    ter = _rough_terrain(nodata=True)
    back = Terrain.from_dict(ter.to_dict())
    np.testing.assert_array_equal(back.heights_m, ter.heights_m)
    assert (back.x0_m, back.dy_m) == (ter.x0_m, ter.dy_m)

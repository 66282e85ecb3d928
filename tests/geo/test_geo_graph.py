"""TransformGraph: path finding, composition through several kinds, caching, errors."""

from __future__ import annotations

import numpy as np
import pytest

from iu_tracks.errors import GeometryError
from iu_tracks.geo import (
    TransformGraph,
    crop_pyramid_to_image,
    geodetic_to_utm,
    homography,
    lvcs_to_geodetic,
    matrix4,
)

H = np.array([[0.02, 0.0, -5.0], [0.0, 0.025, -4.0], [0.0005, 0.0, 1.0]])


def _graph() -> TransformGraph:
    to_3d = np.eye(4)
    lift = matrix4(to_3d, source="ground3d", target="lvcs")
    return TransformGraph(
        [
            crop_pyramid_to_image((100.0, 40.0), level=1, source="crop", target="image"),
            homography(H, source="image", target="ground"),
            lift,
            lvcs_to_geodetic(46.0, 7.0, 500.0),
            geodetic_to_utm(32),
        ]
    )


def test_path_composes_and_inverts() -> None:
    g = _graph()
    t = g.path("crop", "ground")
    pts = np.array([[10.0, 20.0], [200.0, 100.0]])
    direct = homography(H).apply(crop_pyramid_to_image((100.0, 40.0), level=1).apply(pts))
    np.testing.assert_allclose(t.apply(pts), direct, rtol=1e-12)
    back = g.path("ground", "crop")
    np.testing.assert_allclose(back.apply(direct), pts, atol=1e-9)
    lv_to_utm = g.path("lvcs", "utm32N")
    geo = lvcs_to_geodetic(46.0, 7.0, 500.0).apply([[0.0, 0.0, 0.0]])
    np.testing.assert_allclose(lv_to_utm.apply([[0.0, 0.0, 0.0]]), geodetic_to_utm(32).apply(geo), atol=1e-6)
    assert (lv_to_utm.source, lv_to_utm.target) == ("lvcs", "utm32N")


def test_second_call_is_cached_without_search() -> None:
    g = _graph()
    first = g.path("lvcs", "utm32N")
    n = g.searches
    for _ in range(100):
        assert g.path("lvcs", "utm32N") is first
    assert g.searches == n
    g.add(homography(np.eye(3), source="image", target="other"))
    assert g.path("lvcs", "utm32N") is not first and g.searches == n + 1


def test_unknown_and_disconnected_systems() -> None:
    g = _graph()
    with pytest.raises(GeometryError, match="unknown coordinate system 'nowhere'"):
        g.path("crop", "nowhere")
    g.add(homography(np.eye(3), source="a", target="b"))
    with pytest.raises(GeometryError, match="no path"):
        g.path("a", "crop")
    with pytest.raises(GeometryError, match="2-d out"):
        g.add(matrix4(np.eye(4), source="ground", target="x"))
        g.path("image", "x")

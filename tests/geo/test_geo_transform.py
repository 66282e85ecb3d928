"""Transform basics: homographies, affine/4x4 matrices, composition, masks, input hygiene."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from iu_tracks.errors import GeometryError, InputError
from iu_tracks.geo import (
    Transform,
    affine,
    crop_pyramid_to_image,
    homography,
    matrix4,
    scale_offset_2d,
    swap_xy,
)

# A homography of a camera 10 m above the ground, tilted 30 deg below the horizon (K[r1 r2 t]^-1).
_K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])


def _camera_ground_homography() -> np.ndarray:
    tilt = np.radians(90.0 + 30.0)  # camera z axis 30 deg below horizontal, looking north
    # world (east, north, up) -> camera (right, down, forward)
    r_look = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    c, s = np.cos(tilt - np.pi / 2), np.sin(tilt - np.pi / 2)
    r_tilt = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    r = r_tilt @ r_look
    centre = np.array([0.0, 0.0, 10.0])
    t = -r @ centre
    m = _K @ np.column_stack([r[:, 0], r[:, 1], t])  # ground (x, y, 1) -> pixel
    return np.linalg.inv(m)


def test_homography_known_answer_scale_offset() -> None:
    h = homography([[0.02, 0.0, 7.5], [0.0, 0.03, 6.8], [0.0, 0.0, 1.0]])
    out = h.apply(np.array([[0.0, 0.0], [100.0, 200.0]]))
    np.testing.assert_allclose(out, [[7.5, 6.8], [9.5, 12.8]], rtol=0, atol=1e-12)
    assert (h.source, h.target) == ("image", "ground")


def test_homography_projective_known_answer() -> None:
    hm = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.001, 0.0, 1.0]])
    out = homography(hm).apply([[1000.0, 500.0]])
    np.testing.assert_allclose(out, [[500.0, 250.0]], rtol=1e-15)


def test_apply_never_mutates_and_returns_new_array() -> None:
    h = homography(_camera_ground_homography())
    pts = np.array([[320.0, 400.0], [10.0, 470.0]])
    before = pts.copy()
    out = h.apply(pts)
    assert out is not pts and not np.shares_memory(out, pts)
    np.testing.assert_array_equal(pts, before)
    pts.flags.writeable = False  # read-only inputs are fine too
    h.apply(pts)


def test_horizon_rows_are_nan_with_mask() -> None:
    h = homography(_camera_ground_homography())
    # 30 deg tilt, f=800: the horizon is the row v = 240 - 800 tan(30 deg) = -221.9
    v_horizon = 240.0 - 800.0 * np.tan(np.radians(30.0))
    pts = np.array([[320.0, 479.0], [320.0, v_horizon], [320.0, v_horizon - 50.0], [np.nan, 3.0]])
    out, ok = h.apply_with_mask(pts)
    assert ok.tolist() == [True, False, False, False]
    assert np.isnan(out[~ok]).all() and np.isfinite(out[ok]).all()
    assert not np.isinf(out).any()
    # the valid row is on the ground in front of the camera (north of it)
    assert out[0, 1] > 0


def test_front_px_flips_sign_convention() -> None:
    hm = _camera_ground_homography()
    default = homography(hm).apply([[320.0, 400.0]])
    flipped = homography(-hm, front_px=(320.0, 400.0)).apply([[320.0, 400.0]])
    np.testing.assert_allclose(flipped, default, rtol=1e-12)
    assert np.isnan(homography(-hm).apply([[320.0, 400.0]])).all()


@pytest.mark.parametrize(
    "bad",
    [np.zeros((3, 3)), [[1, 2, 3], [2, 4, 6], [0, 0, 1]], [[1, 0, 0], [0, np.nan, 0], [0, 0, 1]],
     [[1, 0, 0], [0, np.inf, 0], [0, 0, 1]], np.eye(4)],
)
def test_bad_homography_raises(bad: object) -> None:
    with pytest.raises(GeometryError):
        homography(bad)


def test_bad_points_raise_input_error() -> None:
    h = homography(np.eye(3))
    with pytest.raises(InputError, match="shape"):
        h.apply(np.zeros((4, 3)))
    with pytest.raises(InputError, match="row 1"):
        h.apply([[0.0, 0.0], [np.inf, 1.0]])
    with pytest.raises(InputError):
        h.apply([["a", "b"]])


_H_STRATEGY = arrays(np.float64, (3, 3), elements=st.floats(-2.0, 2.0, allow_nan=False))


@settings(max_examples=60, deadline=None)
@given(_H_STRATEGY, arrays(np.float64, (20, 2), elements=st.floats(-1e3, 1e3)))
def test_homography_round_trip(hm: np.ndarray, pts: np.ndarray) -> None:
    hm = hm + np.eye(3) * 3.0  # keep the draws comfortably invertible
    if np.linalg.cond(hm) > 1e6:
        return
    h = homography(hm)
    fwd, ok = h.apply_with_mask(pts)
    back, ok_back = h.inverse().apply_with_mask(fwd)
    assert (ok_back == ok).all() or not ok.any()
    scale = np.abs(pts[ok]).max(initial=1.0) + 1.0
    np.testing.assert_allclose(back[ok], pts[ok], rtol=0, atol=1e-9 * scale * np.linalg.cond(hm))


def test_composition_orders_agree_and_fuse() -> None:
    h = homography(_camera_ground_homography(), source="image", target="ground")
    to_image = crop_pyramid_to_image((100.0, 50.0), level=1, source="crop", target="image")
    a_then_b = to_image.then(h)
    b_at_a = h @ to_image
    pts = np.array([[10.0, 180.0], [0.0, 200.0], [60.5, 210.25]])
    direct = h.apply(to_image.apply(pts))
    np.testing.assert_allclose(a_then_b.apply(pts), direct, rtol=1e-12)
    np.testing.assert_allclose(b_at_a.apply(pts), direct, rtol=1e-12)
    assert (a_then_b.source, a_then_b.target) == ("crop", "ground")
    assert a_then_b.matrix.shape == (3, 3)  # affine then projective fused into one matrix
    np.testing.assert_allclose(a_then_b.inverse().apply(direct), pts, atol=1e-9)


def test_composition_checks_names_and_dims() -> None:
    h = homography(np.eye(3))
    with pytest.raises(GeometryError, match="'ground' is not 'crop'"):
        h.then(crop_pyramid_to_image(source="crop", target="image"))
    m = matrix4(np.eye(4), source="ground", target="obj")
    with pytest.raises(GeometryError, match="2-d out"):
        h.then(m)


def test_crop_pyramid_known_answer() -> None:
    t = crop_pyramid_to_image((10.0, 20.0), level=2)
    # level-2 pixel centre 0 of the crop starting at (10, 20) -> full-res centre (10.5*4-0.5, 20.5*4-0.5)
    np.testing.assert_allclose(t.apply([[0.0, 0.0], [1.0, 1.0]]), [[41.5, 81.5], [45.5, 85.5]])
    with pytest.raises(InputError):
        crop_pyramid_to_image(level=-1)


def test_swap_and_scale() -> None:
    np.testing.assert_array_equal(swap_xy(source="rc", target="xy").apply([[1.0, 2.0]]), [[2.0, 1.0]])
    np.testing.assert_allclose(scale_offset_2d((2.0, 3.0), (1.0, 1.0), source="a", target="b").apply([[1.0, 1.0]]), [[3.0, 4.0]])


def test_matrix4_rigid_round_trip() -> None:
    ang = 0.3
    m = np.eye(4)
    m[:3, :3] = [[np.cos(ang), -np.sin(ang), 0.0], [np.sin(ang), np.cos(ang), 0.0], [0.0, 0.0, 1.0]]
    m[:3, 3] = [10.0, -5.0, 2.0]
    t = matrix4(m, source="object", target="lvcs")
    pts = np.random.default_rng(3).normal(size=(50, 3)) * 100
    out = t.apply(pts)
    np.testing.assert_allclose(out, pts @ m[:3, :3].T + m[:3, 3], atol=1e-12)
    np.testing.assert_allclose(t.inverse().apply(out), pts, atol=1e-10)
    assert isinstance(t, Transform) and t.inverse().source == "lvcs"


def test_affine_singular_raises() -> None:
    with pytest.raises(GeometryError, match="singular"):
        affine([[1.0, 2.0], [2.0, 4.0]], [0.0, 0.0], source="a", target="b")


def test_transforms_are_frozen() -> None:
    h = homography(np.eye(3))
    with pytest.raises(AttributeError):
        h.source = "x"  # type: ignore[misc]
    with pytest.raises(ValueError):
        h.matrix[0, 0] = 5.0

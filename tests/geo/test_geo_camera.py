"""Frame cameras: hand-computed projections, OpenCV cross-checks, round trips, bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iu_tracks.errors import GeometryError, InputError
from iu_tracks.geo import FrameCamera, Terrain, camera_to_ground

K = np.array([[1000.0, 0.0, 320.0], [0.0, 1000.0, 240.0], [0.0, 0.0, 1.0]])


def test_hand_computed_projection() -> None:
    cam = FrameCamera(K, np.eye(3), np.zeros(3), None)
    np.testing.assert_allclose(cam.project([[1.0, 2.0, 10.0]]), [[420.0, 440.0]], atol=1e-12)
    # k1 = 0.1: r2 = 0.05, radial = 1.005 -> x_d = 0.1005, y_d = 0.201
    cam_d = FrameCamera(K, np.eye(3), np.zeros(3), [0.1, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(cam_d.project([[1.0, 2.0, 10.0]]), [[420.5, 441.0]], atol=1e-12)
    # p1 = 0.01: x_d = 0.1 + 2 p1 x y = 0.1004, y_d = 0.2 + p1 (r2 + 2 y^2) = 0.20130
    cam_t = FrameCamera(K, np.eye(3), np.zeros(3), [0.0, 0.0, 0.01, 0.0, 0.0])
    np.testing.assert_allclose(cam_t.project([[1.0, 2.0, 10.0]]), [[420.4, 441.3]], atol=1e-12)


def test_projection_matches_cv2(oblique_camera: FrameCamera) -> None:
    cam = oblique_camera
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-20, 20, 500), rng.uniform(-20, 30, 500), rng.uniform(0, 5, 500)])
    ours = cam.project(pts)
    ref, _ = cv2.projectPoints(pts, cam.rvec, cam.t, cam.K, cam.dist)
    ok = np.isfinite(ours).all(1)
    assert ok.mean() > 0.95
    np.testing.assert_allclose(ours[ok], ref.reshape(-1, 2)[ok], atol=1e-9)


def test_undistortion_matches_cv2(oblique_camera: FrameCamera) -> None:
    cam = oblique_camera
    uv = np.random.default_rng(1).uniform([0, 0], [1280, 720], (2000, 2))
    ours = cam.undistort_pixels(uv)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist, None, None, None, crit).reshape(-1, 2)
    np.testing.assert_allclose(ours, ref, atol=1e-10)


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.4, 0.1), st.floats(-0.05, 0.1), st.floats(-0.002, 0.002), st.floats(-0.002, 0.002), st.integers(0, 2**31))
def test_project_back_project_round_trip(k1: float, k2: float, p1: float, p2: float, seed: int) -> None:
    centre = np.array([3.0, -40.0, 15.0])
    z = -centre / np.linalg.norm(centre)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    r = np.vstack([x, np.cross(z, x), z])
    cam = FrameCamera.from_centre(K, r, centre, [k1, k2, p1, p2, 0.0])
    uv = np.random.default_rng(seed).uniform([0, 0], [640, 480], (100, 2))
    ground, ok = camera_to_ground(cam, 0.0).apply_with_mask(uv)
    back = cam.project(ground[ok])
    assert ok.mean() > 0.5  # the upper image rows may see the sky
    np.testing.assert_allclose(back, uv[ok], rtol=0, atol=1e-6)
    np.testing.assert_allclose(ground[ok, 2], 0.0)


def test_sky_pixels_and_behind_points_are_nan(oblique_camera: FrameCamera) -> None:
    cam = oblique_camera
    out, ok = camera_to_ground(cam).apply_with_mask([[640.0, 700.0], [640.0, 0.0]])
    # the camera is tilted ~18 deg down with a ~20 deg half field: the top row sees the sky
    assert ok.tolist() == [True, False]
    assert np.isnan(out[1]).all() and not np.isinf(out).any()
    behind = cam.project([cam.centre_m - 10 * cam.R[2]])  # 10 m behind the camera
    assert np.isnan(behind).all()


def test_ray_parallel_to_ground_is_nan() -> None:
    cam = FrameCamera.from_centre(K, np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]), [0.0, 0.0, 10.0])
    out = cam.back_project_to_plane([[320.0, 240.0], [320.0, 300.0]], 0.0)  # principal ray is level
    assert np.isnan(out[0]).all() and np.isfinite(out[1]).all()
    np.testing.assert_allclose(out[1], [0.0, 10.0 * 1000.0 / 60.0, 0.0], rtol=1e-12)


def test_beyond_distortion_fold_is_nan() -> None:
    cam = FrameCamera(K, np.eye(3), np.zeros(3), [-0.5, 0.0, 0.0, 0.0, 0.0])
    # x_d = x (1 - 0.5 x^2) folds at x = sqrt(2/3): beyond it projection is not one-to-one
    out = cam.project([[0.5, 0.0, 1.0], [1.0, 0.0, 1.0]])
    assert np.isfinite(out[0]).all() and np.isnan(out[1]).all()


@pytest.mark.parametrize(
    "R",
    [np.diag([1.0, 1.0, 1.001]), np.diag([1.0, 1.0, -1.0]), np.full((3, 3), np.nan), np.eye(2)],
)
def test_bad_rotation_raises(R: np.ndarray) -> None:
    with pytest.raises(GeometryError, match="rotation|orthonormal|determinant|3x3"):
        FrameCamera(K, R, np.zeros(3), None)


def test_bad_intrinsics_raise() -> None:
    with pytest.raises(GeometryError, match="fx, fy"):
        FrameCamera(np.diag([-1.0, 1.0, 1.0]), np.eye(3), np.zeros(3), None)
    with pytest.raises(InputError, match="distortion"):
        FrameCamera(K, np.eye(3), np.zeros(3), [0.1, 0.2, 0.3])


def test_back_project_onto_terrain_hits_surface(oblique_camera: FrameCamera) -> None:
    x = np.linspace(-60, 60, 61)
    xx, yy = np.meshgrid(x, x)
    ter = Terrain(3 * np.sin(xx / 9) * np.cos(yy / 7) + 0.02 * yy, -60, -60, 2.0, 2.0)
    uv = np.random.default_rng(4).uniform([0, 200], [1280, 720], (3000, 2))
    hit, ok = camera_to_ground(oblique_camera, ter).apply_with_mask(uv)
    assert ok.mean() > 0.5
    np.testing.assert_allclose(ter.height_at(hit[ok, :2]), hit[ok, 2], atol=1e-9)
    np.testing.assert_allclose(oblique_camera.project(hit[ok]), uv[ok], atol=1e-6)

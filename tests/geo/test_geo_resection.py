"""Resection: frame cameras from noisy control points, homographies with and without RANSAC."""

from __future__ import annotations

import numpy as np
import pytest

from iu_tracks.errors import GeometryError, InputError
from iu_tracks.geo import FrameCamera, fit_frame_camera, fit_homography

SIGMA_PX = 0.5


def _controls(cam: FrameCamera, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(-25, 25, n), rng.uniform(-20, 30, n), rng.uniform(0, 8, n)])
    clean = cam.project(xyz)
    assert np.isfinite(clean).all()
    return xyz, clean, clean + rng.normal(0, SIGMA_PX, clean.shape)


def _angle_deg(r1: np.ndarray, r2: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(r1.T @ r2) - 1) / 2, -1, 1))))


@pytest.mark.parametrize("known_k", [True, False])
def test_resection_recovers_pose_within_noise(oblique_camera: FrameCamera, known_k: bool) -> None:
    cam = oblique_camera
    xyz, clean, noisy = _controls(cam, 40, seed=1)
    fit = fit_frame_camera(xyz, noisy, cam.K if known_k else None, cam.dist)
    assert fit.residual_px.shape == (40,)
    # residuals of a least-squares fit are a little below the noise (dof used by the fit)
    assert 0.6 * SIGMA_PX < fit.rms_px < 1.3 * SIGMA_PX * np.sqrt(2)
    # the fitted camera predicts the noise-free pixels far better than the noise level
    assert np.sqrt(np.mean(np.sum((fit.camera.project(xyz) - clean) ** 2, 1))) < SIGMA_PX
    assert np.linalg.norm(fit.camera.centre_m - cam.centre_m) < (0.3 if known_k else 1.5)
    assert _angle_deg(fit.camera.R, cam.R) < (0.1 if known_k else 0.5)
    if not known_k:
        assert abs(fit.camera.K[0, 0] - cam.K[0, 0]) / cam.K[0, 0] < 0.03


def test_resection_exact_without_noise(oblique_camera: FrameCamera) -> None:
    xyz, clean, _ = _controls(oblique_camera, 8, seed=2)
    fit = fit_frame_camera(xyz, clean, oblique_camera.K, oblique_camera.dist)
    assert fit.residual_px.max() < 1e-6
    np.testing.assert_allclose(fit.camera.centre_m, oblique_camera.centre_m, atol=1e-5)


def test_resection_input_errors(oblique_camera: FrameCamera) -> None:
    xyz, clean, _ = _controls(oblique_camera, 8, seed=3)
    with pytest.raises(InputError, match="at least 6"):
        fit_frame_camera(xyz[:5], clean[:5], oblique_camera.K)
    with pytest.raises(InputError, match="pair up"):
        fit_frame_camera(xyz, clean[:7], oblique_camera.K)
    flat = xyz.copy()
    flat[:, 2] = 0.0
    with pytest.raises(GeometryError, match="degenerate"):
        fit_frame_camera(flat, oblique_camera.project(flat))


def test_homography_fit_and_ransac() -> None:
    h_true = np.array([[0.03, 0.001, -8.0], [0.0008, 0.027, -8.7], [0.001, 2.5e-5, 1.0]])
    rng = np.random.default_rng(4)
    uv = rng.uniform(0, 700, (200, 2))
    w = uv @ h_true[2, :2] + h_true[2, 2]
    ground = (uv @ h_true[:2, :2].T + h_true[:2, 2]) / w[:, None]
    fit = fit_homography(uv, ground)
    assert fit.residual_m.max() < 1e-8
    np.testing.assert_allclose(fit.transform.apply(uv), ground, atol=1e-8)
    noisy = ground + rng.normal(0, 0.02, ground.shape)
    noisy[:20] += rng.uniform(3, 6, (20, 2))  # 10 % gross outliers
    plain = fit_homography(uv, noisy)
    robust = fit_homography(uv, noisy, ransac_threshold_m=0.1)
    assert not robust.inliers[:20].any() and robust.inliers[20:].mean() > 0.95
    err_plain = np.linalg.norm(plain.transform.apply(uv) - ground, axis=1).mean()
    err_robust = np.linalg.norm(robust.transform.apply(uv) - ground, axis=1).mean()
    assert err_robust < 0.01 and err_robust < 0.2 * err_plain
    with pytest.raises(InputError, match="at least 4"):
        fit_homography(uv[:3], ground[:3])

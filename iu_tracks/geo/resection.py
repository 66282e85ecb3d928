"""Fitting sensor models to conjugate points: frame-camera resection and homographies (OpenCV)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from iu_tracks.errors import GeometryError, InputError
from iu_tracks.geo._arrays import as_points
from iu_tracks.geo.camera import FrameCamera, check_distortion
from iu_tracks.geo.transform import Projective, homography


@dataclass(frozen=True, eq=False)
class CameraFit:
    """A resected camera with the reprojection residual of every control point (pixels)."""

    camera: FrameCamera
    residual_px: np.ndarray

    @property
    def rms_px(self) -> float:
        return float(np.sqrt(np.mean(self.residual_px**2)))


@dataclass(frozen=True, eq=False)
class HomographyFit:
    """A fitted image -> ground homography, its per-pair ground residual (metres) and inliers."""

    transform: Projective
    residual_m: np.ndarray
    inliers: np.ndarray


def _pairs(a: object, da: int, b: object, db: int, what: str, minimum: int) -> tuple[np.ndarray, np.ndarray]:
    pa = as_points(a, da, f"{what} ({da}-d points)")
    pb = as_points(b, db, f"{what} ({db}-d points)")
    if pa.shape[0] != pb.shape[0]:
        raise InputError(f"{what}: {pa.shape[0]} points against {pb.shape[0]}; they must pair up")
    if not (np.isfinite(pa).all() and np.isfinite(pb).all()):
        raise InputError(f"{what}: control points must be finite (no NaN rows)")
    if pa.shape[0] < minimum:
        raise InputError(f"{what}: needs at least {minimum} point pairs, got {pa.shape[0]}")
    return pa, pb


def _dlt(xyz: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Normalised DLT 3x4 projection matrix from >= 6 non-coplanar points."""
    cx, cu = xyz.mean(0), uv.mean(0)
    sx = np.sqrt(3) / np.sqrt(((xyz - cx) ** 2).sum(1)).mean()
    su = np.sqrt(2) / np.sqrt(((uv - cu) ** 2).sum(1)).mean()
    tx = np.diag([sx, sx, sx, 1.0])
    tx[:3, 3] = -sx * cx
    tu = np.diag([su, su, 1.0])
    tu[:2, 2] = -su * cu
    xh = np.c_[xyz, np.ones(len(xyz))] @ tx.T
    uh = np.c_[uv, np.ones(len(uv))] @ tu.T
    n = len(xyz)
    a = np.zeros((2 * n, 12))
    a[0::2, 0:4] = xh
    a[0::2, 8:12] = -uh[:, 0:1] * xh
    a[1::2, 4:8] = xh
    a[1::2, 8:12] = -uh[:, 1:2] * xh
    _, s, vt = np.linalg.svd(a)
    if s[-2] <= 1e-9 * s[0]:
        raise GeometryError("camera resection: control points are degenerate (coplanar or collinear); give K or spread them in 3-D")
    p = vt[-1].reshape(3, 4)
    return np.linalg.inv(tu) @ p @ tx


def fit_frame_camera(
    xyz_m: object,
    uv_px: object,
    K: object | None = None,
    dist: object | None = None,
    image_size: tuple[int, int] | None = None,
) -> CameraFit:
    """Resect a frame camera from >= 6 control points (N, 3) LVCS and their (N, 2) pixels.

    With K: cv2.solvePnP (SQPnP) then cv2.solvePnPRefineLM. Without K: normalised DLT, then
    fx, fy, cx, cy, rotation and translation refined together by scipy least_squares (skew 0).
    `dist` is held fixed (default none). Returns the camera and per-point residuals in pixels.
    """
    import cv2

    xyz, uv = _pairs(xyz_m, 3, uv_px, 2, "camera resection", 6)
    xyz, uv = np.array(xyz), np.array(uv)  # private writeable copies for OpenCV
    d = np.array(check_distortion(dist))  # OpenCV wants writeable buffers
    if K is not None:
        k = np.array(K, dtype=np.float64)
        ok, rvec, tvec = cv2.solvePnP(xyz, uv, k, d, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            raise GeometryError("camera resection: cv2.solvePnP found no pose for these control points")
        rvec, tvec = cv2.solvePnPRefineLM(xyz, uv, k, d, rvec, tvec)
        cam = FrameCamera.from_rvec(k, rvec.ravel(), tvec.ravel(), d, image_size)
    else:
        from scipy.optimize import least_squares
        from scipy.spatial.transform import Rotation

        p = _dlt(xyz, uv)
        k0, r0, c_h = cv2.decomposeProjectionMatrix(p)[:3]
        k0 = k0 / k0[2, 2]
        # make the focal lengths positive (flip signs between K and R)
        flip = np.diag(np.sign(np.diag(k0)))
        k0, r0 = k0 @ flip, flip @ r0
        if np.linalg.det(r0) < 0:
            r0 = -r0
        centre = (c_h[:3] / c_h[3]).ravel()
        t0 = -r0 @ centre
        x0 = np.r_[k0[0, 0], k0[1, 1], k0[0, 2], k0[1, 2], Rotation.from_matrix(r0).as_rotvec(), t0]

        def resid(x: np.ndarray) -> np.ndarray:
            kk = np.array([[x[0], 0, x[2]], [0, x[1], x[3]], [0, 0, 1.0]])
            proj, _ = cv2.projectPoints(xyz, x[4:7], x[7:10], kk, d)
            return (proj.reshape(-1, 2) - uv).ravel()

        sol = least_squares(resid, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
        x = sol.x
        if x[0] <= 0 or x[1] <= 0:
            raise GeometryError(f"camera resection: refinement gave non-positive focal lengths {x[0]}, {x[1]}")
        kk = np.array([[x[0], 0, x[2]], [0, x[1], x[3]], [0, 0, 1.0]])
        cam = FrameCamera.from_rvec(kk, x[4:7], x[7:10], d, image_size)
    proj = cam.project(xyz)
    if not np.isfinite(proj).all():
        raise GeometryError("camera resection: some control points are behind the fitted camera")
    return CameraFit(cam, np.linalg.norm(proj - uv, axis=1))


def fit_homography(image_px: object, ground_m: object, *, ransac_threshold_m: float | None = None) -> HomographyFit:
    """Image -> ground homography from >= 4 pixel/ground pairs (cv2.findHomography).

    Plain least squares by default; with `ransac_threshold_m` (the inlier distance on the
    ground, metres) RANSAC first rejects outliers. Residuals are ground distances in metres.
    """
    import cv2

    uv, xy = _pairs(image_px, 2, ground_m, 2, "homography fit", 4)
    uv, xy = np.array(uv), np.array(xy)  # private writeable copies for OpenCV
    if ransac_threshold_m is None:
        h, mask = cv2.findHomography(uv, xy, 0)
    else:
        if not ransac_threshold_m > 0:
            raise InputError(f"homography fit: ransac_threshold_m must be > 0, got {ransac_threshold_m!r}")
        h, mask = cv2.findHomography(uv, xy, cv2.RANSAC, float(ransac_threshold_m), maxIters=5000, confidence=0.9999)
    if h is None:
        raise GeometryError("homography fit: cv2.findHomography found no homography (degenerate points?)")
    if ransac_threshold_m is None or mask is None:
        inliers = np.ones(len(uv), dtype=bool)  # plain least squares keeps every pair
    else:
        inliers = mask.ravel().astype(bool)
    h = _refine_homography(h, uv[inliers], xy[inliers])
    front = uv[np.flatnonzero(inliers)[0]] if inliers.any() else uv[0]
    t = homography(h, front_px=front)
    res = np.linalg.norm(t.apply(uv) - xy, axis=1)
    return HomographyFit(t, res, inliers)


def _refine_homography(h: np.ndarray, uv: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Levenberg-Marquardt on the ground distances of the inliers (OpenCV's own result is only
    single-precision-accurate); the scale is pinned by a unit-norm penalty."""
    from scipy.optimize import least_squares

    h0 = (h / np.linalg.norm(h)).ravel()

    def resid(v: np.ndarray) -> np.ndarray:
        m = v.reshape(3, 3)
        w = uv @ m[2, :2] + m[2, 2]
        pred = (uv @ m[:2, :2].T + m[:2, 2]) / w[:, None]
        return np.r_[(pred - xy).ravel(), np.linalg.norm(v) - 1.0]

    if len(uv) < 5:
        return h
    sol = least_squares(resid, h0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200)
    return sol.x.reshape(3, 3) if np.isfinite(sol.x).all() and sol.cost <= 0.5 * np.sum(resid(h0) ** 2) else h

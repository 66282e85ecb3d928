"""Frame (pinhole) cameras: K, R, t and OpenCV distortion; projection and back-projection.

Conventions (OpenCV's): a world point X (LVCS metres) is at x_cam = R X + t in the camera frame
(x right, y down, z forward along the optical axis); the camera centre is C = -R^T t. Normalised
coordinates (x, y) = x_cam[:2] / x_cam[2] are distorted by the Brown-Conrady model with
dist = (k1, k2, p1, p2, k3):
    r2 = x^2 + y^2,  radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
    x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2),  y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
and pixels are u = fx x_d + cx, v = fy y_d + cy (pixel centres at integers, no skew).

NaN rows (mask False): `project` on points at or behind the camera plane (z_cam <= 0) or beyond
the distortion's fold (where the model stops being one-to-one, det of its Jacobian <= 0);
`undistort` where Newton's iteration does not converge or lands beyond the fold; back-projection
where the ray is parallel to the ground plane, meets it behind the camera, or misses the terrain.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from iu_tracks.errors import GeometryError, InputError
from iu_tracks.geo._arrays import as_points, chunked, frozen_array
from iu_tracks.geo.terrain import Terrain
from iu_tracks.geo.transform import Transform

ORTHONORMAL_TOL = 1e-9  # max |R R^T - I| entry accepted as a rotation
_NEWTON_ITERS = 20
_NEWTON_TOL = 1e-15  # normalised-coordinate residual (~1e-12 px at f = 1000)
_PARALLEL_TOL = 1e-12  # |ray z| / |ray| below which a ray counts as parallel to the ground plane


def check_rotation(R: object, what: str = "rotation R") -> np.ndarray:
    """A read-only 3x3 rotation; GeometryError if not orthonormal with det +1."""
    try:
        r = np.array(R, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{what}: expected a 3x3 matrix of numbers: {exc}") from None
    if r.shape != (3, 3) or not np.isfinite(r).all():
        raise GeometryError(f"{what}: expected a finite 3x3 matrix, got {r.tolist()}")
    err = float(np.abs(r @ r.T - np.eye(3)).max())
    if err > ORTHONORMAL_TOL:
        raise GeometryError(f"{what} is not orthonormal: max |R R^T - I| = {err:.3g} > {ORTHONORMAL_TOL}: {r.tolist()}")
    det = float(np.linalg.det(r))
    if det < 0:
        raise GeometryError(f"{what} has determinant {det:.6f}: a reflection, not a rotation")
    r.flags.writeable = False
    return r


def check_intrinsics(K: object) -> np.ndarray:
    """A read-only 3x3 K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0."""
    k = frozen_array(K, (3, 3), "camera matrix K")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise GeometryError(f"camera matrix K: fx, fy must be > 0, got {k[0, 0]}, {k[1, 1]}")
    if k[0, 1] != 0 or k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
        raise GeometryError(f"camera matrix K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew), got {k.tolist()}")
    return k


def check_distortion(dist: object) -> np.ndarray:
    """Read-only (5,) (k1, k2, p1, p2, k3); 0, 4 or 5 values accepted (missing ones are 0)."""
    d = np.zeros(5)
    if dist is not None:
        v = np.asarray(dist, dtype=np.float64).reshape(-1)
        if v.size not in (0, 4, 5):
            raise InputError(f"distortion: expected 4 or 5 values (k1, k2, p1, p2[, k3]), got {v.size}: {v.tolist()}")
        if not np.isfinite(v).all():
            raise InputError(f"distortion: every coefficient must be finite, got {v.tolist()}")
        d[: v.size] = v
    d.flags.writeable = False
    return d


def distort_normalised(x: np.ndarray, y: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x_d, y_d, det J) for undistorted normalised coordinates; det J <= 0 beyond the fold."""
    k1, k2, p1, p2, k3 = dist
    xx = x * x
    yy = y * y
    xy = x * y
    r2 = xx + yy
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx)
    yd = y * radial + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy
    dr = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))  # d radial / d r2, times 2
    jxx = radial + xx * dr + 2.0 * p1 * y + 6.0 * p2 * x
    jxy = xy * dr + 2.0 * p1 * x + 2.0 * p2 * y
    jyx = xy * dr + 2.0 * p1 * x + 2.0 * p2 * y
    jyy = radial + yy * dr + 6.0 * p1 * y + 2.0 * p2 * x
    return xd, yd, jxx * jyy - jxy * jyx


def undistort_normalised(xd: np.ndarray, yd: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Invert `distort_normalised` by Newton's method; NaN where it fails or lands past the fold."""
    if not dist.any():
        return xd.copy(), yd.copy()
    k1, k2, p1, p2, k3 = dist
    x = xd.copy()
    y = yd.copy()
    for _ in range(_NEWTON_ITERS):
        xx = x * x
        yy = y * y
        xy = x * y
        r2 = xx + yy
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        fx = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx) - xd
        fy = y * radial + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy - yd
        dr = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))
        jxx = radial + xx * dr + 2.0 * p1 * y + 6.0 * p2 * x
        jxy = xy * dr + 2.0 * p1 * x + 2.0 * p2 * y
        jyy = radial + yy * dr + 6.0 * p1 * y + 2.0 * p2 * x
        det = jxx * jyy - jxy * jxy
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = (jyy * fx - jxy * fy) / det
            dy = (jxx * fy - jxy * fx) / det
        x -= dx
        y -= dy
        if np.nanmax(np.abs(dx) + np.abs(dy), initial=0.0) < _NEWTON_TOL:
            break
    rx, ry, det = distort_normalised(x, y, dist)
    res = np.abs(rx - xd) + np.abs(ry - yd)
    bad = ~(res <= 1e-12 * (1.0 + np.abs(xd) + np.abs(yd))) | ~(det > 0)
    x[bad] = np.nan
    y[bad] = np.nan
    return x, y


@dataclass(frozen=True, eq=False)
class FrameCamera:
    """A pinhole camera with OpenCV distortion; x_cam = R X_lvcs + t (see module doc)."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int] | None = None  # (width, height) px, informational

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", check_intrinsics(self.K))
        object.__setattr__(self, "R", check_rotation(self.R))
        object.__setattr__(self, "t", frozen_array(self.t, (3,), "camera translation t"))
        object.__setattr__(self, "dist", check_distortion(self.dist))
        if self.image_size is not None:
            w, h = (int(v) for v in self.image_size)
            if w <= 0 or h <= 0:
                raise InputError(f"camera image_size must be positive (width, height), got {self.image_size!r}")
            object.__setattr__(self, "image_size", (w, h))

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def from_rvec(cls, K: object, rvec: object, tvec: object, dist: object = None, image_size: tuple[int, int] | None = None) -> FrameCamera:
        """From an OpenCV Rodrigues vector (world -> camera) and translation."""
        from scipy.spatial.transform import Rotation

        rv = frozen_array(rvec, (3,), "camera rvec")
        return cls(K, Rotation.from_rotvec(np.array(rv)).as_matrix(), tvec, dist, image_size)  # scipy needs writeable

    @classmethod
    def from_centre(cls, K: object, R: object, centre_m: object, dist: object = None, image_size: tuple[int, int] | None = None) -> FrameCamera:
        """From a rotation (world -> camera) and the camera centre in the LVCS."""
        r = check_rotation(R)
        c = frozen_array(centre_m, (3,), "camera centre")
        return cls(K, r, -r @ c, dist, image_size)

    @property
    def centre_m(self) -> np.ndarray:
        """Camera centre C = -R^T t in the LVCS (metres)."""
        return -self.R.T @ self.t

    @property
    def rvec(self) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(np.array(self.R)).as_rotvec()  # scipy needs a writeable copy

    def with_pose(self, R: object, t: object) -> FrameCamera:
        return FrameCamera(self.K, R, t, self.dist, self.image_size)

    # --- projection -------------------------------------------------------------------------
    def project(self, xyz_m: object) -> np.ndarray:
        """(N, 3) LVCS points -> (N, 2) pixels; NaN behind the camera or beyond the fold."""
        p = as_points(xyz_m, 3, "camera project input")
        rt = np.ascontiguousarray(self.R.T)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        dist = self.dist
        t = self.t

        def block(q: np.ndarray, o: np.ndarray) -> None:
            c = q @ rt
            c += t
            z = c[:, 2]
            front = z > 0
            with np.errstate(divide="ignore", invalid="ignore"):
                x = c[:, 0] / z
                y = c[:, 1] / z
            xd, yd, det = distort_normalised(x, y, dist)
            o[:, 0] = fx * xd + cx
            o[:, 1] = fy * yd + cy
            o[~(front & (det > 0))] = np.nan

        return chunked(block, p, 2)

    def undistort_pixels(self, uv_px: object) -> np.ndarray:
        """(N, 2) distorted pixels -> (N, 2) normalised undistorted (x, y) = x_cam[:2] / z_cam."""
        p = as_points(uv_px, 2, "camera undistort input")
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]

        def block(q: np.ndarray, o: np.ndarray) -> None:
            o[:, 0], o[:, 1] = undistort_normalised((q[:, 0] - cx) / fx, (q[:, 1] - cy) / fy, self.dist)

        return chunked(block, p, 2)

    def rays(self, uv_px: object) -> tuple[np.ndarray, np.ndarray]:
        """(centre (3,), directions (N, 3)) in the LVCS for pixels; directions have z_cam = 1."""
        xy = self.undistort_pixels(uv_px)
        d = np.empty((xy.shape[0], 3))
        d[:, :2] = xy
        d[:, 2] = 1.0
        return self.centre_m, d @ self.R  # R^T d, row-wise

    def back_project_to_plane(self, uv_px: object, z_m: float = 0.0) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) LVCS points on the plane z = z_m; NaN where the ray misses it."""
        p = as_points(uv_px, 2, "camera back-projection input")
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        r = self.R
        c = self.centre_m
        dist = self.dist
        zp = float(z_m)

        def block(q: np.ndarray, o: np.ndarray) -> None:
            x, y = undistort_normalised((q[:, 0] - cx) / fx, (q[:, 1] - cy) / fy, dist)
            # world direction = R^T (x, y, 1): rows of R are the camera axes in the world
            dx = r[0, 0] * x + r[1, 0] * y + r[2, 0]
            dy = r[0, 1] * x + r[1, 1] * y + r[2, 1]
            dz = r[0, 2] * x + r[1, 2] * y + r[2, 2]
            norm = np.sqrt(x * x + y * y + 1.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                lam = (zp - c[2]) / dz
                o[:, 0] = c[0] + lam * dx
                o[:, 1] = c[1] + lam * dy
            bad = ~(lam > 0) | ~(np.abs(dz) > _PARALLEL_TOL * norm)
            o[:, 2] = zp
            o[bad] = np.nan

        return chunked(block, p, 3)

    def back_project_to_terrain(self, uv_px: object, terrain: Terrain) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) first LVCS hit on the terrain; NaN where the ray misses it."""
        c, d = self.rays(uv_px)
        ok = np.isfinite(d).all(axis=1)
        out = np.full((d.shape[0], 3), np.nan)
        if ok.any():
            out[ok] = terrain.intersect(c[None, :], d[ok])
        return out

    # --- serialisation ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "frame_camera",
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "image_size": list(self.image_size) if self.image_size else None,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FrameCamera:
        """From `to_dict` output or a camera.json document (see docs/geo.md)."""
        return camera_from_json_dict(d, "camera dict")


def camera_from_json_dict(d: dict[str, Any], where: str) -> FrameCamera:
    """Build a FrameCamera from the camera.json vocabulary: K or fx/fy/cx/cy, dist, R or rvec,
    t or centre_m, image_size."""
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected a JSON object, got {type(d).__name__}")
    try:
        if "K" in d:
            K = d["K"]
        elif all(k in d for k in ("fx", "fy", "cx", "cy")):
            K = [[d["fx"], 0.0, d["cx"]], [0.0, d["fy"], d["cy"]], [0.0, 0.0, 1.0]]
        else:
            raise InputError(f"{where}: needs 'K' (3x3) or all of 'fx', 'fy', 'cx', 'cy'")
        if "R" in d and "rvec" in d:
            raise InputError(f"{where}: give 'R' or 'rvec', not both")
        if "R" in d:
            R = d["R"]
        elif "rvec" in d:
            from scipy.spatial.transform import Rotation

            R = Rotation.from_rotvec(np.array(frozen_array(d["rvec"], (3,), f"{where} rvec"))).as_matrix()
        else:
            raise InputError(f"{where}: needs 'R' (3x3, world -> camera) or 'rvec' (Rodrigues)")
        size = d.get("image_size")
        if "t" in d and "centre_m" in d:
            raise InputError(f"{where}: give 't' or 'centre_m', not both")
        if "t" in d:
            return FrameCamera(K, R, d["t"], d.get("dist"), tuple(size) if size else None)
        if "centre_m" in d:
            return FrameCamera.from_centre(K, R, d["centre_m"], d.get("dist"), tuple(size) if size else None)
        raise InputError(f"{where}: needs 't' (world -> camera translation) or 'centre_m' (camera centre, LVCS m)")
    except (InputError, GeometryError) as exc:
        raise type(exc)(f"{where}: {exc}" if not str(exc).startswith(where) else str(exc)) from None


# --- transforms ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, repr=False)
class CameraToGround(Transform):
    """(N, 2) pixels -> (N, 3) LVCS points on the plane z = `ground` or on a Terrain."""

    camera: FrameCamera
    ground: float | Terrain = 0.0
    source: str = "image"
    target: str = "lvcs"

    dim_in = 2  # type: ignore[assignment]
    dim_out = 3  # type: ignore[assignment]

    def _apply(self, points: np.ndarray) -> np.ndarray:
        if isinstance(self.ground, Terrain):
            return self.camera.back_project_to_terrain(points, self.ground)
        return self.camera.back_project_to_plane(points, float(self.ground))

    def inverse(self) -> Transform:
        return GroundToCamera(self.camera, self.ground, self.target, self.source)

    def to_dict(self) -> dict[str, Any]:
        g = self.ground.to_dict() if isinstance(self.ground, Terrain) else float(self.ground)
        return {"kind": "camera_to_ground", "camera": self.camera.to_dict(), "ground": g, "source": self.source, "target": self.target}


@dataclass(frozen=True, eq=False, repr=False)
class GroundToCamera(Transform):
    """(N, 3) LVCS points -> (N, 2) pixels (the ground model only matters for the inverse)."""

    camera: FrameCamera
    ground: float | Terrain = 0.0
    source: str = "lvcs"
    target: str = "image"

    dim_in = 3  # type: ignore[assignment]
    dim_out = 2  # type: ignore[assignment]

    def _apply(self, points: np.ndarray) -> np.ndarray:
        return self.camera.project(points)

    def inverse(self) -> Transform:
        return CameraToGround(self.camera, self.ground, self.target, self.source)

    def to_dict(self) -> dict[str, Any]:
        g = self.ground.to_dict() if isinstance(self.ground, Terrain) else float(self.ground)
        return {"kind": "ground_to_camera", "camera": self.camera.to_dict(), "ground": g, "source": self.source, "target": self.target}


def camera_to_ground(camera: FrameCamera, ground: float | Terrain = 0.0, *, source: str = "image", target: str = "lvcs") -> CameraToGround:
    """Transform (N, 2) pixels -> (N, 3) LVCS by back-projecting onto z = ground or a Terrain."""
    return CameraToGround(camera, ground, source, target)



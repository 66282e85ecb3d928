"""Moving sensors: a time series of camera poses, interpolated, and a camera model over it.

A pose at time t_ns (UTC int64 nanoseconds) is the camera centre C (LVCS metres) and the rotation
R (world -> camera, as in `FrameCamera`). Between samples the centre is interpolated linearly and
the attitude by quaternion slerp; outside [first, last] sample time there is no pose and rows are
NaN (mask False) -- poses are never extrapolated.

Poses given as geodetic position + yaw/pitch/roll use the aerospace convention: the body frame is
forward-right-down, yaw is the heading clockwise from north, pitch is nose-up, roll is right-wing-
down (intrinsic Z-Y-X), relative to the local north-east-down frame at the vehicle's own
position. The camera looks along the body's forward axis with image right = body right and image
down = body down, unless a `mount` rotation (camera -> body) says otherwise; pitch = -90 deg is a
nadir view with north up in the image.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from iu_tracks.errors import GeometryError, InputError
from iu_tracks.geo._arrays import as_points, frozen_array
from iu_tracks.geo.camera import _PARALLEL_TOL, check_rotation, distort_normalised, undistort_normalised
from iu_tracks.geo.geodesy import enu_rotation, geodetic_to_lvcs
from iu_tracks.geo.terrain import Terrain

# columns of the camera axes (x right, y down, z forward) in the body frame (forward, right, down)
BODY_FROM_CAMERA = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _as_t_ns(t_ns: object, n: int | None, what: str) -> np.ndarray:
    t = np.asarray(t_ns)
    if t.dtype.kind not in "iu":
        raise InputError(f"{what}: times must be integer nanoseconds (int64), got dtype {t.dtype}")
    t = t.astype(np.int64, copy=False).reshape(-1)
    if n is not None and t.shape[0] != n:
        raise InputError(f"{what}: {t.shape[0]} times for {n} points")
    return t


@dataclass(frozen=True, eq=False)
class PoseSeries:
    """Camera poses at sorted, unique times: t_ns (M,), centres_m (M, 3), quats_xyzw (M, 4)
    (world -> camera rotations, scipy order x, y, z, w)."""

    t_ns: np.ndarray
    centres_m: np.ndarray
    quats_xyzw: np.ndarray

    def __post_init__(self) -> None:
        t = _as_t_ns(self.t_ns, None, "pose series")
        m = t.shape[0]
        if m < 1:
            raise InputError("pose series: needs at least one pose")
        if m > 1 and not (np.diff(t) > 0).all():
            k = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise InputError(f"pose series: times must strictly increase; pose {k + 1} has t_ns={t[k + 1]} after {t[k]}")
        c = frozen_array(self.centres_m, (m, 3), "pose centres_m")
        q = np.array(self.quats_xyzw, dtype=np.float64, copy=True)
        if q.shape != (m, 4) or not np.isfinite(q).all():
            raise InputError(f"pose quaternions: expected finite ({m}, 4), got shape {q.shape}")
        norms = np.linalg.norm(q, axis=1)
        if (np.abs(norms - 1.0) > 1e-6).any():
            k = int(np.flatnonzero(np.abs(norms - 1.0) > 1e-6)[0])
            raise GeometryError(f"pose {k}: quaternion {q[k].tolist()} has norm {norms[k]:.9f}, not a rotation (expected 1)")
        q /= norms[:, None]
        t = t.copy()
        t.flags.writeable = False
        q.flags.writeable = False
        object.__setattr__(self, "t_ns", t)
        object.__setattr__(self, "centres_m", c)
        object.__setattr__(self, "quats_xyzw", q)

    @classmethod
    def from_matrices(cls, t_ns: object, centres_m: object, R: object) -> PoseSeries:
        """From (M, 3, 3) world -> camera rotation matrices (each checked orthonormal)."""
        from scipy.spatial.transform import Rotation

        r = np.asarray(R, dtype=np.float64)
        if r.ndim != 3 or r.shape[1:] != (3, 3):
            raise InputError(f"pose rotations: expected (M, 3, 3), got shape {r.shape}")
        if not np.isfinite(r).all():
            raise GeometryError("pose rotations: every entry must be finite")
        err = np.abs(np.einsum("nij,nkj->nik", r, r) - np.eye(3)).max(axis=(1, 2))
        bad = (err > 1e-9) | (np.linalg.det(r) < 0)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            check_rotation(r[k], f"pose {k} rotation")  # raises with the details
        return cls(t_ns, centres_m, Rotation.from_matrix(r).as_quat())

    @classmethod
    def from_geodetic_ypr(
        cls,
        t_ns: object,
        geodetic: object,
        ypr_deg: object,
        lvcs_origin: tuple[float, float, float],
        mount: object | None = None,
    ) -> PoseSeries:
        """From (M, 3) WGS84 (lat_deg, lon_deg, h_m) positions and (M, 3) yaw/pitch/roll degrees
        (module doc); `mount` is an optional camera -> body rotation (default `BODY_FROM_CAMERA`)."""
        from scipy.spatial.transform import Rotation

        geo = as_points(geodetic, 3, "pose geodetic positions")
        ypr = as_points(ypr_deg, 3, "pose yaw/pitch/roll")
        if ypr.shape[0] != geo.shape[0] or not np.isfinite(geo).all() or not np.isfinite(ypr).all():
            raise InputError("pose geodetic/ypr: need matching finite (M, 3) arrays")
        lvcs = geodetic_to_lvcs(*lvcs_origin).apply(geo)
        body = BODY_FROM_CAMERA if mount is None else check_rotation(mount, "camera mount")
        ned_from_body = Rotation.from_euler("ZYX", ypr, degrees=True).as_matrix()
        r0t = enu_rotation(lvcs_origin[0], lvcs_origin[1]).T
        # local ENU at each vehicle, expressed in the site's LVCS: R_enu0^T R_enu(lat_i, lon_i)
        lat = np.radians(geo[:, 0])
        lon = np.radians(geo[:, 1])
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        z = np.zeros_like(sl)
        enu_i = np.stack([np.stack([-so, -sl * co, cl * co], 1), np.stack([co, -sl * so, cl * so], 1), np.stack([z, cl, sl], 1)], 1)
        world_from_cam = np.einsum("ij,njk,kl,nlm,mp->nip", r0t, enu_i, ENU_FROM_NED, ned_from_body, body)
        return cls(t_ns, lvcs, Rotation.from_matrix(np.transpose(world_from_cam, (0, 2, 1))).as_quat())

    def interpolate(self, t_ns: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(centres (N, 3), R (N, 3, 3) world -> camera, ok (N,)) at times t_ns; NaN outside the span."""
        from scipy.spatial.transform import Rotation, Slerp

        t = _as_t_ns(t_ns, None, "pose interpolate")
        n = t.shape[0]
        ok = (t >= self.t_ns[0]) & (t <= self.t_ns[-1])
        centres = np.full((n, 3), np.nan)
        rots = np.full((n, 3, 3), np.nan)
        if not ok.any():
            return centres, rots, ok
        tq = t[ok]
        if self.t_ns.shape[0] == 1:
            centres[ok] = self.centres_m[0]
            rots[ok] = Rotation.from_quat(np.array(self.quats_xyzw[0])).as_matrix()
            return centres, rots, ok
        # Relative times keep nanosecond resolution (absolute epoch ns do not fit a float64).
        rel = (self.t_ns - self.t_ns[0]).astype(np.float64)
        relq = (tq - self.t_ns[0]).astype(np.float64)
        k = np.clip(np.searchsorted(self.t_ns, tq, side="right") - 1, 0, self.t_ns.shape[0] - 2)
        frac = (relq - rel[k]) / (rel[k + 1] - rel[k])
        c = self.centres_m
        centres[ok] = c[k] + (c[k + 1] - c[k]) * frac[:, None]
        rots[ok] = Slerp(rel, Rotation.from_quat(np.array(self.quats_xyzw)))(relq).as_matrix()
        return centres, rots, ok

    def to_dict(self) -> dict[str, Any]:
        return {"t_ns": [int(v) for v in self.t_ns], "centres_m": self.centres_m.tolist(), "quats_xyzw": self.quats_xyzw.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PoseSeries:
        try:
            return cls(np.asarray(d["t_ns"], dtype=np.int64), d["centres_m"], d["quats_xyzw"])
        except KeyError as exc:
            raise InputError(f"pose series dict: missing key {exc}") from None


def _group_poses(poses: PoseSeries, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-row centre, rotation, ok: poses are interpolated once per distinct time, then gathered."""
    uniq, inv = np.unique(t_ns, return_inverse=True)
    c, r, ok = poses.interpolate(uniq)
    return c[inv], r[inv], ok[inv]


def moving_back_project(
    K: np.ndarray, dist: np.ndarray, poses: PoseSeries, uv: np.ndarray, t_ns: np.ndarray, ground: float | Terrain
) -> np.ndarray:
    """(N, 2) pixels seen at t_ns -> (N, 3) LVCS ground points, each through its own pose."""
    centres, rots, ok = _group_poses(poses, t_ns)
    x, y = undistort_normalised((uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], dist)
    dcam = np.stack([x, y, np.ones_like(x)], axis=1)
    d = np.einsum("nji,nj->ni", rots, dcam)  # R^T d per row
    out = np.full((uv.shape[0], 3), np.nan)
    good = ok & np.isfinite(d).all(axis=1)
    if isinstance(ground, Terrain):
        if good.any():
            out[good] = ground.intersect(centres[good], d[good])
        return out
    z = float(ground)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (z - centres[:, 2]) / d[:, 2]
    good &= (lam > 0) & (np.abs(d[:, 2]) > _PARALLEL_TOL * np.linalg.norm(d, axis=1))
    out[good] = centres[good] + d[good] * lam[good, None]
    out[good, 2] = z
    return out


def moving_project(K: np.ndarray, dist: np.ndarray, poses: PoseSeries, xyz: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    """(N, 3) LVCS points at t_ns -> (N, 2) pixels through the pose of each row's own time."""
    centres, rots, ok = _group_poses(poses, t_ns)
    cam = np.einsum("nij,nj->ni", rots, xyz - centres)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = cam[:, 0] / cam[:, 2]
        y = cam[:, 1] / cam[:, 2]
    xd, yd, det = distort_normalised(x, y, dist)
    out = np.column_stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]])
    out[~(ok & (cam[:, 2] > 0) & (det > 0))] = np.nan
    return out


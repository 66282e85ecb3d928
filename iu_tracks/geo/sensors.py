"""The common sensor-model interface and its implementations.

Every sensor model maps image pixels to LVCS ground points and back:
    image_to_ground(uv_px (N, 2), t_ns=None) -> (N, 3) LVCS x east, y north, z up (metres)
    ground_to_image(xyz_m (N, 3), t_ns=None) -> (N, 2) pixels
with NaN rows (mask False) for points it cannot map, `*_with_mask` variants returning the mask,
and `to_dict()` / `iu_tracks.geo.io.model_from_dict` for the store's `model_json` column.
`t_ns` (UTC int64 nanoseconds, one per row) is required by moving sensors and ignored otherwise.

The ground is a plane z = ground_z_m of the LVCS or a `Terrain`.
"""

from __future__ import annotations

import abc
import logging
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from iu_tracks.errors import GeometryError, InputError
from iu_tracks.geo._arrays import as_points, finite_rows
from iu_tracks.geo.camera import FrameCamera, check_distortion, check_intrinsics
from iu_tracks.geo.geodesy import check_origin, geodetic_to_lvcs, lvcs_to_geodetic
from iu_tracks.geo.poses import PoseSeries, _as_t_ns, moving_back_project, moving_project
from iu_tracks.geo.rpc import RpcModel
from iu_tracks.geo.terrain import Terrain
from iu_tracks.geo.transform import W_RELATIVE_TOL, Projective, homography

Ground = float | Terrain


def _ground_dict(ground: Ground, embed_terrain: bool) -> dict[str, Any]:
    if isinstance(ground, Terrain):
        return {"terrain": ground.to_dict() if embed_terrain else "external"}
    return {"plane_z_m": float(ground)}


def ground_from_dict(d: dict[str, Any] | None, terrain: Terrain | None) -> Ground:
    """The ground of a serialised model: a plane, an embedded terrain, or the `terrain` passed in."""
    if d is None:
        return terrain if terrain is not None else 0.0
    if "plane_z_m" in d:
        if terrain is not None:
            return terrain
        return float(d["plane_z_m"])
    if "terrain" in d:
        if isinstance(d["terrain"], dict):
            return Terrain.from_dict(d["terrain"])
        if terrain is None:
            raise InputError("sensor model: its ground is an external terrain; pass terrain=Terrain(...)")
        return terrain
    raise InputError(f"sensor model ground: expected 'plane_z_m' or 'terrain', got keys {sorted(d)}")


def _check_ground(ground: object) -> Ground:
    if isinstance(ground, Terrain):
        return ground
    try:
        z = float(ground)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"ground: expected a plane height in metres or a Terrain, got {ground!r}") from None
    if not np.isfinite(z):
        raise InputError(f"ground plane height {ground!r} is not finite")
    return z


class SensorModel(abc.ABC):
    """Pixels <-> LVCS ground points (see module doc)."""

    kind: ClassVar[str]
    needs_time: ClassVar[bool] = False

    @abc.abstractmethod
    def _to_ground(self, uv: np.ndarray, t: np.ndarray | None) -> np.ndarray: ...

    @abc.abstractmethod
    def _to_image(self, xyz: np.ndarray, t: np.ndarray | None) -> np.ndarray: ...

    @abc.abstractmethod
    def to_dict(self, *, embed_terrain: bool = False) -> dict[str, Any]:
        """JSON-able {kind, parameters}; a terrain is written as 'external' unless embedded."""

    def _times(self, t_ns: object, n: int) -> np.ndarray | None:
        if t_ns is None:
            if self.needs_time:
                raise InputError(f"{self.kind}: t_ns (one UTC int64 ns time per row) is required for a moving sensor")
            return None
        return _as_t_ns(t_ns, n, f"{self.kind} t_ns")

    def image_to_ground(self, uv_px: object, t_ns: object = None) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) LVCS metres on the model's ground; NaN rows where it can't."""
        uv = as_points(uv_px, 2, f"{self.kind} image_to_ground input")
        return self._to_ground(uv, self._times(t_ns, uv.shape[0]))

    def ground_to_image(self, xyz_m: object, t_ns: object = None) -> np.ndarray:
        """(N, 3) LVCS metres -> (N, 2) pixels; NaN rows where it can't."""
        xyz = as_points(xyz_m, 3, f"{self.kind} ground_to_image input")
        return self._to_image(xyz, self._times(t_ns, xyz.shape[0]))

    def image_to_ground_with_mask(self, uv_px: object, t_ns: object = None) -> tuple[np.ndarray, np.ndarray]:
        out = self.image_to_ground(uv_px, t_ns)
        return out, finite_rows(out)

    def ground_to_image_with_mask(self, xyz_m: object, t_ns: object = None) -> tuple[np.ndarray, np.ndarray]:
        out = self.ground_to_image(xyz_m, t_ns)
        return out, finite_rows(out)


@dataclass(frozen=True, eq=False)
class HomographySensor(SensorModel):
    """A 3x3 image -> ground-plane homography; the plane is z = ground_z_m.

    ground_to_image uses x, y only: a homography knows nothing off its plane, so z is not used.
    """

    transform: Projective
    ground_z_m: float = 0.0
    kind: ClassVar[str] = "homography"

    @classmethod
    def from_matrix(cls, H: object, ground_z_m: float = 0.0, front_px: object | None = None,
                    image_size: tuple[int, int] | None = None) -> HomographySensor:
        """`front_px`: a pixel that sees the ground (its side of the horizon is valid). Else
        `image_size` (W, H px): the sign is normalised so the whole image is on the valid side
        (w > 0); a homography is defined up to scale, so -H is the same map. When the horizon
        crosses the image, the bottom centre's side is taken (an upright camera sees the ground
        below its horizon) with a warning naming the corners: give `front_px` to choose."""
        if front_px is None and image_size is not None:
            front_px = image_front_px(H, image_size)
        return cls(homography(H, front_px=front_px), float(_check_ground(ground_z_m)))

    def _to_ground(self, uv: np.ndarray, t: np.ndarray | None) -> np.ndarray:
        xy = self.transform._apply(uv)
        out = np.empty((uv.shape[0], 3))
        out[:, :2] = xy
        out[:, 2] = np.where(np.isnan(xy[:, 0]), np.nan, self.ground_z_m)
        return out

    def _to_image(self, xyz: np.ndarray, t: np.ndarray | None) -> np.ndarray:
        return self.transform.inverse()._apply(np.ascontiguousarray(xyz[:, :2]))

    def to_dict(self, *, embed_terrain: bool = False) -> dict[str, Any]:
        return {"kind": self.kind, "H": self.transform.matrix.tolist(), "ground_z_m": self.ground_z_m}


def image_front_px(H: object, image_size: tuple[int, int]) -> tuple[float, float]:
    """A pixel of a W x H image on the side of the horizon (w = H[2].(u, v, 1) = 0) where the whole
    image lies; when the horizon crosses the image, the bottom centre pixel, with a warning
    naming the corners on each side."""
    m = np.asarray(H, dtype=np.float64).reshape(3, 3)
    w_px, h_px = image_size
    corners = np.array([[-0.5, -0.5], [w_px - 0.5, -0.5], [-0.5, h_px - 0.5], [w_px - 0.5, h_px - 0.5]])
    w = corners @ m[2, :2] + m[2, 2]
    tol = W_RELATIVE_TOL * (np.abs(corners) @ np.abs(m[2, :2]) + abs(m[2, 2]))
    if (w > tol).all() or (w < -tol).all():
        return float(w_px) / 2 - 0.5, float(h_px) / 2 - 0.5
    names = ["top left", "top right", "bottom left", "bottom right"]
    pos = [n for n, x, t in zip(names, w, tol) if x > t]
    neg = [n for n, x, t in zip(names, w, tol) if x < -t]
    front = (float(w_px // 2), float(h_px - 1))
    logging.getLogger("iu_tracks").warning(
        "homography: its horizon (w = 0) crosses the %dx%d image (%s on one side; %s on the other); the side of "
        "the bottom centre (%d,%d) is taken as the ground, as for an upright camera; give --front-px U,V, a pixel "
        "that sees the ground, to choose", w_px, h_px, ", ".join(pos) or "none", ", ".join(neg) or "none", *front)
    return front


@dataclass(frozen=True, eq=False)
class FrameCameraSensor(SensorModel):
    """A static frame camera over a plane or a terrain."""

    camera: FrameCamera
    ground: Ground = 0.0
    kind: ClassVar[str] = "frame_camera"

    def __post_init__(self) -> None:
        object.__setattr__(self, "ground", _check_ground(self.ground))

    def _to_ground(self, uv: np.ndarray, t: np.ndarray | None) -> np.ndarray:
        if isinstance(self.ground, Terrain):
            return self.camera.back_project_to_terrain(uv, self.ground)
        return self.camera.back_project_to_plane(uv, self.ground)

    def _to_image(self, xyz: np.ndarray, t: np.ndarray | None) -> np.ndarray:
        return self.camera.project(xyz)

    def to_dict(self, *, embed_terrain: bool = False) -> dict[str, Any]:
        d = self.camera.to_dict()
        d["ground"] = _ground_dict(self.ground, embed_terrain)
        return d


@dataclass(frozen=True, eq=False)
class MovingCameraSensor(SensorModel):
    """A frame camera whose pose changes with time: each row goes through its own instant's pose."""

    K: np.ndarray
    dist: np.ndarray
    poses: PoseSeries
    ground: Ground = 0.0
    image_size: tuple[int, int] | None = None
    kind: ClassVar[str] = "moving_camera"
    needs_time: ClassVar[bool] = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", check_intrinsics(self.K))
        object.__setattr__(self, "dist", check_distortion(self.dist))
        object.__setattr__(self, "ground", _check_ground(self.ground))
        if not isinstance(self.poses, PoseSeries):
            raise InputError(f"moving camera: poses must be a PoseSeries, got {type(self.poses).__name__}")

    def camera_at(self, t_ns: int) -> FrameCamera:
        """The static FrameCamera of one instant."""
        c, r, ok = self.poses.interpolate(np.array([t_ns], dtype=np.int64))
        if not ok[0]:
            raise GeometryError(f"moving camera: t_ns={t_ns} is outside the pose span {self.poses.t_ns[0]}..{self.poses.t_ns[-1]}")
        return FrameCamera.from_centre(self.K, r[0], c[0], self.dist, self.image_size)

    def _to_ground(self, uv: np.ndarray, t: np.ndarray | None) -> np.ndarray:
        assert t is not None
        return moving_back_project(self.K, self.dist, self.poses, uv, t, self.ground)

    def _to_image(self, xyz: np.ndarray, t: np.ndarray | None) -> np.ndarray:
        assert t is not None
        return moving_project(self.K, self.dist, self.poses, xyz, t)

    def to_dict(self, *, embed_terrain: bool = False) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "image_size": list(self.image_size) if self.image_size else None,
            "poses": self.poses.to_dict(),
            "ground": _ground_dict(self.ground, embed_terrain),
        }


@dataclass(frozen=True, eq=False)
class RpcSensor(SensorModel):
    """An RPC model used in a site's LVCS: ground points go LVCS -> WGS84 -> RPC.

    image_to_ground meets the plane z = ground (LVCS) or the terrain along the RPC line of sight:
    the line through the RPC's ground points at two ellipsoid heights is intersected with the
    ground, then re-fitted through heights 1 m either side of the hit, twice, so the residual
    curvature of the line of sight does not matter (sub-millimetre).
    """

    model: RpcModel
    lvcs_origin: tuple[float, float, float]
    ground: Ground = 0.0
    kind: ClassVar[str] = "rpc"

    def __post_init__(self) -> None:
        object.__setattr__(self, "lvcs_origin", check_origin(*self.lvcs_origin))
        object.__setattr__(self, "ground", _check_ground(self.ground))

    def _to_image(self, xyz: np.ndarray, t: np.ndarray | None) -> np.ndarray:
        return self.model.ground_to_image(lvcs_to_geodetic(*self.lvcs_origin)._apply(xyz))

    def _los_points(self, uv: np.ndarray, h: np.ndarray) -> np.ndarray:
        geo = self.model.image_to_ground(uv, h)
        return np.full((uv.shape[0], 3), np.nan) if not np.isfinite(geo).any() else _geo_to_lvcs(self.lvcs_origin, geo)

    def _hit(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = b - a
        if isinstance(self.ground, Terrain):
            out = np.full(a.shape, np.nan)
            ok = finite_rows(a) & finite_rows(d)
            if ok.any():
                out[ok] = self.ground.intersect(a[ok], d[ok])
            return out
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (self.ground - a[:, 2]) / d[:, 2]
        out = a + d * lam[:, None]
        out[:, 2] = self.ground
        out[~np.isfinite(lam) | (np.abs(d[:, 2]) <= 1e-12 * np.linalg.norm(d, axis=1))] = np.nan
        return out

    def _to_ground(self, uv: np.ndarray, t: np.ndarray | None) -> np.ndarray:
        n = uv.shape[0]
        h0 = self.lvcs_origin[2]
        if isinstance(self.ground, Terrain):
            zmin, zmax = self.ground.z_range_m
            x0, x1, y0, y1 = self.ground.extent_m
            reach = max(abs(x0), abs(x1)) ** 2 + max(abs(y0), abs(y1)) ** 2
            margin = reach / (2 * 6.3e6) + 50.0  # the LVCS plane rises d^2 / 2R above the ellipsoid
            top, bottom = h0 + zmax + margin, h0 + zmin - margin
        else:
            top, bottom = h0 + self.ground + 500.0, h0 + self.ground - 500.0
        # the line of sight is sampled inside the fitted box (|H| <= 1), never on the margin's
        # edge, where rounding puts a height just outside and the inverse is NaN: a narrow box
        # (a locally fitted RPC, +-10 m) is then as good as a wide one
        lo, hi = self.model.height_range_m(margin=False)
        top, bottom = min(top, hi), max(bottom, lo)
        if not top > bottom:
            lo_m, hi_m = self.model.height_range_m()
            raise GeometryError(f"RPC: the ground's heights {bottom:.1f}..{top:.1f} m are outside the RPC's height box "
                                f"{lo_m:.1f}..{hi_m:.1f} m")
        a = self._los_points(uv, np.full(n, top))
        b = self._los_points(uv, np.full(n, bottom))
        hit = self._hit(a, b)
        step = min(1.0, 0.25 * (hi - lo))  # m either side of the hit, inside the box
        for _ in range(2):
            ok = finite_rows(hit)
            if not ok.any():
                break
            hh = np.full(n, np.nan)
            hh[ok] = lvcs_to_geodetic(*self.lvcs_origin)._apply(hit[ok])[:, 2]
            a2 = self._los_points(uv, np.clip(hh + step, lo, hi))
            b2 = self._los_points(uv, np.clip(hh - step, lo, hi))
            refined = self._hit(a2, b2)
            keep = finite_rows(refined)
            hit[keep] = refined[keep]
        return hit

    def to_dict(self, *, embed_terrain: bool = False) -> dict[str, Any]:
        d = self.model.to_dict()
        d["lvcs_origin"] = list(self.lvcs_origin)
        d["ground"] = _ground_dict(self.ground, embed_terrain)
        return d


def _geo_to_lvcs(origin: tuple[float, float, float], geo: np.ndarray) -> np.ndarray:
    out = np.full(geo.shape, np.nan)
    ok = finite_rows(geo)
    if ok.any():
        out[ok] = geodetic_to_lvcs(*origin)._apply(geo[ok])
    return out


def frame_camera_sensor(camera: FrameCamera, ground: Ground = 0.0) -> FrameCameraSensor:
    return FrameCameraSensor(camera, ground)


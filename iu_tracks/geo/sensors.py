"""The common sensor-model interface and its implementations.

Every sensor model maps image pixels to LVCS ground points and back:
    image_to_ground(uv_px (N, 2), t_ns=None) -> (N, 3) LVCS x east, y north, z up (metres)
    ground_to_image(xyz_m (N, 3), t_ns=None) -> (N, 2) pixels
with NaN rows (mask False) for points it cannot map, `*_with_mask` variants returning the mask,
and `to_dict()` / `iu_tracks.geo.io.model_from_dict` for the store's `model_json` column.
`t_ns` (UTC int64 nanoseconds, one per row) is required by moving sensors and ignored otherwise.

The ground is a plane z = ground_z_m of the LVCS or a `Terrain`.

Each model class registers itself in `SENSOR_MODELS` under its `kind` (`@SENSOR_MODELS.register`);
`load` reads its file, `from_dict` rebuilds it from `to_dict()`, and the `cli_*` attributes give
its `iu-tracks sensor add` option. `iu_tracks.geo.io`, `sensor add`, the replay and ingest read
the registry, so a plug-in model (docs/extending.md) is one file.
"""

from __future__ import annotations

import abc
import logging
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from iu_tracks.errors import GeometryError, InputError, UsageError
from iu_tracks.geo._arrays import as_points, finite_rows
from iu_tracks.geo.camera import FrameCamera
from iu_tracks.geo.poses import _as_t_ns
from iu_tracks.geo.terrain import Terrain
from iu_tracks.geo.transform import W_RELATIVE_TOL, Projective, homography
from iu_tracks.plugins import Registry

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
    is_camera: ClassVar[bool] = True      # an image sensor: the replay shows its camera view and footprint
    row_wise: ClassVar[bool] = False      # image_to_ground in closed form row by row: any split gives the same bits
    order: ClassVar[int] = 1000           # position in listings (the built-ins 10..50)
    cli_flag: ClassVar[str | None] = None  # the `sensor add` option naming its file, e.g. "--homography"
    cli_metavar: ClassVar[str] = "FILE"
    cli_help: ClassVar[str] = ""
    cli_exclusive: ClassVar[bool] = True  # in the one-of group (False: --camera, which also goes with --poses)
    cli_uses: ClassVar[tuple[str, ...]] = ()  # kinds whose option it consumes (a moving camera: --camera)
    takes_terrain: ClassVar[bool] = True  # --terrain applies (not to a homography: one plane)

    @classmethod
    def load(cls, path: Any, terrain: Any = None, *, lvcs_origin: Any = None, ground_z_m: float | None = None,
             camera_json: Any = None) -> SensorModel:
        """The model from its file (iu_tracks.geo.load_sensor_model)."""
        raise InputError(f"sensor model kind {cls.kind!r} has no file to load")

    @classmethod
    def from_dict(cls, d: dict[str, Any], terrain: Any = None) -> SensorModel:
        """The model from its `to_dict()` (KeyError for a missing key is turned into InputError)."""
        raise InputError(f"sensor model kind {cls.kind!r} cannot be rebuilt from a dict")

    @classmethod
    def from_args(cls, args: Any, origin: tuple[float, float, float]) -> SensorModel:
        """The model `sensor add` arguments describe (`origin`: the site's LVCS origin)."""
        return cls.load(getattr(args, cli_dest(cls)), args.terrain, lvcs_origin=origin)

    def pose_times_ns(self) -> np.ndarray | None:
        """A moving sensor's pose times (UTC ns), where the replay samples its footprint; else None."""
        return None

    def positions_at(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A moving sensor's (N, 3) LVCS positions at `t_ns` and where they are known."""
        raise GeometryError(f"{self.kind}: a static sensor has no trajectory")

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

    def image_to_ground_columns(self, uv_px: object, t_ns: object = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`image_to_ground` as three contiguous columns x, y, z (a model may make them without
        the (N, 3) array between)."""
        xyz = self.image_to_ground(uv_px, t_ns)
        return tuple(np.ascontiguousarray(xyz[:, i]) for i in range(3))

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


SENSOR_MODELS: Registry[SensorModel] = Registry("sensor model kind", "iu_tracks.sensor_models", "iu_tracks.geo",
                                                "sensors", lambda c: c.kind, sort=lambda c: (c.order, c.kind))


def cli_dest(cls: type) -> str:
    """The argparse attribute of a model's `sensor add` option (--homography -> homography)."""
    return cls.cli_flag.lstrip("-").replace("-", "_")


def sensor_kinds() -> list[str]:
    """Every registered kind (built-ins and plug-ins), in listing order."""
    return SENSOR_MODELS.names()


def model_class(kind: str) -> type:
    """The class of a registered kind; InputError naming the known kinds otherwise."""
    try:
        return SENSOR_MODELS.get(kind)
    except UsageError:
        raise InputError(f"unknown sensor model kind {kind!r}; expected one of {', '.join(sensor_kinds())}") from None


def is_camera_kind(kind: str | None) -> bool:
    """True for the kind of an image sensor (False for an unknown kind or a ground sensor)."""
    cls = SENSOR_MODELS.find(kind) if kind else None
    return bool(cls is not None and cls.is_camera)


@SENSOR_MODELS.register
@dataclass(frozen=True, eq=False)
class HomographySensor(SensorModel):
    """A 3x3 image -> ground-plane homography; the plane is z = ground_z_m.

    ground_to_image uses x, y only: a homography knows nothing off its plane, so z is not used.
    """

    transform: Projective
    ground_z_m: float = 0.0
    kind: ClassVar[str] = "homography"
    row_wise: ClassVar[bool] = True
    order: ClassVar[int] = 10
    cli_flag: ClassVar[str | None] = "--homography"
    cli_metavar: ClassVar[str] = "H.txt"
    cli_help: ClassVar[str] = "3x3 matrix, image pixel -> LVCS ground (x east, y north), metres"
    takes_terrain: ClassVar[bool] = False

    @classmethod
    def load(cls, path, terrain=None, *, lvcs_origin=None, ground_z_m=None, camera_json=None) -> HomographySensor:
        from iu_tracks.geo.io import read_h_txt

        return cls.from_matrix(read_h_txt(path), 0.0 if ground_z_m is None else ground_z_m)

    @classmethod
    def from_dict(cls, d, terrain=None) -> HomographySensor:
        # front_px: as written by iu_tracks.ingest.sensors (which side of the horizon is valid)
        return cls.from_matrix(d["H"], float(d.get("ground_z_m", 0.0)), d.get("front_px"))

    @classmethod
    def from_args(cls, args, origin) -> HomographySensor:
        from iu_tracks.geo.io import read_h_txt

        # `sensor add` parses --size and --front-px into image_size_px and front_px (pixels)
        return cls.from_matrix(read_h_txt(args.homography), 0.0, args.front_px_uv, args.image_size_px)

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

    def image_to_ground_columns(self, uv_px: object, t_ns: object = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if type(self)._to_ground is not HomographySensor._to_ground:  # a subclass's own mapping
            return super().image_to_ground_columns(uv_px, t_ns)
        uv = as_points(uv_px, 2, f"{self.kind} image_to_ground input")
        self._times(t_ns, uv.shape[0])
        xy = self.transform._apply(uv)
        x = np.ascontiguousarray(xy[:, 0])
        return x, np.ascontiguousarray(xy[:, 1]), np.where(np.isnan(x), np.nan, self.ground_z_m)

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


@SENSOR_MODELS.register
class GroundModel(SensorModel):
    """A sensor that reports ground positions itself (LVCS metres or WGS84): no image model."""

    kind: ClassVar[str] = "ground"
    is_camera: ClassVar[bool] = False
    order: ClassVar[int] = 50
    takes_terrain: ClassVar[bool] = False
    cli_flag: ClassVar[str | None] = "--ground"
    cli_metavar: ClassVar[str] = ""  # a switch: no file
    cli_help: ClassVar[str] = "the sensor reports ground positions itself (LVCS metres or WGS84 lat/lon)"

    def image_to_ground(self, uv_px: object, t_ns: object = None) -> np.ndarray:
        raise InputError("this sensor reports ground positions; it has no image model for boxes "
                         "(add it with --homography, --camera, --poses or --rpc to ingest image boxes)")

    def _to_ground(self, uv: np.ndarray, t: np.ndarray | None) -> np.ndarray:
        return self.image_to_ground(uv, t)

    def _to_image(self, xyz: np.ndarray, t: np.ndarray | None) -> np.ndarray:
        raise InputError("this sensor reports ground positions; it has no image model")

    def to_dict(self, **_) -> dict:
        return {"kind": self.kind}

    @classmethod
    def from_dict(cls, d, terrain=None) -> GroundModel:
        return cls()

    @classmethod
    def from_args(cls, args, origin) -> GroundModel:
        return cls()


def frame_camera_sensor(camera: FrameCamera, ground: Ground = 0.0) -> FrameCameraSensor:
    return FrameCameraSensor(camera, ground)


# the built-in image models, one file each (imported here: `from iu_tracks.geo.sensors import RpcSensor`)
from iu_tracks.geo.sensors_camera import FrameCameraSensor, MovingCameraSensor  # noqa: E402
from iu_tracks.geo.sensors_rpc import RpcSensor  # noqa: E402

__all__ = ["SENSOR_MODELS", "FrameCameraSensor", "GroundModel", "HomographySensor", "MovingCameraSensor", "RpcSensor",
           "SensorModel", "cli_dest", "frame_camera_sensor", "ground_from_dict", "image_front_px", "is_camera_kind",
           "model_class", "sensor_kinds"]

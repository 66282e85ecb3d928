"""Georegistration: coordinate systems, transforms between them, and sensor models.

Importing this package has no side effects; pyproj, OpenCV and scipy are imported on first use
where possible. See docs/geo.md for the API, the file formats and the NaN-mask rules.
"""

from iu_tracks.geo.camera import CameraToGround, FrameCamera, GroundToCamera, camera_to_ground
from iu_tracks.geo.geodesy import (
    ecef_to_geodetic,
    ecef_to_lvcs,
    geodetic_to_ecef,
    geodetic_to_lvcs,
    geodetic_to_utm,
    lvcs_to_ecef,
    lvcs_to_geodetic,
    utm_to_geodetic,
    utm_zone,
)
from iu_tracks.geo.graph import TransformGraph
from iu_tracks.geo.io import (
    load_sensor_model,
    model_from_dict,
    read_camera_json,
    read_h_txt,
    read_poses_csv,
    read_rpc_txt,
    read_terrain,
    transform_from_dict,
    write_rpc_txt,
)
from iu_tracks.geo.poses import PoseSeries
from iu_tracks.geo.resection import CameraFit, HomographyFit, fit_frame_camera, fit_homography
from iu_tracks.geo.rpc import RpcGroundToImage, RpcImageToGround, RpcModel, fit_rpc
from iu_tracks.geo.sensors import FrameCameraSensor, HomographySensor, MovingCameraSensor, RpcSensor, SensorModel
from iu_tracks.geo.terrain import Terrain
from iu_tracks.geo.transform import (
    Chain,
    Identity,
    Projective,
    Transform,
    affine,
    crop_pyramid_to_image,
    homography,
    matrix4,
    scale_offset_2d,
    swap_xy,
)

__all__ = [
    "CameraFit",
    "CameraToGround",
    "Chain",
    "FrameCamera",
    "FrameCameraSensor",
    "GroundToCamera",
    "HomographyFit",
    "HomographySensor",
    "Identity",
    "MovingCameraSensor",
    "PoseSeries",
    "Projective",
    "RpcGroundToImage",
    "RpcImageToGround",
    "RpcModel",
    "RpcSensor",
    "SensorModel",
    "Terrain",
    "Transform",
    "TransformGraph",
    "affine",
    "camera_to_ground",
    "crop_pyramid_to_image",
    "ecef_to_geodetic",
    "ecef_to_lvcs",
    "fit_frame_camera",
    "fit_homography",
    "fit_rpc",
    "geodetic_to_ecef",
    "geodetic_to_lvcs",
    "geodetic_to_utm",
    "homography",
    "load_sensor_model",
    "lvcs_to_ecef",
    "lvcs_to_geodetic",
    "matrix4",
    "model_from_dict",
    "read_camera_json",
    "read_h_txt",
    "read_poses_csv",
    "read_rpc_txt",
    "read_terrain",
    "scale_offset_2d",
    "swap_xy",
    "transform_from_dict",
    "utm_to_geodetic",
    "utm_zone",
    "write_rpc_txt",
]

"""Georegistration: coordinate systems, transforms between them, and sensor models.

Importing this package has no side effects and loads no heavy optional module; pyproj and
OpenCV are imported on first use.
"""

from iu_tracks.geo.geodesy import (
    ecef_to_geodetic,
    ecef_to_lvcs,
    geodetic_to_ecef,
    geodetic_to_lvcs,
    lvcs_to_ecef,
    lvcs_to_geodetic,
)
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
    "Chain",
    "Identity",
    "Projective",
    "Transform",
    "affine",
    "crop_pyramid_to_image",
    "ecef_to_geodetic",
    "ecef_to_lvcs",
    "geodetic_to_ecef",
    "geodetic_to_lvcs",
    "homography",
    "lvcs_to_ecef",
    "lvcs_to_geodetic",
    "matrix4",
    "scale_offset_2d",
    "swap_xy",
]

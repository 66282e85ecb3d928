"""WGS84 geodesy: LVCS (local east-north-up at a site origin) <-> ECEF <-> lat/lon/h <-> UTM.

Geodetic points are (lat_deg, lon_deg, h_m) rows, heights above the WGS84 ellipsoid. LVCS points
are (x east, y north, z up) metres in the tangent frame at the origin; this is the exact rigid
ECEF frame change, not a flat-earth approximation. ECEF -> geodetic uses Vermeille's closed form
(J. Geodesy 76, 2002) in numpy: exact to rounding (1e-13 deg, 5e-9 m against the exact forward
formula, where pyproj's is 1e-8 deg / 1.5 mm at 400 km height; the tests cross-check it against
pyproj to 1e-9 deg near the surface) and faster than pyproj. Rows less than ~85 km from the
Earth's centre (inside twice the evolute, where geodetic coordinates stop being unique and the
closed form breaks down) come out NaN. UTM goes through pyproj.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from iu_tracks.errors import InputError
from iu_tracks.geo._arrays import chunked
from iu_tracks.geo.transform import Projective, Transform, _projective

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)

_E4 = WGS84_E2 * WGS84_E2
_INV_A2 = 1.0 / (WGS84_A_M * WGS84_A_M)
_Q_FACTOR = (1.0 - WGS84_E2) * _INV_A2
# Vermeille's form needs r = (p + q - e^4) / 6 > 0, i.e. the point outside the evolute of the
# meridian ellipse (~43 km from the centre). Below p + q = 4 e^4 (~85 km) rows are NaN.
_MIN_PQ = 4.0 * _E4


def check_origin(lat0_deg: float, lon0_deg: float, h0_m: float) -> tuple[float, float, float]:
    """Validate an LVCS origin: lat in [-90, 90] deg, finite lon and height; InputError otherwise."""
    try:
        lat, lon, h = float(lat0_deg), float(lon0_deg), float(h0_m)
    except (TypeError, ValueError):
        raise InputError(f"LVCS origin: expected numbers (lat_deg, lon_deg, h_m), got {(lat0_deg, lon0_deg, h0_m)!r}") from None
    if not (-90.0 <= lat <= 90.0):
        raise InputError(f"LVCS origin latitude {lat0_deg!r} deg is outside [-90, 90]")
    if not np.isfinite(lon):
        raise InputError(f"LVCS origin longitude {lon0_deg!r} deg is not finite")
    if not np.isfinite(h):
        raise InputError(f"LVCS origin height {h0_m!r} m is not finite")
    return lat, lon, h


def _check_lat(points: np.ndarray, what: str) -> None:
    lat = points[:, 0]
    bad = (lat < -90.0) | (lat > 90.0)  # NaN compares False: NaN rows pass through as NaN
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{what}: row {row} has latitude {float(lat[row])!r} deg, outside [-90, 90] "
            f"({int(bad.sum())} such rows); geodetic columns are (lat_deg, lon_deg, h_m)"
        )


def geodetic_to_ecef_arrays(lat_deg: np.ndarray, lon_deg: np.ndarray, h_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form WGS84 geodetic -> ECEF metres, elementwise."""
    lat = np.radians(lat_deg)
    lon = np.radians(lon_deg)
    slat = np.sin(lat)
    clat = np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * slat * slat)
    r = (n + h_m) * clat
    return r * np.cos(lon), r * np.sin(lon), (n * (1.0 - WGS84_E2) + h_m) * slat


def ecef_to_geodetic_arrays(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF metres -> WGS84 (lat_deg, lon_deg, h_m), Vermeille 2002 closed form, elementwise."""
    rho2 = x * x + y * y
    p = rho2 * _INV_A2
    q = _Q_FACTOR * z * z
    pq = p + q
    r = (pq - _E4) * (1.0 / 6.0)
    far = pq >= _MIN_PQ
    if not far.all():
        r = np.where(far, r, np.nan)  # too close to the centre: NaN rows, see the module doc
    s = (_E4 * 0.25) * p * q / (r * r * r)
    t = np.cbrt(1.0 + s + np.sqrt(s * (2.0 + s)))
    u = r * (1.0 + t + 1.0 / t)
    v = np.sqrt(u * u + _E4 * q)
    w = WGS84_E2 * (u + v - q) / (2.0 * v)
    k = np.sqrt(u + v + w * w) - w
    rho = np.sqrt(rho2)
    d = k * rho / (k + WGS84_E2)
    dz = np.sqrt(d * d + z * z)
    lat = np.degrees(2.0 * np.arctan2(z, d + dz))
    lon = np.degrees(np.arctan2(y, x))
    h = (k + WGS84_E2 - 1.0) / k * dz
    if not far.all():
        lon[~far] = np.nan  # whole rows are NaN, not just lat and h
    return lat, lon, h


def enu_rotation(lat0_deg: float, lon0_deg: float) -> np.ndarray:
    """3x3 matrix whose columns are the east, north, up unit vectors at (lat0, lon0) in ECEF."""
    lat, lon = np.radians(lat0_deg), np.radians(lon0_deg)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    return np.array([[-so, -sl * co, cl * co], [co, -sl * so, cl * so], [0.0, cl, sl]])


def _origin_ecef(lat0: float, lon0: float, h0: float) -> np.ndarray:
    x, y, z = geodetic_to_ecef_arrays(np.array([lat0]), np.array([lon0]), np.array([h0]))
    return np.array([x[0], y[0], z[0]])


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False, repr=False)
class GeodeticToEcef(Transform):
    """(N, 3) WGS84 (lat_deg, lon_deg, h_m) -> (N, 3) ECEF metres."""

    source: str = "wgs84"
    target: str = "ecef"

    dim_in = 3  # type: ignore[assignment]
    dim_out = 3  # type: ignore[assignment]

    def _apply(self, points: np.ndarray) -> np.ndarray:
        _check_lat(points, f"{self.name} input")

        def block(p: np.ndarray, o: np.ndarray) -> None:
            o[:, 0], o[:, 1], o[:, 2] = geodetic_to_ecef_arrays(p[:, 0], p[:, 1], p[:, 2])

        return chunked(block, points, 3)

    def inverse(self) -> Transform:
        return EcefToGeodetic(self.target, self.source)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "geodetic_to_ecef", "source": self.source, "target": self.target}


@dataclass(frozen=True, eq=False, repr=False)
class EcefToGeodetic(Transform):
    """(N, 3) ECEF metres -> (N, 3) WGS84 (lat_deg, lon_deg in (-180, 180], h_m)."""

    source: str = "ecef"
    target: str = "wgs84"

    dim_in = 3  # type: ignore[assignment]
    dim_out = 3  # type: ignore[assignment]

    def _apply(self, points: np.ndarray) -> np.ndarray:
        def block(p: np.ndarray, o: np.ndarray) -> None:
            o[:, 0], o[:, 1], o[:, 2] = ecef_to_geodetic_arrays(p[:, 0], p[:, 1], p[:, 2])

        return chunked(block, points, 3)

    def inverse(self) -> Transform:
        return GeodeticToEcef(self.target, self.source)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "ecef_to_geodetic", "source": self.source, "target": self.target}


@dataclass(frozen=True, eq=False, repr=False)
class LvcsToGeodetic(Transform):
    """(N, 3) LVCS east/north/up metres at `origin` -> (N, 3) WGS84 (lat_deg, lon_deg, h_m)."""

    origin: tuple[float, float, float]
    source: str = "lvcs"
    target: str = "wgs84"

    dim_in = 3  # type: ignore[assignment]
    dim_out = 3  # type: ignore[assignment]

    @property
    def rotation(self) -> np.ndarray:
        """ENU -> ECEF rotation (columns east, north, up)."""
        return enu_rotation(self.origin[0], self.origin[1])

    @property
    def origin_ecef_m(self) -> np.ndarray:
        return _origin_ecef(*self.origin)

    def _apply(self, points: np.ndarray) -> np.ndarray:
        rt = np.ascontiguousarray(self.rotation.T)
        o = self.origin_ecef_m

        def block(p: np.ndarray, out: np.ndarray) -> None:
            e = p @ rt
            e += o
            out[:, 0], out[:, 1], out[:, 2] = ecef_to_geodetic_arrays(e[:, 0], e[:, 1], e[:, 2])

        return chunked(block, points, 3)

    def inverse(self) -> Transform:
        return GeodeticToLvcs(self.origin, self.target, self.source)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "lvcs_to_geodetic", "origin": list(self.origin), "source": self.source, "target": self.target}


@dataclass(frozen=True, eq=False, repr=False)
class GeodeticToLvcs(Transform):
    """(N, 3) WGS84 (lat_deg, lon_deg, h_m) -> (N, 3) LVCS east/north/up metres at `origin`."""

    origin: tuple[float, float, float]
    source: str = "wgs84"
    target: str = "lvcs"

    dim_in = 3  # type: ignore[assignment]
    dim_out = 3  # type: ignore[assignment]

    def _apply(self, points: np.ndarray) -> np.ndarray:
        _check_lat(points, f"{self.name} input")
        rot = enu_rotation(self.origin[0], self.origin[1])  # ECEF offset @ rot = ENU
        o = _origin_ecef(*self.origin)

        def block(p: np.ndarray, out: np.ndarray) -> None:
            x, y, z = geodetic_to_ecef_arrays(p[:, 0], p[:, 1], p[:, 2])
            # Subtract the origin before rotating: the differences are small and exact enough.
            d = np.empty((p.shape[0], 3))
            d[:, 0] = x - o[0]
            d[:, 1] = y - o[1]
            d[:, 2] = z - o[2]
            np.matmul(d, rot, out=out)

        return chunked(block, points, 3)

    def inverse(self) -> Transform:
        return LvcsToGeodetic(self.origin, self.target, self.source)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "geodetic_to_lvcs", "origin": list(self.origin), "source": self.source, "target": self.target}


def lvcs_to_geodetic(
    lat0_deg: float, lon0_deg: float, h0_m: float, *, source: str = "lvcs", target: str = "wgs84"
) -> LvcsToGeodetic:
    """(N, 3) LVCS east/north/up metres at the origin -> (N, 3) WGS84 (lat_deg, lon_deg, h_m).

    Exact (via ECEF). InputError if lat0 is outside [-90, 90] or a value is not finite.
    """
    return LvcsToGeodetic(check_origin(lat0_deg, lon0_deg, h0_m), source, target)


def geodetic_to_lvcs(
    lat0_deg: float, lon0_deg: float, h0_m: float, *, source: str = "wgs84", target: str = "lvcs"
) -> GeodeticToLvcs:
    """(N, 3) WGS84 (lat_deg, lon_deg, h_m) -> (N, 3) LVCS metres at the origin; inverse of
    `lvcs_to_geodetic`. Input rows with latitude outside [-90, 90] raise InputError."""
    return GeodeticToLvcs(check_origin(lat0_deg, lon0_deg, h0_m), source, target)


def lvcs_to_ecef(
    lat0_deg: float, lon0_deg: float, h0_m: float, *, source: str = "lvcs", target: str = "ecef"
) -> Projective:
    """(N, 3) LVCS metres -> (N, 3) ECEF metres: a rigid 4x4 map (rotation then origin offset)."""
    lat, lon, h = check_origin(lat0_deg, lon0_deg, h0_m)
    mat = np.eye(4)
    mat[:3, :3] = enu_rotation(lat, lon)
    mat[:3, 3] = _origin_ecef(lat, lon, h)
    return _projective(mat, source, target, check=False)


def ecef_to_lvcs(
    lat0_deg: float, lon0_deg: float, h0_m: float, *, source: str = "ecef", target: str = "lvcs"
) -> Projective:
    """(N, 3) ECEF metres -> (N, 3) LVCS metres at the origin; inverse of `lvcs_to_ecef`."""
    return lvcs_to_ecef(lat0_deg, lon0_deg, h0_m, source=target, target=source).inverse()  # type: ignore[return-value]


def geodetic_to_ecef(*, source: str = "wgs84", target: str = "ecef") -> GeodeticToEcef:
    """(N, 3) WGS84 (lat_deg, lon_deg, h_m) -> (N, 3) ECEF metres."""
    return GeodeticToEcef(source, target)


def ecef_to_geodetic(*, source: str = "ecef", target: str = "wgs84") -> EcefToGeodetic:
    """(N, 3) ECEF metres -> (N, 3) WGS84 (lat_deg, lon_deg, h_m)."""
    return EcefToGeodetic(source, target)


# --- UTM (pyproj) --------------------------------------------------------------------------------


def utm_zone(lat_deg: float, lon_deg: float) -> tuple[int, bool]:
    """(zone 1..60, south) of the UTM zone holding a point, with the Norway/Svalbard exceptions."""
    lat, lon, _ = check_origin(lat_deg, lon_deg, 0.0)
    if not (-80.0 <= lat <= 84.0):
        raise InputError(f"UTM: latitude {lat_deg!r} deg is outside UTM's [-80, 84] (use UPS near the poles)")
    lon = ((lon + 180.0) % 360.0) - 180.0
    zone = int((lon + 180.0) // 6.0) % 60 + 1
    if 56.0 <= lat < 64.0 and 3.0 <= lon < 12.0:
        zone = 32
    if 72.0 <= lat <= 84.0 and lon >= 0.0:
        for lo, hi, z in ((0.0, 9.0, 31), (9.0, 21.0, 33), (21.0, 33.0, 35), (33.0, 42.0, 37)):
            if lo <= lon < hi:
                zone = z
    return zone, lat < 0.0


def _utm_epsg(zone: int, south: bool) -> int:
    if int(zone) != zone or not (1 <= zone <= 60):
        raise InputError(f"UTM zone must be an integer in 1..60, got {zone!r}")
    return (32700 if south else 32600) + int(zone)


_TRANSFORMERS: dict[tuple[str, str], Any] = {}


def _transformer(src: str, dst: str) -> Any:
    key = (src, dst)
    if key not in _TRANSFORMERS:
        import pyproj

        _TRANSFORMERS[key] = pyproj.Transformer.from_crs(src, dst, always_xy=True)
    return _TRANSFORMERS[key]


@dataclass(frozen=True, eq=False, repr=False)
class GeodeticToUtm(Transform):
    """(N, 3) WGS84 (lat_deg, lon_deg, h_m) -> (N, 3) UTM (easting_m, northing_m, h_m), pyproj."""

    zone: int
    south: bool = False
    source: str = "wgs84"
    target: str = "utm"

    dim_in = 3  # type: ignore[assignment]
    dim_out = 3  # type: ignore[assignment]

    def _apply(self, points: np.ndarray) -> np.ndarray:
        _check_lat(points, f"{self.name} input")
        tr = _transformer("EPSG:4326", f"EPSG:{_utm_epsg(self.zone, self.south)}")
        e, n = tr.transform(points[:, 1], points[:, 0])
        out = np.column_stack([e, n, points[:, 2]])
        out[~np.isfinite(out).all(axis=1)] = np.nan  # pyproj marks failures with inf
        return out

    def inverse(self) -> Transform:
        return UtmToGeodetic(self.zone, self.south, self.target, self.source)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "geodetic_to_utm", "zone": self.zone, "south": self.south, "source": self.source, "target": self.target}


@dataclass(frozen=True, eq=False, repr=False)
class UtmToGeodetic(Transform):
    """(N, 3) UTM (easting_m, northing_m, h_m) -> (N, 3) WGS84 (lat_deg, lon_deg, h_m), pyproj."""

    zone: int
    south: bool = False
    source: str = "utm"
    target: str = "wgs84"

    dim_in = 3  # type: ignore[assignment]
    dim_out = 3  # type: ignore[assignment]

    def _apply(self, points: np.ndarray) -> np.ndarray:
        tr = _transformer(f"EPSG:{_utm_epsg(self.zone, self.south)}", "EPSG:4326")
        lon, lat = tr.transform(points[:, 0], points[:, 1])
        out = np.column_stack([lat, lon, points[:, 2]])
        out[~np.isfinite(out).all(axis=1)] = np.nan
        return out

    def inverse(self) -> Transform:
        return GeodeticToUtm(self.zone, self.south, self.target, self.source)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "utm_to_geodetic", "zone": self.zone, "south": self.south, "source": self.source, "target": self.target}


def geodetic_to_utm(zone: int, south: bool = False, *, source: str = "wgs84", target: str | None = None) -> GeodeticToUtm:
    """(N, 3) WGS84 (lat_deg, lon_deg, h_m) -> (N, 3) UTM zone (easting_m, northing_m, h_m)."""
    _utm_epsg(zone, south)
    return GeodeticToUtm(int(zone), bool(south), source, target or f"utm{int(zone)}{'S' if south else 'N'}")


def utm_to_geodetic(zone: int, south: bool = False, *, source: str | None = None, target: str = "wgs84") -> UtmToGeodetic:
    """(N, 3) UTM (easting_m, northing_m, h_m) -> (N, 3) WGS84 (lat_deg, lon_deg, h_m)."""
    _utm_epsg(zone, south)
    return UtmToGeodetic(int(zone), bool(south), source or f"utm{int(zone)}{'S' if south else 'N'}", target)

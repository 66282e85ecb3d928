"""Sensor models as the store keeps them (`sensors.model_json`), rebuilt for georegistration."""

from __future__ import annotations

import json

import numpy as np

from .. import geo
from ..errors import InputError, StoreError


class HomographyModel:
    """Image pixels -> LVCS ground plane z = 0 through a 3x3 homography."""

    kind = "homography"

    def __init__(self, H, front_px=None):
        # a homography is defined up to scale, sign included: front_px, a pixel that sees the
        # ground, says which side of the horizon is valid (default: the side of pixel (0, 0))
        self.H = np.asarray(H, dtype=np.float64)
        self.front_px = None if front_px is None else [float(v) for v in front_px]
        self.transform = geo.homography(self.H, front_px=self.front_px or (0.0, 0.0))

    def image_to_ground(self, uv_px: np.ndarray, t_ns=None) -> np.ndarray:
        xy = self.transform.apply(uv_px)
        return np.column_stack([xy, np.zeros(len(xy))])

    def to_dict(self) -> dict:
        return {"kind": self.kind, "H": self.H.tolist(), "front_px": self.front_px}


class GroundModel:
    """A sensor that reports ground positions itself (LVCS metres or WGS84): no image model."""

    kind = "ground"

    def image_to_ground(self, uv_px: np.ndarray, t_ns=None) -> np.ndarray:
        raise InputError("this sensor reports ground positions; it has no image model for boxes "
                         "(add it with --homography to ingest image boxes)")

    def to_dict(self) -> dict:
        return {"kind": self.kind}


def read_homography_file(path) -> np.ndarray:
    """A 3x3 matrix as whitespace- or comma-separated text, one row per line."""
    try:
        text = open(path).read().replace(",", " ")
        H = np.array([[float(v) for v in line.split()] for line in text.splitlines() if line.strip()])
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read a 3x3 homography: {exc}") from None
    if H.shape != (3, 3):
        raise InputError(f"{path}: expected a 3x3 homography (3 lines of 3 numbers), got shape {H.shape}")
    return H


def model_from_dict(d: dict):
    kind = d.get("kind")
    if kind == "homography":
        return HomographyModel(d["H"], d.get("front_px"))
    if kind == "ground":
        return GroundModel()
    raise StoreError(f"sensor model kind {kind!r} is not supported by this iu-tracks")


def sensor_model(con, name: str):
    row = con.execute("SELECT kind, model_json FROM sensors WHERE name = ?", [name]).fetchone()
    if row is None:
        known = [r[0] for r in con.execute("SELECT name FROM sensors ORDER BY name").fetchall()]
        raise InputError(f"sensor {name!r} is not in the store (known: {known or 'none'}); add it with: iu-tracks sensor add STORE {name} --homography H.txt")
    return model_from_dict(json.loads(row[1]))

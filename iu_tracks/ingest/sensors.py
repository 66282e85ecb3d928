"""Sensor models as the store keeps them (`sensors.model_json`), rebuilt for georegistration.

Image sensors are `iu_tracks.geo` sensor models (homography, frame camera, moving camera, RPC,
each over a ground plane or a terrain); a `ground` sensor reports ground positions itself.
"""

from __future__ import annotations

import json

import numpy as np

from .. import geo
from ..errors import InputError


class GroundModel:
    """A sensor that reports ground positions itself (LVCS metres or WGS84): no image model."""

    kind = "ground"

    def image_to_ground(self, uv_px: np.ndarray, t_ns=None) -> np.ndarray:
        raise InputError("this sensor reports ground positions; it has no image model for boxes "
                         "(add it with --homography, --camera, --poses or --rpc to ingest image boxes)")

    def to_dict(self, **_) -> dict:
        return {"kind": self.kind}


def model_from_dict(d: dict):
    if d.get("kind") == "ground":
        return GroundModel()
    return geo.model_from_dict(d)


def sensor_model(con, name: str):
    row = con.execute("SELECT kind, model_json FROM sensors WHERE name = ?", [name]).fetchone()
    if row is None:
        known = [r[0] for r in con.execute("SELECT name FROM sensors ORDER BY name").fetchall()]
        raise InputError(f"sensor {name!r} is not in the store (known: {known or 'none'}); add it with: "
                         f"iu-tracks sensor add STORE {name} --homography H.txt")
    return model_from_dict(json.loads(row[1]))

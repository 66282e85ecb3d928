"""Sensor models as the store keeps them (`sensors.model_json`), rebuilt for georegistration.

Image sensors are `iu_tracks.geo` sensor models (homography, frame camera, moving camera, RPC,
each over a ground plane or a terrain); a `ground` sensor reports ground positions itself.
"""

from __future__ import annotations

import json

from .. import geo
from ..errors import InputError
from ..geo.sensors import GroundModel  # noqa: F401  (the `ground` kind, kept importable from here)


def model_from_dict(d: dict):
    """A stored model: any registered kind, the `ground` kind included (iu_tracks.geo.sensors)."""
    return geo.model_from_dict(d)


def sensor_model(con, name: str):
    row = con.execute("SELECT kind, model_json FROM sensors WHERE name = ?", [name]).fetchone()
    if row is None:
        known = [r[0] for r in con.execute("SELECT name FROM sensors ORDER BY name").fetchall()]
        raise InputError(f"sensor {name!r} is not in the store (known: {', '.join(known) or 'none'}); add it with: "
                         f"iu-tracks sensor add STORE {name} --homography H.txt")
    return model_from_dict(json.loads(row[1]))

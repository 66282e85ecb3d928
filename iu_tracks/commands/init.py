"""iu-tracks init STORE --origin LAT,LON,H"""

from __future__ import annotations

import logging
from pathlib import Path

from ..errors import UsageError
from ..store import Site, init_store
from ._util import command_parser

log = logging.getLogger("iu_tracks")


def parse_origin(text: str) -> Site:
    parts = text.split(",")
    try:
        lat, lon, h = (float(p) for p in parts)
    except ValueError:
        raise UsageError(f"--origin {text!r}: expected LAT,LON,H in degrees and metres, e.g. 48.137,11.575,519") from None
    if not -90 <= lat <= 90 or not -180 <= lon <= 180:
        raise UsageError(f"--origin {text!r}: latitude must be in [-90, 90] and longitude in [-180, 180]")
    return Site(lat, lon, h)


def register(sub):
    p = command_parser(sub, "init", "make a new store (DuckLake catalog + Parquet data folder)",
                       "iu-tracks init /data/site1 --origin 48.137,11.575,519")
    p.add_argument("store", type=Path, help="directory of the new store")
    p.add_argument("--origin", required=True, help="LVCS origin: LAT,LON,H (WGS84 degrees, ellipsoidal metres)")
    p.add_argument("--site", default="site", help="site name (default: site)")
    return p


def run(args) -> int:
    origin = parse_origin(args.origin)
    path = init_store(args.store, origin, args.site)
    log.info("made store %s with origin %s,%s,%s", path, origin.lat0_deg, origin.lon0_deg, origin.h0_m)
    return 0

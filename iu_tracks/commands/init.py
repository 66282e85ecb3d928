"""iu-tracks init STORE --origin LAT,LON,H"""

from __future__ import annotations

import logging
from pathlib import Path

from ..errors import UsageError
from urllib.parse import parse_qsl, unquote, urlsplit

from ..store import Location, Site, init_store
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
    g = p.add_argument_group("scale-out (default: SQLite catalog and Parquet files in STORE)")
    g.add_argument("--catalog", metavar="URL",
                   help="DuckLake catalog in PostgreSQL: postgresql://USER@HOST:PORT/DB (or a libpq string "
                   "'dbname=... host=...'); the password comes from PGPASSWORD or ~/.pgpass")
    g.add_argument("--data", metavar="S3URL", help="data files under s3://BUCKET/PREFIX/ (credentials from "
                   "AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY)")
    g.add_argument("--s3-endpoint", metavar="HOST:PORT", help="an S3-compatible service instead of AWS")
    g.add_argument("--s3-region", default="us-east-1")
    g.add_argument("--s3-url-style", choices=["vhost", "path"], default=None,
                   help="bucket in the host name (AWS) or in the path (default with --s3-endpoint)")
    g.add_argument("--s3-no-ssl", action="store_true", help="plain http to the S3 endpoint")
    return p


def libpq_dsn(text: str) -> str:
    """postgresql://user@host:port/db?opt=v -> 'dbname=db host=host port=port user=user opt=v'.
    A password in the URL is refused: it would be written into the store's description."""
    if "://" not in text:
        if "password" in text:
            raise UsageError("--catalog: give the password in PGPASSWORD or ~/.pgpass, not in the connection string")
        return text
    u = urlsplit(text)
    if u.scheme not in ("postgres", "postgresql"):
        raise UsageError(f"--catalog {text!r}: expected postgresql://USER@HOST:PORT/DB")
    if u.password:
        raise UsageError("--catalog: give the password in PGPASSWORD or ~/.pgpass, not in the URL")
    parts = {"dbname": unquote(u.path.lstrip("/")) or None, "host": u.hostname, "port": u.port,
             "user": unquote(u.username) if u.username else None, **dict(parse_qsl(u.query))}
    if not parts["dbname"]:
        raise UsageError(f"--catalog {text!r}: the URL names no database")
    return " ".join(f"{k}={v}" for k, v in parts.items() if v is not None)


def location(args) -> Location:
    if args.data and not args.data.startswith("s3://"):
        raise UsageError(f"--data {args.data!r}: expected s3://BUCKET/PREFIX/")
    data = args.data if not args.data or args.data.endswith("/") else args.data + "/"
    style = args.s3_url_style or ("path" if args.s3_endpoint else "vhost")
    return Location(catalog_dsn=libpq_dsn(args.catalog) if args.catalog else None, data_path=data,
                    s3_endpoint=args.s3_endpoint, s3_region=args.s3_region, s3_url_style=style,
                    s3_use_ssl=not args.s3_no_ssl)


def run(args) -> int:
    from ..names import check_name

    origin = parse_origin(args.origin)
    path = init_store(args.store, origin, check_name(args.site, "site"), location(args))
    log.info("made store %s with origin %s,%s,%s", path, origin.lat0_deg, origin.lon0_deg, origin.h0_m)
    return 0

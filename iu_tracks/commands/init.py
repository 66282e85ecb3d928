"""iu-tracks init STORE --origin LAT,LON,H"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from urllib.parse import parse_qsl, unquote, urlsplit

from typing import TYPE_CHECKING

from ..errors import UsageError

from ._util import command_parser

if TYPE_CHECKING:  # the store (DuckDB) is imported on use: --help needs none of it
    from ..store import Location, Site

log = logging.getLogger("iu_tracks")


def parse_origin(text: str) -> Site:
    parts = text.split(",")
    try:
        lat, lon, h = (float(p) for p in parts)
    except ValueError:
        raise UsageError(f"--origin {text!r}: expected LAT,LON,H in degrees and metres, e.g. 48.137,11.575,519") from None
    if not -90 <= lat <= 90 or not -180 <= lon <= 180:
        raise UsageError(f"--origin {text!r}: latitude must be in [-90, 90] and longitude in [-180, 180]")
    from ..store import Site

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
                   "'dbname=... host=...'); the password comes from PGPASSWORD or ~/.pgpass, and one in URL "
                   "or string is refused (it would be written into store.json)")
    g.add_argument("--data", metavar="S3URL", help="data files under s3://BUCKET/PREFIX/ (credentials from "
                   "AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY)")
    g.add_argument("--s3-endpoint", metavar="HOST:PORT", help="an S3-compatible service instead of AWS")
    g.add_argument("--s3-region", default="us-east-1", help="the bucket's region (default: us-east-1)")
    g.add_argument("--s3-url-style", choices=["vhost", "path"], default=None,
                   help="bucket in the host name (AWS) or in the path (default with --s3-endpoint)")
    g.add_argument("--s3-no-ssl", action="store_true", help="plain http to the S3 endpoint")
    return p


_PASSWORD_HINT = ("a password in --catalog would be written into the store's store.json (and printed by "
                  "iu-tracks sql --print-attach): give it in PGPASSWORD or ~/.pgpass, not in the URL or connection string")
# one key=value of a libpq connection string: a bare value, or a quoted one with \' and \\ escapes
_PAIR = re.compile(r"\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*('(?:[^'\\]|\\.)*'|(?:[^\s'\\]|\\.)+)\s*", re.S)


def conninfo_pairs(text: str) -> list[tuple[str, str]]:
    """A libpq connection string ('dbname=x host=y') as (key, value) pairs; UsageError if it is not
    one (the message never repeats the text: it may hold a secret)."""
    pairs, pos = [], 0
    while pos < len(text):
        if text[pos:].strip() == "":
            break
        m = _PAIR.match(text, pos)
        if m is None:
            raise UsageError(f"--catalog: expected postgresql://USER@HOST:PORT/DB or a libpq string of "
                             f"key=value pairs ('dbname=... host=...'); character {pos + 1} is not one")
        value = m[2]
        if value.startswith("'"):
            value = re.sub(r"\\(.)", r"\1", value[1:-1], flags=re.S)
        else:
            value = re.sub(r"\\(.)", r"\1", value, flags=re.S)
        pairs.append((m[1], value))
        pos = m.end()
    return pairs


def _url_pairs(text: str) -> list[tuple[str, str]]:
    """The parts of a postgresql:// URL as libpq key=value pairs; a password in it raises."""
    u = urlsplit(text)
    if u.scheme not in ("postgres", "postgresql"):
        raise UsageError("--catalog: expected postgresql://USER@HOST:PORT/DB or a libpq string 'dbname=... host=...'")
    if u.password is not None:
        raise UsageError(_PASSWORD_HINT)
    try:
        port = u.port
    except ValueError:
        raise UsageError("--catalog: the URL's port is not a number") from None
    pairs = [("dbname", unquote(u.path.lstrip("/"))), ("host", unquote(u.hostname or "")),
             ("port", "" if port is None else str(port)), ("user", unquote(u.username or ""))]
    return [(k, v) for k, v in pairs if v] + parse_qsl(u.query, keep_blank_values=True)


def _refuse_passwords(pairs: list[tuple[str, str]]) -> None:
    """UsageError for a password among `pairs`, or in a dbname that is itself a connection string
    (libpq expands those)."""
    for key, value in pairs:
        if "password" in key.lower():  # password, and sslpassword (a client key's)
            raise UsageError(_PASSWORD_HINT)
        if key.lower() == "dbname" and ("=" in value or "://" in value):
            _refuse_passwords(_url_pairs(value) if "://" in value else conninfo_pairs(value))


def _quoted(value: str) -> str:
    """`value` as a libpq connection string value."""
    if value and re.fullmatch(r"[^\s'\\]+", value):
        return value
    return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"


def libpq_dsn(text: str) -> str:
    """postgresql://user@host:port/db?opt=v -> 'dbname=db host=host port=port user=user opt=v'; a
    libpq string is kept as given. A password anywhere in it is refused: it would be written into
    the store's description."""
    url = "://" in text.split("=", 1)[0]
    pairs = _url_pairs(text) if url else conninfo_pairs(text)
    _refuse_passwords(pairs)
    if not pairs:
        raise UsageError("--catalog: the connection string is empty")
    if url and not any(k == "dbname" for k, _ in pairs):
        raise UsageError("--catalog: the URL names no database (postgresql://USER@HOST:PORT/DB)")
    return " ".join(f"{k}={_quoted(v)}" for k, v in pairs) if url else text.strip()


def has_password(dsn: str) -> bool:
    """The catalog connection string `dsn` (as a store's store.json keeps it) holds a password."""
    try:
        libpq_dsn(dsn)
    except UsageError as exc:
        return str(exc) == _PASSWORD_HINT
    return False


def location(args) -> Location:
    from ..store import Location

    if args.data and not args.data.startswith("s3://"):
        raise UsageError(f"--data {args.data!r}: expected s3://BUCKET/PREFIX/")
    data = args.data if not args.data or args.data.endswith("/") else args.data + "/"
    style = args.s3_url_style or ("path" if args.s3_endpoint else "vhost")
    return Location(catalog_dsn=libpq_dsn(args.catalog) if args.catalog else None, data_path=data,
                    s3_endpoint=args.s3_endpoint, s3_region=args.s3_region, s3_url_style=style,
                    s3_use_ssl=not args.s3_no_ssl)


def run(args) -> int:
    from ..names import check_name
    from ..store import init_store

    origin = parse_origin(args.origin)
    path = init_store(args.store, origin, check_name(args.site, "site"), location(args))
    log.info("made store %s with origin %s,%s,%s", path, origin.lat0_deg, origin.lon0_deg, origin.h0_m)
    return 0

"""iu-tracks sensor add STORE NAME --homography H.txt"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from ..errors import UsageError
from ..ingest.pipeline import check_sensor_name
from ..ingest.sensors import GroundModel, HomographyModel, read_homography_file
from ..store import writer
from ._util import command_parser

log = logging.getLogger("iu_tracks")


def register(sub):
    p = command_parser(sub, "sensor", "manage the store's sensors and their models",
                       "iu-tracks sensor add /data/site1 cam1 --homography cam1_H.txt --size 1280x720")
    ss = p.add_subparsers(dest="action", metavar="ACTION", parser_class=type(p))
    a = ss.add_parser("add", help="add (or replace) a sensor and its model",
                      description="Add a sensor with its image -> ground model. Replaces a sensor of the same name.",
                      epilog="Example:\n  iu-tracks sensor add /data/site1 cam1 --homography cam1_H.txt",
                      formatter_class=p.formatter_class)
    a.add_argument("store", type=Path)
    a.add_argument("name", help="sensor name (the SENSOR of 'SENSOR:ID' track ids)")
    kind = a.add_mutually_exclusive_group(required=True)
    kind.add_argument("--homography", type=Path, metavar="H.txt",
                      help="3x3 matrix, image pixel -> LVCS ground (x east, y north), metres")
    kind.add_argument("--ground", action="store_true",
                      help="the sensor reports ground positions itself (LVCS metres or WGS84 lat/lon)")
    a.add_argument("--size", metavar="WxH", help="image size in pixels, e.g. 1280x720")
    a.add_argument("--front-px", metavar="U,V",
                   help="a pixel that sees the ground: fixes the homography's sign (default: the image "
                   "centre when --size is given, else pixel 0,0)")
    from ..cli import add_common

    add_common(a)
    return p


def _size(text):
    if text is None:
        return None, None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 1280x720") from None
    return w, h


def _front(text):
    try:
        u, v = (float(x) for x in text.split(","))
    except ValueError:
        raise UsageError(f"--front-px {text!r}: expected U,V in pixels, e.g. 640,600") from None
    return u, v


def run(args) -> int:
    if args.action != "add":
        raise UsageError("expected an action: iu-tracks sensor add STORE NAME --homography H.txt")
    name = check_sensor_name(args.name)
    w, h = _size(args.size)
    front = _front(args.front_px) if args.front_px else ((w / 2, h / 2) if w else None)
    if args.ground:
        model = GroundModel()
    else:
        model = HomographyModel(read_homography_file(args.homography), front)
    with writer(args.store) as con:
        con.execute("DELETE FROM sensors WHERE name = ?", [name])
        con.execute("INSERT INTO sensors VALUES (?, ?, ?, ?, ?, now())",
                    [name, model.kind, json.dumps(model.to_dict()), w, h])
    log.info("sensor %s: %s model%s", name, model.kind, f" from {args.homography}" if args.homography else "")
    return 0

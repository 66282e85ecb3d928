"""iu-tracks ingest STORE FILE --sensor NAME --format mot --fps FPS --start ISO8601"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from ..cli import EXIT_OK, EXIT_REJECTED
from ..ingest.pipeline import ingest_file
from ..ingest.readers import READERS, ReadOptions
from ._util import command_parser, parse_time_ns, progress

log = logging.getLogger("iu_tracks")
MAX_REJECTS_SHOWN = 100


def register(sub):
    p = command_parser(
        sub, "ingest", "ingest a tracker's output file into the store (one transaction)",
        "iu-tracks ingest /data/site1 cam1.txt --sensor cam1 --format mot --fps 10 --start 2026-06-01T14:00:00Z",
        description="Read, validate, georegister and store a file of tracks. Malformed rows are "
        "rejected with file:line: reason (exit status 3), the valid rows land. Re-ingesting a "
        "file adds nothing.")
    p.add_argument("store", type=Path)
    p.add_argument("files", type=Path, nargs="+", metavar="FILE")
    p.add_argument("--sensor", required=True, help="sensor the file comes from")
    p.add_argument("--format", required=True, choices=sorted(READERS), help="input format")
    p.add_argument("--fps", type=float, help="frame rate, frames per second")
    p.add_argument("--start", help="UTC time of the first frame (MOT frame 1, VIRAT frame 0), ISO 8601")
    p.add_argument("--class", dest="default_class", default="unknown",
                   help="class of tracks whose format has none (default: unknown)")
    return p


def run(args) -> int:
    opts = ReadOptions(fps=args.fps, start_ns=parse_time_ns(args.start) if args.start else None,
                       default_class=args.default_class)
    status = EXIT_OK
    for f in args.files:
        with progress(args, total=3, desc=f"ingest {f.name}", unit="step") as bar:
            r = ingest_file(args.store, f, args.sensor, args.format, opts, progress=bar)
        if r.already:
            log.info("%s: already ingested for sensor %s; nothing added", f, args.sensor)
            continue
        for msg in r.rejects[:MAX_REJECTS_SHOWN]:
            print(msg, file=sys.stderr)
        if len(r.rejects) > MAX_REJECTS_SHOWN:
            print(f"... and {len(r.rejects) - MAX_REJECTS_SHOWN} more", file=sys.stderr)
        log.info("%s: %d rows, %d written (%d tracks), %d rejected%s", f, r.n_rows, r.n_written,
                 r.n_tracks, r.n_rejected, f"; rejected rows listed in {r.reject_file}" if r.reject_file else "")
        if r.rejects:
            status = EXIT_REJECTED
    return status

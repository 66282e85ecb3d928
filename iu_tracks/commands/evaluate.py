"""iu-tracks evaluate STORE --truth FILE [--iou 0.5]"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from ..errors import UsageError
from ._util import command_parser

log = logging.getLogger("iu_tracks")


def register(sub):
    p = command_parser(
        sub, "evaluate", "precision / recall of the stored events against ground truth, per type",
        "iu-tracks evaluate /data/site1 --truth truth.csv --iou 0.5",
        description="Match the stored events one-to-one with a truth CSV (event_id (optional), type, t_start, "
        "t_end, track_a, track_b, object; ISO 8601 UTC times; the columns `iu-tracks events --format csv` "
        "writes) on type, actors and temporal IoU (point events within a tolerance), and print precision, "
        "recall and F1 per type with the misses and false alarms.")
    p.add_argument("store", type=Path, help="the store directory")
    p.add_argument("--truth", type=Path, required=True, help="truth CSV file")
    p.add_argument("--iou", type=float, default=0.5, help="smallest temporal IoU of a match (default 0.5)")
    p.add_argument("--point-tol", type=float, default=2.0, metavar="S",
                   help="largest time difference of matching point events, seconds (default 2)")
    p.add_argument("--types", default=None, help="comma-separated event types to evaluate (default: those in the truth)")
    p.add_argument("--list", type=int, default=20, metavar="N", help="misses / false alarms to list (default 20)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the report as JSON")
    return p


def run(args) -> int:
    from ..events.evaluate import evaluate, read_truth, stored_events
    from ..store import connect

    if not 0 < args.iou <= 1:
        raise UsageError(f"--iou {args.iou}: expected a number in (0, 1]")
    if args.point_tol < 0:
        raise UsageError(f"--point-tol {args.point_tol}: expected seconds >= 0")
    truth = read_truth(args.truth)
    con = connect(args.store, read_only=True)
    try:
        pred = stored_events(con)
    finally:
        con.close()
    types = [t.strip() for t in args.types.split(",") if t.strip()] if args.types else None
    report = evaluate(pred, truth, iou=args.iou, point_tol_s=args.point_tol, types=types)
    if not args.quiet:
        print(report.format(limit=args.list))
    if args.json:
        doc = {"iou": args.iou, "point_tol_s": args.point_tol, "per_type": report.per_type.to_dict("records"),
               "misses": report.misses.to_dict("records"), "false_alarms": report.false_alarms.to_dict("records")}
        args.json.write_text(json.dumps(doc, indent=1, default=str))
    return 0

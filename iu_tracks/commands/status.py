"""iu-tracks status STORE: per sensor, the last ingest, the extract watermark and lag; the last
runs and ingests (the ids `iu-tracks forget --ingest` takes)."""

from __future__ import annotations

import json
import sys
from datetime import datetime
from pathlib import Path

from ..timetext import iso_datetime
from ._util import command_parser


def register(sub):
    p = command_parser(sub, "status", "what the store holds and how far extraction has got",
                       "iu-tracks status /data/site1 --runs 10")
    p.add_argument("store", type=Path)
    p.add_argument("--runs", type=int, default=5, metavar="N", help="how many of the last runs to show (default 5)")
    p.add_argument("--ingests", action="store_true",
                   help="list every ingest the store holds (default: the last --runs N), with the id "
                   "`iu-tracks forget --ingest ID` takes")
    p.add_argument("--json", action="store_true", help="print the status as JSON")
    return p


def status(con, n_runs: int = 5, n_ingests: int | None = 5) -> dict:
    """Per sensor: tracks, observations, data extent, last ingest; `final_until` (events starting
    before it are final: the watermark), `extracted_until` (the data's end when the last extract
    ran: events after `final_until` up to it are provisional, re-derived by the next run) and
    `lag_s` (seconds of data not yet extracted at all: the data's end now minus extracted_until);
    the last runs; the last `n_ingests` ingests (None: all), newest first."""
    sensors = con.execute("""
        WITH obs AS (SELECT sensor, count(*) AS n_tracks, sum(n_obs) AS n_obs, min(t_start) AS data_from,
                            max(t_end) AS data_until FROM tracks GROUP BY sensor),
             ing AS (SELECT sensor, max(r.finished) AS last_ingest FROM ingests i JOIN runs r ON r.run_id = i.ingest_id
                     GROUP BY sensor)
        SELECT s.name, s.kind, coalesce(obs.n_tracks, 0), coalesce(obs.n_obs, 0), obs.data_from, obs.data_until,
               ing.last_ingest, w.covered_until, r.details
        FROM sensors s LEFT JOIN obs ON obs.sensor = s.name LEFT JOIN ing ON ing.sensor = s.name
        LEFT JOIN extract_watermarks w ON w.sensor = s.name LEFT JOIN runs r ON r.run_id = w.run_id
        ORDER BY s.name""").fetchall()
    runs = con.execute("""SELECT run_id, kind, started, finished, window_start, window_end, status
                          FROM runs ORDER BY started DESC NULLS LAST LIMIT ?""", [n_runs]).fetchall()
    ingests = con.execute("""SELECT i.ingest_id, i.sensor, i.file, i.format, r.finished, i.n_rows, i.n_valid,
                                    i.n_rejected FROM ingests i LEFT JOIN runs r ON r.run_id = i.ingest_id
                             ORDER BY r.finished DESC NULLS LAST, i.ingest_id DESC LIMIT ?""",
                          [n_ingests if n_ingests is not None else 2**62]).fetchall()
    iso = lambda t: None if t is None else iso_datetime(t)  # noqa: E731
    out = []
    for name, kind, n_tracks, n_obs, data_from, data_until, last_ingest, final, details in sensors:
        seen = json.loads(details).get("sensors", {}).get(name, {}).get("to") if details else None
        seen = None if seen is None else _dt(seen)
        lag = None if seen is None or data_until is None else max((data_until - seen).total_seconds(), 0.0)
        out.append(dict(name=name, kind=kind, tracks=n_tracks, observations=int(n_obs), data_from=iso(data_from),
                        data_until=iso(data_until), last_ingest=iso(last_ingest), final_until=iso(final),
                        extracted_until=iso(seen), lag_s=lag))
    return {
        "sensors": out,
        "runs": [dict(run_id=r[0], kind=r[1], started=iso(r[2]), finished=iso(r[3]), window_start=iso(r[4]),
                      window_end=iso(r[5]), status=r[6]) for r in runs],
        "ingests": [dict(ingest_id=r[0], sensor=r[1], file=r[2], format=r[3], finished=iso(r[4]), rows=r[5],
                         valid=r[6], rejected=r[7]) for r in ingests],
    }


def _dt(text: str) -> datetime:
    from ..queries import parse_timestamp  # the one reader of ISO time text

    return parse_timestamp(text, "status")


def _span(a: str, b: str) -> str:
    """The time from `a` to `b` in words: seconds under a minute (a short clip is not "0.0 minutes")."""
    s = (_dt(b) - _dt(a)).total_seconds()
    return f"{s:.0f} s" if s < 59.5 else f"{s / 60.0:.1f} minutes"


def _final(s: dict) -> str:
    if s["final_until"] is None:
        return "not extracted"
    if s["data_from"] is None:  # no tracks (any more: `forget` may have removed them all)
        return s["final_until"]
    return "none yet" if _dt(s["final_until"]) <= _dt(s["data_from"]) else s["final_until"]


def in_words(s: dict) -> str:
    """One sensor's extraction state as a sentence (`status` prints one per sensor)."""
    if s["data_until"] is None:
        return f"{s['name']}: no tracks yet"
    if s["final_until"] is None or s["extracted_until"] is None:
        return f"{s['name']}: not extracted yet (run iu-tracks extract)"
    final, seen = s["final_until"], s["extracted_until"]
    if _final(s) == "none yet":
        text = (f"{s['name']}: no events final yet; all {_span(s['data_from'], seen)} of data are "
                f"provisional and are re-derived by the next extract that has new data (an event is final once the data goes "
                f"{_span(final, seen)} past it)")
    else:
        text = (f"{s['name']}: events final up to {final}; the last {_span(final, seen)} are "
                "provisional and are re-derived by the next extract that has new data")
    if s["lag_s"]:
        text += f"; {s['lag_s']:.0f} s of data since {seen} not extracted yet"
    return text


def run(args) -> int:
    from ..store import connect

    con = connect(args.store)
    st = status(con, args.runs, None if args.ingests else args.runs)
    if args.json:  # final_until null where the text says "none yet": a watermark before the data
        sensors = [{**s, "final_until": None} if _final(s) == "none yet" else s for s in st["sensors"]]
        print(json.dumps({**st, "sensors": sensors}, indent=1))
        return 0
    w = sys.stdout.write
    w(f"{'sensor':<12}{'kind':<12}{'tracks':>8}{'obs':>10}  {'data until':<28}{'last ingest':<28}{'final until':<28}{'lag s':>8}\n")
    for s in st["sensors"]:
        lag = "-" if s["lag_s"] is None else f"{s['lag_s']:.0f}"
        w(f"{s['name']:<12}{s['kind']:<12}{s['tracks']:>8}{s['observations']:>10}  {s['data_until'] or '-':<28}"
          f"{s['last_ingest'] or '-':<28}{_final(s):<28}{lag:>8}\n")
    w("\n" + "".join(in_words(s) + "\n" for s in st["sensors"]))
    w("(lag: seconds of data after the last extract's end; final until: events starting before it are final)\n")
    w("\nlast runs:\n")
    for r in st["runs"]:
        window = f" window {r['window_start']} .. {r['window_end'] or 'open'}" if r["window_start"] else ""
        w(f"  {r['started'] or '-':<28} {r['kind']:<8} {r['status'] or '-':<8} {r['run_id']}{window}\n")
    w("\ningests:\n" if args.ingests else "\nlast ingests (all: --ingests):\n")
    for i in st["ingests"]:
        w(f"  {i['ingest_id']}  {i['sensor']:<12} {i['format']:<12} {i['valid']:>9} valid {i['rejected']:>7} rejected"
          f"  {i['file']}\n")
    return 0

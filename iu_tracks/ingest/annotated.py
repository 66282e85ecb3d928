"""Annotated events (VIRAT events + mapping) as rows of `events`: the ingest of an event format."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from .write import TS

if TYPE_CHECKING:
    from .pipeline import IngestResult
    from .readers import Parsed


def ingest_events(con, parsed: Parsed, sensor: str, path: Path, result: IngestResult) -> None:
    """Annotated events as rows of `events` (type VIRAT_<NAME>), members the mapped objects'
    tracks. Their `sensor` column is NULL: `extract` replaces the events it derives per sensor and
    window, and must not delete annotations."""
    df = parsed.rows
    result.n_valid = len(df)
    if df.empty:
        return
    members = [[f"{sensor}:{m}" for m in ms] for ms in df["members"]]
    ids = [event_id(sensor, path.name, sid, typ, int(t0)) for sid, typ, t0 in
           zip(df["source_id"], df["type"], df["t_start_ns"])]
    attrs = [json.dumps({"source": "virat", "sensor": sensor, "clip": path.name.split(".viratdata")[0],
                         "virat_event_id": int(sid), "virat_event_type": int(vt), "box_px": box,
                         "start_frame": int(sf), "end_frame": int(ef)})
             for sid, vt, box, sf, ef in zip(df["source_id"], df["virat_type"], df["box"], df["start_frame"],
                                             df["end_frame"])]
    table = pa.table({
        "event_id": pa.array(ids, pa.string()),
        "type": pa.array(df["type"].tolist(), pa.string()),
        "t_start": pa.array(df["t_start_ns"].to_numpy(np.int64) // 1000, pa.int64()).cast(TS),
        "t_end": pa.array(df["t_end_ns"].to_numpy(np.int64) // 1000, pa.int64()).cast(TS),
        "track_a": pa.array([m[0] if m else None for m in members], pa.string()),
        "track_b": pa.array([m[1] if len(m) > 1 else None for m in members], pa.string()),
        "members": pa.array(members, pa.list_(pa.string())),
        "attrs": pa.array(attrs, pa.string()),
    })
    con.register("iu_events", table)
    n = con.execute("SELECT count(*) FROM iu_events WHERE event_id NOT IN (SELECT event_id FROM events)").fetchone()[0]
    con.execute("""
        INSERT INTO events (event_id, type, t_start, t_end, track_a, track_b, object, members, attrs, score, sensor, run_id)
        SELECT event_id, type, t_start, t_end, track_a, track_b, NULL, members, attrs::JSON, NULL, NULL, ?
        FROM iu_events WHERE event_id NOT IN (SELECT event_id FROM events)""", [result.ingest_id])
    con.execute("""
        INSERT INTO event_members
        SELECT m.event_id, m.track_id, 'member', (m.ord - 1)::INTEGER
        FROM (SELECT event_id, unnest(members) AS track_id, generate_subscripts(members, 1) AS ord
              FROM iu_events) m JOIN iu_events e USING (event_id)
        WHERE e.event_id NOT IN (SELECT event_id FROM event_members)""")
    con.unregister("iu_events")
    result.n_events = int(n)
    result.n_written = int(n)


def event_id(sensor: str, clip: str, source_id, typ: str, t0_ns: int) -> str:
    key = f"annotation|{sensor}|{clip.split('.viratdata')[0]}|{source_id}|{typ}|{t0_ns}"
    return hashlib.sha1(key.encode()).hexdigest()[:16]

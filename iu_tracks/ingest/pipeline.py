"""Ingest one file: read and validate, georegister, derive motion, write in one transaction.

Rows already in the store (same track and time) are not written again, and a file whose content
was ingested before for the same sensor adds nothing: re-running an ingest is safe.
"""

from __future__ import annotations

import hashlib
import json
import logging
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from .. import geo
from ..errors import InputError, UsageError
from ..store import site as store_site
from ..store import writer
from . import motion
from .readers import ReadOptions, reader
from .sensors import sensor_model

log = logging.getLogger("iu_tracks")


@dataclass
class IngestResult:
    ingest_id: str
    file: Path
    n_rows: int = 0          # data rows in the file
    n_valid: int = 0         # rows that passed validation
    n_written: int = 0       # rows written (valid rows not already in the store)
    n_rejected: int = 0
    n_tracks: int = 0
    already: bool = False    # the same file was ingested before for this sensor
    rejects: list[str] = field(default_factory=list)
    reject_file: Path | None = None


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def new_run_id(kind: str) -> str:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return f"{kind}-{stamp}-{uuid.uuid4().hex[:8]}"


def ingest_file(store, path, sensor: str, fmt: str, opts: ReadOptions, command: str | None = None,
                progress=None) -> IngestResult:
    """Ingest `path` (format `fmt`) as observations of `sensor`; one transaction."""
    path = Path(path).resolve()
    store = Path(store).resolve()
    if not path.is_file():
        raise UsageError(f"input file {path} does not exist")
    rd = reader(fmt)
    result = IngestResult(ingest_id=new_run_id("ingest"), file=path)
    started = datetime.now(timezone.utc)
    digest = file_sha256(path)
    with writer(store, command) as con:
        if con.execute("SELECT count(*) FROM ingests WHERE sha256 = ? AND sensor = ?", [digest, sensor]).fetchone()[0]:
            result.already = True
            return result
        model = sensor_model(con, sensor)
        origin = store_site(con)
        parsed = rd.read(path, opts)
        rows = parsed.rows
        _reject_duplicates(rows, parsed.rejects)
        rows = rows[parsed.rejects.ok[rows["line"].to_numpy() - 1]]
        if progress:
            progress.update(1)
        obs = georegister(rows, sensor, model, origin, parsed.rejects)
        if progress:
            progress.update(1)
        result.n_rows = parsed.n_rows
        result.rejects = parsed.rejects.messages(path)
        result.n_rejected = len(result.rejects)
        result.n_valid = len(obs)
        obs = motion.add_motion(obs)
        result.n_written, result.n_tracks = _write(con, obs, result.ingest_id)
        if progress:
            progress.update(1)
        if result.rejects:
            result.reject_file = store / "rejects" / f"{result.ingest_id}.txt"
        con.execute(
            "INSERT INTO ingests VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            [result.ingest_id, str(path), digest, sensor, fmt, result.n_rows, result.n_valid,
             result.n_rejected, str(result.reject_file) if result.reject_file else None],
        )
        details = {"file": str(path), "sensor": sensor, "format": fmt, "rows": result.n_rows,
                   "valid": result.n_valid, "written": result.n_written, "rejected": result.n_rejected}
        con.execute(
            "INSERT INTO runs VALUES (?, 'ingest', ?, now(), NULL, NULL, NULL, ?, ?, ?)",
            [result.ingest_id, started, "partial" if result.rejects else "ok", command, json.dumps(details)],
        )
    if result.reject_file:
        # after the commit: the reject list describes a run that happened
        result.reject_file.parent.mkdir(exist_ok=True)
        result.reject_file.write_text("\n".join(result.rejects) + "\n")
    return result


def _reject_duplicates(rows: pd.DataFrame, rejects) -> None:
    """Two rows for one (track, time): a repeated identical row is rejected as a duplicate of
    the first; rows that disagree are all rejected, since which one is right cannot be known."""
    key = ["source_id", "t_ns"]
    dup = rows.duplicated(key, keep=False).to_numpy()
    if not dup.any():
        return
    d = rows[dup]
    value_cols = [c for c in rows.columns if c != "line"]
    first_line = d.groupby(key, sort=False)["line"].transform("min").to_numpy()
    n_variants = d.groupby(key, sort=False)[value_cols].transform("nunique").max(axis=1).to_numpy()
    when = d["frame"].map(lambda f: f"frame {f}") if "frame" in d else d["t_ns"].map(_iso_ns)
    bad = np.zeros(rejects.n, dtype=bool)
    reason = np.full(rejects.n, None, dtype=object)
    for ln, first, variants, sid, at in zip(d["line"], first_line, n_variants, d["source_id"], when):
        # only the duplicated rows: rare, and each needs its own message
        if variants > 1:
            bad[ln - 1] = True
            reason[ln - 1] = f"track {sid} has more than one differing row for {at} (see line {first}); none is kept"
        elif ln != first:
            bad[ln - 1] = True
            reason[ln - 1] = f"duplicate of line {first} (track {sid}, {at})"
    rejects.add(bad, reason)


def _iso_ns(t_ns: int) -> str:
    return str(np.datetime64(int(t_ns), "ns").astype("datetime64[us]")) + "Z"


def georegister(rows: pd.DataFrame, sensor: str, model, origin, rejects) -> pd.DataFrame:
    """Rows -> observations in LVCS and WGS84. Image boxes go through their foot point (bottom
    centre) and the sensor's model; ground rows carry LVCS metres (x_m, y_m[, z_m]) or WGS84
    (lat_deg, lon_deg[, h_m]). Rows whose point does not reach the ground are rejected."""
    n = len(rows)
    nan = np.full(n, np.nan)
    col = lambda c: rows[c].to_numpy(dtype=np.float64) if c in rows else nan  # noqa: E731
    u = v = nan
    if "box_left_px" in rows:
        u = col("box_left_px") + 0.5 * col("box_width_px")
        v = col("box_top_px") + col("box_height_px")
        xyz = model.image_to_ground(np.column_stack([u, v]), rows["t_ns"].to_numpy())
        what = lambda i: f"foot point ({u[i]:.1f}, {v[i]:.1f}) px does not reach the ground through sensor {sensor!r}'s model"  # noqa: E731
    elif "x_m" in rows:
        z = col("z_m") if "z_m" in rows else np.zeros(n)
        xyz = np.column_stack([col("x_m"), col("y_m"), z])
        what = lambda i: f"ground point ({xyz[i, 0]}, {xyz[i, 1]}) m is not finite"  # noqa: E731
    elif "lat_deg" in rows:
        h = col("h_m") if "h_m" in rows else np.full(n, origin.h0_m)
        llh_in = np.column_stack([col("lat_deg"), col("lon_deg"), h])
        xyz = geo.geodetic_to_lvcs(origin.lat0_deg, origin.lon0_deg, origin.h0_m).apply(llh_in)
        what = lambda i: f"lat/lon ({llh_in[i, 0]}, {llh_in[i, 1]}) does not convert to the site's LVCS"  # noqa: E731
    else:
        raise InputError("the reader produced neither image boxes nor ground positions")
    ok = np.isfinite(xyz).all(axis=1)
    if not ok.all():
        bad = np.flatnonzero(~ok)
        lines = rows["line"].to_numpy()[bad]
        reason = np.full(rejects.n, None, dtype=object)
        reason[lines - 1] = [what(i) for i in bad]  # the failing rows only
        mask = np.zeros(rejects.n, dtype=bool)
        mask[lines - 1] = True
        rejects.add(mask, reason)
    llh = geo.lvcs_to_geodetic(origin.lat0_deg, origin.lon0_deg, origin.h0_m).apply(xyz[ok])
    frame = rows["frame"].to_numpy()[ok] if "frame" in rows else np.full(int(ok.sum()), None)
    out = pd.DataFrame({
        "track_id": (sensor + ":") + rows["source_id"].astype(str).to_numpy(dtype=object)[ok],
        "sensor": sensor,
        "source_id": rows["source_id"].to_numpy()[ok],
        "class": rows["class"].to_numpy()[ok],
        "t_ns": rows["t_ns"].to_numpy()[ok],
        "frame": pd.array(frame, dtype="Int64"),
        "u_px": u[ok],
        "v_px": v[ok],
        "box_left_px": col("box_left_px")[ok],
        "box_top_px": col("box_top_px")[ok],
        "box_width_px": col("box_width_px")[ok],
        "box_height_px": col("box_height_px")[ok],
        "x_m": xyz[ok, 0], "y_m": xyz[ok, 1], "z_m": xyz[ok, 2],
        "lat_deg": llh[:, 0], "lon_deg": llh[:, 1], "h_m": llh[:, 2],
        "quality": col("quality")[ok],
    })
    return out.sort_values(["track_id", "t_ns"], kind="stable", ignore_index=True)


OBS_SQL_COLUMNS = """track_id, sensor, make_timestamptz(t_ns // 1000) AS t, frame, u_px, v_px,
    box_left_px, box_top_px, box_width_px, box_height_px, x_m, y_m, z_m, lat_deg, lon_deg, h_m,
    x_smooth_m, y_smooth_m, vx_mps, vy_mps, speed_mps, heading_deg, quality"""


def _write(con, obs: pd.DataFrame, ingest_id: str) -> tuple[int, int]:
    """Insert the observations not already in the store, ordered by time; refresh their tracks."""
    if obs.empty:
        return 0, 0
    con.register("new_obs", pa.Table.from_pandas(obs, preserve_index=False))
    t0, t1 = int(obs["t_ns"].min()) // 1000, int(obs["t_ns"].max()) // 1000
    sensor = obs["sensor"].iloc[0]
    con.execute(f"""
        CREATE OR REPLACE TEMP TABLE fresh AS
        SELECT {OBS_SQL_COLUMNS}, ? AS ingest_id, class, source_id FROM new_obs n
        WHERE NOT EXISTS (
            SELECT 1 FROM observations o
            WHERE o.sensor = ? AND o.t BETWEEN make_timestamptz(?) AND make_timestamptz(?)
              AND o.track_id = n.track_id AND o.t = make_timestamptz(n.t_ns // 1000))
    """, [ingest_id, sensor, t0, t1])
    con.unregister("new_obs")
    n = con.execute("SELECT count(*) FROM temp.fresh").fetchone()[0]
    if n == 0:
        return 0, 0
    con.execute("""INSERT INTO observations
        SELECT * EXCLUDE (class, source_id) FROM temp.fresh ORDER BY t""")
    con.execute("""
        CREATE OR REPLACE TEMP TABLE touched AS
        SELECT f.track_id, any_value(f.sensor) AS sensor, any_value(f.source_id) AS source_id,
               coalesce(any_value(k.class), mode(f.class)) AS class
        FROM temp.fresh f LEFT JOIN tracks k ON k.track_id = f.track_id
        GROUP BY f.track_id""")
    con.execute("DELETE FROM tracks WHERE track_id IN (SELECT track_id FROM temp.touched)")
    con.execute("""
        INSERT INTO tracks
        SELECT o.track_id, any_value(t.sensor), any_value(t.source_id), any_value(t.class),
               min(o.t), max(o.t), count(*), min(o.x_m), max(o.x_m), min(o.y_m), max(o.y_m),
               o.track_id, ?
        FROM observations o JOIN temp.touched t ON t.track_id = o.track_id
        GROUP BY o.track_id""", [ingest_id])
    n_tracks = con.execute("SELECT count(*) FROM temp.touched").fetchone()[0]
    con.execute("DROP TABLE temp.fresh")
    con.execute("DROP TABLE temp.touched")
    return int(n), int(n_tracks)


def check_sensor_name(name: str) -> str:
    if not name or ":" in name or "/" in name or name.strip() != name:
        raise InputError(f"sensor name {name!r}: expected a non-empty name without ':', '/' or surrounding spaces")
    return name

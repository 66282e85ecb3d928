"""A small store with planted answers for the SQL layer's tests, and checks of the scene itself.

The scene (times are seconds after T0 = 2026-03-02T08:00:00Z, positions LVCS metres, 1 Hz):

    cam1:1 person   s 0..100    x = -50 + s, y = 0          walks east through plaza and gate
    cam2:7 person   s 20..80    x = -49.5 + s, y = 0.3      the same mover seen by cam2 (0.583 m off)
    cam2:9 person   s 0..20     x = -10 + s, y = 8          crosses plaza's bounding box, its diamond only at |x| <= 2
    cam1:2 vehicle  s 0..40     x = 0, y = -100 + 5 s        drives north through plaza
    cam2:8 vehicle  s 0..300    (30, 30)                     parked in lot
    cam1:4..6 vehicles s 600..700, x = 200 + 8 (s - 600) - 20 k, y = -20   a column of three (k = 0, 1, 2)
    cam1:3 bicycle  s 3600..3660 x = 100 + 3 (s - 3600), y = 50

Objects: gate = square [10, 20] x [-5, 5]; lot = square [25, 40]^2; plaza = diamond |x| + |y| <= 10;
kiosk = the point (0, 30). Events are planted by hand (EVENTS below) in two extract runs, then run
extract-2 is re-extracted (its STOP replaced), so time travel has a "yesterday" to reproduce.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from iu_tracks.geo import lvcs_to_geodetic
from iu_tracks.store import Site, connect, init_store, writer

T0 = datetime(2026, 3, 2, 8, 0, 0, tzinfo=timezone.utc)
ORIGIN = Site(48.137, 11.575, 519.0)
INJECTION = "x'; DROP TABLE events; --"


def at(s: float) -> datetime:
    return T0 + timedelta(seconds=s)


# track -> (sensor, class, seconds, x(s), y(s), speed(s))
def _tracks():
    def lin(s0, s1):
        return np.arange(s0, s1 + 1, dtype=float)

    out = {}
    s = lin(0, 100)
    out["cam1:1"] = ("cam1", "person", s, -50 + s, 0 * s, 1.0 + 0.1 * ((s % 3) - 1))
    s = lin(20, 80)
    out["cam2:7"] = ("cam2", "person", s, -49.5 + s, 0 * s + 0.3, 0 * s + 1.0)
    s = lin(0, 20)
    out["cam2:9"] = ("cam2", "person", s, -10 + s, 0 * s + 8, 0 * s + 1.2)
    s = lin(0, 40)
    out["cam1:2"] = ("cam1", "vehicle", s, 0 * s, -100 + 5 * s, 0 * s + 5.0)
    s = lin(0, 300)
    out["cam2:8"] = ("cam2", "vehicle", s, 0 * s + 30, 0 * s + 30, 0 * s)
    for k, tid in enumerate(["cam1:4", "cam1:5", "cam1:6"]):
        s = lin(600, 700)
        out[tid] = ("cam1", "vehicle", s, 200 + 8 * (s - 600) - 20 * k, 0 * s - 20, 0 * s + 8.0)
    s = lin(3600, 3660)
    out["cam1:3"] = ("cam1", "bicycle", s, 100 + 3 * (s - 3600), 0 * s + 50, 0 * s + 3.0)
    return out


OBJECTS = {
    "gate": ("gate", "POLYGON ((10 -5, 20 -5, 20 5, 10 5, 10 -5))"),
    "lot": ("parking", "POLYGON ((25 25, 40 25, 40 40, 25 40, 25 25))"),
    "plaza": ("plaza", "POLYGON ((0 -10, 10 0, 0 10, -10 0, 0 -10))"),
    "kiosk": ("kiosk", "POINT (0 30)"),
}


def E(eid, type_, s0, s1, a, b=None, obj=None, members=None, run="extract-1", **attrs):
    return dict(event_id=eid, type=type_, t_start=at(s0), t_end=at(s1), track_a=a, track_b=b, object=obj,
                members=members if members is not None else [m for m in (a, b) if m], attrs=attrs, run_id=run)


EVENTS_RUN1 = [
    E("start-1", "START", 0, 0, "cam1:1"),
    E("end-1", "END", 100, 100, "cam1:1"),
    E("stop-lot", "STOP", 0, 300, "cam2:8", x_m=30.0, y_m=30.0, duration_s=300.0),
    E("stop-near-gate", "STOP", 3000, 3090, "cam1:2", x_m=22.0, y_m=0.0, duration_s=90.0),
    E("stop-short", "STOP", 3700, 3730, "cam1:3", x_m=15.0, y_m=0.0, duration_s=30.0),
    # the engine names the closest distance d_min_m; meet-3 uses the older name min_distance_m
    E("meet-1", "MEET", 50, 80, "cam1:1", "cam2:8", obj="lot", d_min_m=1.5, x_m=30.0, y_m=29.0, duration_s=30.0),
    E("meet-2", "MEET", 3610, 3640, "cam2:8", "cam1:3", d_min_m=2.5),
    E("meet-3", "MEET", 3000, 3050, "cam1:2", "cam1:1", min_distance_m=0.8),
    E("dwell-lot", "DWELL", 0, 300, "cam2:8", obj="lot"),
    E("dwell-gate-1", "DWELL", 60, 70, "cam1:1", obj="gate"),
    E("dwell-gate-2", "DWELL", 3700, 3730, "cam1:3", obj="gate"),
    E("dwell-gate-3", "DWELL", 3590, 3620, "cam1:2", obj="gate"),
    E("enter-gate", "ENTER", 60, 60, "cam1:1", obj="gate"),
    E("exit-gate", "EXIT", 70, 70, "cam1:1", obj="gate"),
    E("follow-1", "FOLLOW", 605, 695, "cam1:5", "cam1:4", lag_mean_s=2.5),
    E("follow-2", "FOLLOW", 610, 690, "cam1:6", "cam1:5", lag_mean_s=2.5),
    E("follow-3", "FOLLOW", 0, 10, "cam1:2", "cam1:1", lag_mean_s=4.0),
    E("follow-4", "FOLLOW", 800, 820, "cam1:6", "cam1:5", lag_mean_s=3.0),
    E("convoy-1", "CONVOY", 610, 690, "cam1:4", members=["cam1:4", "cam1:5", "cam1:6"]),
    E("speed-1", "SPEED_CHANGE", 20, 20, "cam1:2"),
]
# run 2, as first extracted and as re-extracted later (its STOP changed; the TURN kept)
EVENTS_RUN2_FIRST = [
    E("stop-late", "STOP", 7300, 7500, "cam1:1", run="extract-2", x_m=15.0, y_m=8.0, duration_s=200.0),
    E(INJECTION, "TURN", 3630, 3630, "cam1:3", run="extract-2", angle_deg=80.0),
]
EVENTS_RUN2_AGAIN = [
    E("stop-late-2", "STOP", 7300, 7460, "cam1:1", run="extract-2", x_m=15.0, y_m=9.0, duration_s=160.0),
    E(INJECTION, "TURN", 3630, 3630, "cam1:3", run="extract-2", angle_deg=80.0),
]
EVENTS = EVENTS_RUN1 + EVENTS_RUN2_AGAIN  # the store's latest state


@dataclass
class Scene:
    store: Path
    obs: pd.DataFrame  # every observation as planted (t as datetime, lat/lon computed)
    tracks: pd.DataFrame
    chips: pd.DataFrame  # track_id, t, image (bytes), width_px, height_px
    snapshots: dict = field(default_factory=dict)  # 'run1', 'run2_first', 'run2_again' -> snapshot id
    events: list = field(default_factory=lambda: list(EVENTS))


def _chip(k: int, s: float) -> bytes:
    img = np.zeros((32, 16, 3), np.uint8)
    img[:, :] = ((37 * k) % 256, (91 * k) % 256, int(s) % 256)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def _events_frame(events) -> pd.DataFrame:
    df = pd.DataFrame(events)
    df["attrs"] = [json.dumps(a) if a else None for a in df["attrs"]]
    df["score"] = 0.9
    df["sensor"] = [a.split(":")[0] for a in df["track_a"]]
    return df


def _insert_events(con, events) -> None:
    df = _events_frame(events)
    con.register("ev_df", df)
    con.execute(
        "INSERT INTO events BY NAME SELECT event_id, type, t_start, t_end, track_a, track_b, object, "
        "members, CAST(attrs AS JSON) AS attrs, score, sensor, run_id FROM ev_df"
    )
    con.execute(
        "INSERT INTO event_members SELECT event_id, unnest(members) AS track_id, 'member' AS role, "
        "unnest(range(1, len(members) + 1))::INTEGER AS ord FROM ev_df"
    )
    con.unregister("ev_df")


def _mark(con, label: str) -> None:
    """Label the transaction's snapshot, to find its id afterwards."""
    con.execute("CALL ducklake_set_commit_message('lake', 'tests', $m)", {"m": label})


def build_scene(path: Path) -> Scene:
    store = init_store(path, ORIGIN)
    to_geo = lvcs_to_geodetic(ORIGIN.lat0_deg, ORIGIN.lon0_deg, ORIGIN.h0_m)
    rows, trows, crows = [], [], []
    for k, (tid, (sensor, cls, s, x, y, v)) in enumerate(_tracks().items()):
        geo = to_geo.apply(np.column_stack([x, y, np.zeros_like(x)]))
        t = [at(si) for si in s]
        rows.append(pd.DataFrame(dict(
            track_id=tid, sensor=sensor, t=t, frame=(s + 1).astype(np.int64), x_m=x, y_m=y, z_m=0.0,
            lat_deg=geo[:, 0], lon_deg=geo[:, 1], h_m=geo[:, 2], x_smooth_m=x, y_smooth_m=y,
            speed_mps=v, ingest_id="ingest-1")))
        trows.append(dict(track_id=tid, sensor=sensor, source_id=tid.split(":")[1], **{"class": cls},
                          t_start=t[0], t_end=t[-1], n_obs=len(s), x_min_m=x.min(), x_max_m=x.max(),
                          y_min_m=y.min(), y_max_m=y.max(), linked_id=tid, ingest_id="ingest-1"))
        for si in s[(s % 10) == 0]:
            crows.append(dict(track_id=tid, t=at(si), sensor=sensor, format="jpeg", width_px=16, height_px=32,
                              image=_chip(k, si)))
    obs, tracks, chips = pd.concat(rows, ignore_index=True), pd.DataFrame(trows), pd.DataFrame(crows)

    with writer(store, "test scene: ingest and extract-1") as con:
        con.execute("INSERT INTO sensors (name, kind, added) VALUES ('cam1', 'homography', now()), ('cam2', 'homography', now())")
        for name, (kind, wkt) in OBJECTS.items():
            con.execute(
                "INSERT INTO objects (name, kind, geometry) VALUES ($n, $k, ST_GeomFromText($w))",
                {"n": name, "k": kind, "w": wkt},
            )
        for frame, table in ((obs, "observations"), (tracks, "tracks"), (chips, "chips")):
            con.register("df", frame)
            con.execute(f"INSERT INTO {table} BY NAME SELECT * FROM df")
            con.unregister("df")
        con.execute("INSERT INTO runs (run_id, kind, started, finished, status) VALUES "
                    "('ingest-1', 'ingest', TIMESTAMPTZ '2026-03-02 12:00:00+00', TIMESTAMPTZ '2026-03-02 12:01:00+00', 'ok')")
        _insert_events(con, EVENTS_RUN1)
        _mark(con, "run1")
        con.execute("INSERT INTO runs (run_id, kind, started, finished, status) VALUES "
                    "('extract-1', 'extract', TIMESTAMPTZ '2026-03-02 13:00:00+00', TIMESTAMPTZ '2026-03-02 13:05:00+00', 'ok')")
    with writer(store, "test scene: extract-2") as con:
        _insert_events(con, EVENTS_RUN2_FIRST)
        _mark(con, "run2_first")
        con.execute("INSERT INTO runs (run_id, kind, started, finished, status) VALUES "
                    "('extract-2', 'extract', TIMESTAMPTZ '2026-03-02 14:00:00+00', TIMESTAMPTZ '2026-03-02 14:05:00+00', 'ok')")
    with writer(store, "test scene: re-extract-2") as con:
        con.execute("DELETE FROM event_members WHERE event_id IN (SELECT event_id FROM events WHERE run_id = 'extract-2')")
        con.execute("DELETE FROM events WHERE run_id = 'extract-2'")
        _insert_events(con, EVENTS_RUN2_AGAIN)
        _mark(con, "run2_again")
    con = connect(store)
    try:
        snaps = dict(con.execute(
            "SELECT commit_message, snapshot_id FROM ducklake_snapshots('lake') WHERE commit_message IS NOT NULL").fetchall())
    finally:
        con.close()
    return Scene(store, obs, tracks, chips, snaps)


_CACHE: dict = {}


def scene_for(tmp_path_factory) -> Scene:
    """The scene, built once per test session (it is only ever read)."""
    if "scene" not in _CACHE:
        _CACHE["scene"] = build_scene(tmp_path_factory.mktemp("scene") / "store")
    return _CACHE["scene"]


@pytest.fixture(scope="session")
def scene(tmp_path_factory) -> Scene:
    return scene_for(tmp_path_factory)


# ---- the scene is what it says -----------------------------------------------------------------

def test_scene_store_holds_what_was_planted(scene):
    con = connect(scene.store)
    try:
        n_obs, n_tracks, n_chips = con.execute(
            "SELECT (SELECT count(*) FROM observations), (SELECT count(*) FROM tracks), (SELECT count(*) FROM chips)"
        ).fetchone()
        events = {r[0]: r[1] for r in con.execute("SELECT event_id, type FROM events").fetchall()}
    finally:
        con.close()
    assert (n_obs, n_tracks, n_chips) == (len(scene.obs), len(scene.tracks), len(scene.chips))
    assert events == {e["event_id"]: e["type"] for e in EVENTS}
    assert "stop-late" not in events and INJECTION in events


def test_scene_snapshots_are_in_order(scene):
    s = scene.snapshots
    assert s["run1"] < s["run2_first"] < s["run2_again"]

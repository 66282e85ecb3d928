"""Stores for the replay tests, built from the real data beside the repo (read in place), and
checks of the builders themselves.

Until the ingest lands these builders write the contract tables directly (vectorised: one Arrow
frame per table). VIRAT gives camera boxes with a published homography and annotated events;
the Liverpool bus GPS gives an asynchronous ground tracker. Chips and backgrounds are generated
images (the real video is not in the snapshot).
"""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from helpers import SHARED_DATA as SHARED

from iu_tracks.geo import homography, lvcs_to_geodetic
from iu_tracks.store import Site, connect, init_store, writer

VIRAT = SHARED / "virat"
VIRAT_CLIP = "VIRAT_S_010003_01_000111_000137"
VIRAT_FPS = 23.976
VIRAT_SIZE = (1280, 720)
T0_NS = int(np.datetime64("2026-01-02T03:04:05", "ns").astype(np.int64))
SITE = Site(42.8654, -73.7708, 80.0)
VIRAT_CLASSES = {1: "person", 2: "car", 3: "vehicle", 4: "object", 5: "bicycle"}


def need_data(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"the shared data {path} is not beside the repo")
    return path


def _insert(con, table: str, frame: pd.DataFrame, casts: dict[str, str] | None = None) -> None:
    """INSERT a pandas frame by column name; `*_ns` int64 columns become TIMESTAMPTZ columns of
    the name without `_ns` (whole microseconds); `casts` maps a column to a SQL expression over f."""
    frame = frame.copy()
    for c in [c for c in frame.columns if c.endswith("_ns")]:
        frame[c[:-3]] = pd.to_datetime(frame.pop(c), utc=True, unit="ns")
    con.register("_f", frame)
    cols = list(frame.columns)
    exprs = [(casts or {}).get(c, f'f."{c}"') for c in cols]
    quoted = ", ".join(f'"{c}"' for c in cols)
    con.execute(f"INSERT INTO {table} ({quoted}) SELECT {', '.join(exprs)} FROM _f f")
    con.unregister("_f")


def virat_observations() -> pd.DataFrame:
    """The VIRAT clip's object boxes, georegistered through the scene's homography (foot point)."""
    path = need_data(VIRAT / "annotations" / f"{VIRAT_CLIP}.viratdata.objects.txt")
    raw = pd.read_csv(path, sep=r"\s+", header=None,
                      names=["oid", "duration", "frame", "left", "top", "w", "h", "type"])
    H = np.loadtxt(VIRAT / "homography" / "VIRAT_0100_homography_img2world.txt", delimiter=",")
    u = raw["left"].to_numpy(float) + raw["w"].to_numpy(float) / 2
    v = raw["top"].to_numpy(float) + raw["h"].to_numpy(float)
    xy = homography(H, front_px=(0.0, 0.0)).apply(np.column_stack([u, v]))
    llh = lvcs_to_geodetic(SITE.lat0_deg, SITE.lon0_deg, SITE.h0_m).apply(np.column_stack([xy, np.zeros(len(xy))]))
    t_ns = T0_NS + np.round(raw["frame"].to_numpy() / VIRAT_FPS * 1e9 / 1000).astype(np.int64) * 1000
    return pd.DataFrame({
        "track_id": "virat:" + raw["oid"].astype(str),
        "sensor": "virat",
        "t_ns": t_ns,
        "frame": raw["frame"].astype(np.int64),
        "u_px": u, "v_px": v,
        "box_left_px": raw["left"].astype(float), "box_top_px": raw["top"].astype(float),
        "box_width_px": raw["w"].astype(float), "box_height_px": raw["h"].astype(float),
        "x_m": xy[:, 0], "y_m": xy[:, 1], "z_m": 0.0,
        "lat_deg": llh[:, 0], "lon_deg": llh[:, 1], "h_m": llh[:, 2],
        "class": raw["type"].map(VIRAT_CLASSES).fillna("unknown"),
    }).sort_values(["t_ns", "track_id"], kind="stable").reset_index(drop=True)


def _tracks_sql(con, obs: pd.DataFrame) -> None:
    """The tracks table aggregated from the observations frame (with its class column)."""
    con.register("_obs", obs.assign(t=pd.to_datetime(obs["t_ns"], utc=True, unit="ns")))
    con.execute(
        "INSERT INTO tracks (track_id, sensor, source_id, class, t_start, t_end, n_obs, x_min_m, x_max_m, y_min_m, y_max_m, linked_id) "
        "SELECT track_id, any_value(sensor), split_part(track_id, ':', 2), any_value(class), min(t), max(t), count(*), "
        "min(x_m), max(x_m), min(y_m), max(y_m), track_id FROM _obs GROUP BY track_id"
    )
    con.unregister("_obs")


def _jpeg(img: np.ndarray, fmt: str = ".jpg") -> bytes:
    ok, buf = cv2.imencode(fmt, img)
    assert ok
    return buf.tobytes()


def background_image(w: int, h: int) -> bytes:
    """A generated 'empty scene': a gradient with a grid, JPEG."""
    gx = np.linspace(40, 200, w, dtype=np.float32)[None, :]
    gy = np.linspace(30, 120, h, dtype=np.float32)[:, None]
    img = np.stack([gx + 0 * gy, 0 * gx + gy, (gx + gy) / 2], axis=-1).astype(np.uint8)
    img[::80, :, :] = 255
    img[:, ::80, :] = 255
    return _jpeg(img)


CHIP_PX = (32, 64)


def virat_chips(obs: pd.DataFrame, every: int = 12, webp_track: str | None = None, size=CHIP_PX) -> pd.DataFrame:
    """A chip every `every` frames of each track: a small image of the track's colour, JPEG at
    `size` (w, h), or at half the box size if size is None; WebP for `webp_track`. Test data
    generation, one encode per chip."""
    sub = obs[obs["frame"] % every == 0]
    rows = []
    for r in sub.itertuples(index=False):  # test data only: the replay itself never loops like this
        cw, ch = size or (max(int(r.box_width_px) // 2, 4), max(int(r.box_height_px) // 2, 4))
        seed = zlib.crc32(r.track_id.encode()) % 255  # stable across runs (str hash is salted)
        img = np.full((ch, cw, 3), (seed, 255 - seed, (seed * 7) % 255), dtype=np.uint8)
        img[: ch // 3, :, :] = 250
        fmt = "webp" if r.track_id == webp_track else "jpeg"
        data = _jpeg(img, ".webp" if fmt == "webp" else ".jpg")
        rows.append((r.track_id, r.t_ns, r.sensor, fmt, cw, ch, data))
    return pd.DataFrame(rows, columns=["track_id", "t_ns", "sensor", "format", "width_px", "height_px", "image"])


def virat_events(obs: pd.DataFrame) -> pd.DataFrame:
    """VIRAT's annotated events (entering / exiting facility, carrying...) as store events."""
    path = VIRAT / "annotations" / f"{VIRAT_CLIP}.viratdata.mapping.txt"
    kinds = {11: "ENTER", 12: "EXIT", 9: "CARRY", 10: "RUN", 7: "GESTURE", 5: "GET_IN", 6: "GET_OUT"}
    rows = []
    for line in path.read_text().splitlines():
        f = line.split()
        if len(f) < 7:
            continue
        eid, etype, start, end = int(f[0]), int(f[1]), int(f[3]), int(f[4])
        actors = [f"virat:{i}" for i, flag in enumerate(f[6:]) if flag == "1"]
        rows.append({
            "event_id": f"virat-{eid}", "type": kinds.get(etype, f"VIRAT{etype}"),
            "t_start_ns": T0_NS + int(round(start / VIRAT_FPS * 1e6)) * 1000,
            "t_end_ns": T0_NS + int(round(end / VIRAT_FPS * 1e6)) * 1000,
            "track_a": actors[0] if actors else None, "track_b": actors[1] if len(actors) > 1 else None,
            "object": "facility" if etype in (11, 12) else None, "members": actors,
            "attrs": json.dumps({"virat_type": etype, "frames": [start, end]}), "score": 1.0, "sensor": "virat",
            "run_id": "test",
        })
    # and one point event (t_start = t_end) for the timeline's minimum bar
    first = obs.iloc[0]
    rows.append({"event_id": "start-0", "type": "START", "t_start_ns": int(first.t_ns), "t_end_ns": int(first.t_ns),
                 "track_a": first.track_id, "track_b": None, "object": None, "members": [first.track_id],
                 "attrs": "{}", "score": 1.0, "sensor": "virat", "run_id": "test"})
    return pd.DataFrame(rows)


def build_virat_store(path: Path, *, chips: bool = True, background: bool = True, objects: bool = True,
                      second_camera: bool = True, chip_size=CHIP_PX) -> dict:
    """A store of the VIRAT clip (sensor 'virat', 1280x720 with a homography) and, optionally, the
    TUD-Stadtmitte ground truth as a second camera 'tud' without a background or a model."""
    init_store(path, SITE)
    obs = virat_observations()
    H = np.loadtxt(VIRAT / "homography" / "VIRAT_0100_homography_img2world.txt", delimiter=",")
    info: dict = {"obs": obs}
    with writer(path, "test") as con:
        con.execute("INSERT INTO sensors VALUES ('virat', 'homography', ?, 1280, 720, now())",
                    [json.dumps({"kind": "homography", "H": H.tolist(), "front_px": [0.0, 0.0]})])
        all_obs = obs
        if second_camera:
            tud = tud_observations()
            con.execute("INSERT INTO sensors VALUES ('tud', NULL, NULL, 640, 480, now())")
            all_obs = pd.concat([obs, tud], ignore_index=True)
            info["tud"] = tud
        _insert(con, "observations", all_obs.drop(columns=["class"]))
        _tracks_sql(con, all_obs)
        if background:
            con.execute("INSERT INTO backgrounds VALUES ('virat', 'jpeg', 1280, 720, ?, NULL, NULL)", [background_image(*VIRAT_SIZE)])
        if chips:
            ch = virat_chips(obs, webp_track="virat:0", size=chip_size)
            _insert(con, "chips", ch)
            info["chips"] = ch
        if objects:
            insert_objects(con, obs)
        ev = virat_events(obs)
        _insert(con, "events", ev, {"attrs": "CAST(f.attrs AS JSON)"})
        info["events"] = ev
    return info


def tud_observations() -> pd.DataFrame:
    """TUD-Stadtmitte ground truth (MOT): boxes and ground metres, frames 1-based at 25 fps."""
    path = need_data(SHARED / "motchallenge-tud" / "TUD-Stadtmitte" / "gt.txt")
    raw = pd.read_csv(path, header=None, names=["frame", "id", "left", "top", "w", "h", "conf", "x", "y", "z"])
    to_geo = lvcs_to_geodetic(SITE.lat0_deg, SITE.lon0_deg, SITE.h0_m)
    xy = np.column_stack([raw["x"].to_numpy(float) + 40.0, raw["y"].to_numpy(float) - 30.0])
    llh = to_geo.apply(np.column_stack([xy, np.zeros(len(xy))]))
    t_ns = T0_NS + ((raw["frame"].to_numpy() - 1) * 40_000_000).astype(np.int64)
    return pd.DataFrame({
        "track_id": "tud:" + raw["id"].astype(str), "sensor": "tud", "t_ns": t_ns, "frame": raw["frame"].astype(np.int64),
        "u_px": raw["left"] + raw["w"] / 2, "v_px": raw["top"] + raw["h"],
        "box_left_px": raw["left"].astype(float), "box_top_px": raw["top"].astype(float),
        "box_width_px": raw["w"].astype(float), "box_height_px": raw["h"].astype(float),
        "x_m": xy[:, 0], "y_m": xy[:, 1], "z_m": 0.0, "lat_deg": llh[:, 0], "lon_deg": llh[:, 1], "h_m": llh[:, 2],
        "class": "person",
    }).sort_values(["t_ns", "track_id"], kind="stable").reset_index(drop=True)


def insert_objects(con, obs: pd.DataFrame) -> None:
    """Two site objects around the movers: an area (polygon with a hole) and a point."""
    import shapely

    x0, x1 = obs["x_m"].quantile(0.2), obs["x_m"].quantile(0.6)
    y0, y1 = obs["y_m"].quantile(0.2), obs["y_m"].quantile(0.6)
    area = shapely.Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)],
                           holes=[[(x0 + 1, y0 + 1), (x0 + 2, y0 + 1), (x0 + 2, y0 + 2)]])
    door = shapely.Point(obs["x_m"].median(), obs["y_m"].median())
    to_geo = lvcs_to_geodetic(SITE.lat0_deg, SITE.lon0_deg, SITE.h0_m)

    def lonlat(xy):
        llh = to_geo.apply(np.column_stack([xy, np.zeros(len(xy))]))
        return llh[:, [1, 0]]

    geoms = [area, door]
    geoms84 = [shapely.transform(g, lonlat) for g in geoms]
    frame = pd.DataFrame({"name": ["lot", "facility"], "kind": ["area", "door"],
                          "wkb": [shapely.to_wkb(g) for g in geoms], "wkb84": [shapely.to_wkb(g) for g in geoms84],
                          "geojson": [shapely.to_geojson(g) for g in geoms84]})
    con.register("_o", frame)
    con.execute("INSERT INTO objects (name, kind, geometry, geometry_wgs84, geojson, properties) "
                "SELECT name, kind, ST_GeomFromWKB(wkb), ST_GeomFromWKB(wkb84), geojson, '{}'::JSON FROM _o")
    con.unregister("_o")


def build_bus_store(path: Path, drone: bool = False):
    """Liverpool route 14 bus GPS (an asynchronous ground tracker, no boxes, no frames); with
    `drone`, also a moving camera over the site (add_moving_camera). Returns the bus observations
    (and the drone's, with drone)."""
    src = need_data(SHARED / "bods-liverpool-bus" / "route14_outbound.csv")
    raw = pd.read_csv(src)
    raw = raw.drop_duplicates(["vehicle_id", "timestamp"])
    lat0, lon0 = float(raw["latitude"].median()), float(raw["longitude"].median())
    init_store(path, Site(lat0, lon0, 30.0))
    from iu_tracks.geo import geodetic_to_lvcs

    llh = np.column_stack([raw["latitude"].to_numpy(float), raw["longitude"].to_numpy(float), np.full(len(raw), 30.0)])
    xyz = geodetic_to_lvcs(lat0, lon0, 30.0).apply(llh)
    t_ns = pd.to_datetime(raw["timestamp"], utc=True).dt.as_unit("ns").astype("int64").to_numpy()
    obs = pd.DataFrame({
        "track_id": "bus:" + raw["vehicle_id"].astype(str), "sensor": "bus", "t_ns": t_ns,
        "x_m": xyz[:, 0], "y_m": xyz[:, 1], "z_m": xyz[:, 2], "lat_deg": llh[:, 0], "lon_deg": llh[:, 1], "h_m": 30.0,
        "class": "bus",
    }).sort_values(["t_ns", "track_id"], kind="stable").reset_index(drop=True)
    with writer(path, "test") as con:
        con.execute("INSERT INTO sensors VALUES ('bus', 'ground', NULL, NULL, NULL, now())")
        _insert(con, "observations", obs.drop(columns=["class"]))
        _tracks_sql(con, obs)
        flying = add_moving_camera(con, int(obs["t_ns"].min())) if drone else None
    return (obs, flying) if drone else obs


def read_back(store) -> tuple[pd.DataFrame, dict]:
    """The store's observations with their track's class, and a few totals, read back through
    DuckDB (one connection: opening a store costs seconds)."""
    con = connect(store)
    try:
        obs = con.execute(
            "SELECT o.track_id, o.sensor, COALESCE(t.class, 'unknown') AS class, epoch_ns(o.t) AS t_ns, o.frame, "
            "o.box_left_px, o.box_top_px, o.box_width_px, o.box_height_px, o.x_m, o.y_m, o.lat_deg, o.lon_deg "
            "FROM observations o LEFT JOIN tracks t USING (track_id) ORDER BY o.t, o.track_id").df()
        totals = {
            "track_n_obs": con.execute("SELECT sum(n_obs) FROM tracks").fetchone()[0],
            "chips": con.execute("SELECT count(*) FROM chips").fetchone()[0],
            "event_types": {r[0] for r in con.execute("SELECT type FROM events").fetchall()},
        }
        return obs, totals
    finally:
        con.close()


@pytest.fixture(scope="module")
def virat(tmp_path_factory):
    """(store, builder info, the store's observations read back); import it into a test module."""
    path = tmp_path_factory.mktemp("virat") / "store"
    info = build_virat_store(path)
    obs, info["store_totals"] = read_back(path)
    return path, info, obs


def add_moving_camera(con, t0_ns: int, duration_s: int = 120) -> dict:
    """A nadir drone camera ('drone', a moving_camera model from iu_tracks.geo) flying east at
    50 m over the site's origin, poses every 10 s, with two tracks seen every second: boxes whose
    foot points go through the model at their own instant."""
    from iu_tracks.geo import MovingCameraSensor, PoseSeries

    t_pose = t0_ns + np.arange(0, duration_s + 1, 10, dtype=np.int64) * 10**9
    centres = np.column_stack([-60.0 + 1.0 * (t_pose - t0_ns) / 1e9, np.zeros(len(t_pose)), np.full(len(t_pose), 50.0)])
    R = np.tile(np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]), (len(t_pose), 1, 1))  # looking straight down
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    model = MovingCameraSensor(K, np.zeros(5), PoseSeries.from_matrices(t_pose, centres, R), 0.0, (640, 480))
    t = t0_ns + np.arange(0, duration_s, 1, dtype=np.int64) * 10**9
    rows = []
    for k, (u0, v0) in enumerate([(200.0, 300.0), (420.0, 150.0)]):  # two tracks
        u = u0 + np.arange(len(t)) * 0.5
        v = np.full(len(t), v0)
        xyz = model.image_to_ground(np.column_stack([u, v]), t)
        rows.append(pd.DataFrame({"track_id": f"drone:{k}", "sensor": "drone", "t_ns": t, "frame": np.arange(len(t)),
                                  "box_left_px": u - 10, "box_top_px": v - 40, "box_width_px": 20.0, "box_height_px": 40.0,
                                  "x_m": xyz[:, 0], "y_m": xyz[:, 1], "class": "vehicle"}))
    obs = pd.concat(rows, ignore_index=True).sort_values(["t_ns", "track_id"]).reset_index(drop=True)
    con.execute("INSERT INTO sensors VALUES ('drone', 'moving_camera', ?, 640, 480, now())", [json.dumps(model.to_dict())])
    _insert(con, "observations", obs.drop(columns=["class"]))
    _tracks_sql(con, obs)
    return {"obs": obs, "t_pose": t_pose, "centres": centres}


# -- the builders themselves ----------------------------------------------------------------

def test_virat_georegistration_is_the_published_homography():
    obs = virat_observations()
    H = np.loadtxt(VIRAT / "homography" / "VIRAT_0100_homography_img2world.txt", delimiter=",")
    # an independent evaluation of H at three foot points (sign-free: the ratio)
    uv1 = np.column_stack([obs["u_px"], obs["v_px"], np.ones(len(obs))])[:3]
    w = uv1 @ H.T
    np.testing.assert_allclose(obs[["x_m", "y_m"]].to_numpy()[:3], w[:, :2] / w[:, 2:], rtol=1e-9)
    # walking people move ~1 m/s in this frame (the SOURCE note says the units fit metres)
    p = obs[obs["track_id"] == obs["track_id"].iloc[0]]
    speed = np.hypot(np.diff(p["x_m"]), np.diff(p["y_m"])) / (np.diff(p["t_ns"]) / 1e9)
    assert 0.05 < np.median(speed[np.isfinite(speed)]) < 5

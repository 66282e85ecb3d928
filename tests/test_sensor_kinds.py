"""Ingest through every sensor kind, end to end on the real command line.

For each kind (homography; frame camera with distortion; an airborne camera orbiting the site with a
pose per frame; an RPC sensor), over the plane z = 0 and (cameras, RPC) over a terrain: movers on
the ground are projected to pixels by the geo model itself at their observation times, written as
MOT boxes whose foot point is that pixel, the model is written in its documented file format, and
`init` / `sensor add` / `ingest` must give back the ground truth (x, y, z and lat/lon). One row per
file has a foot point that cannot reach the ground: ingest exits 3, names that row as
`file:line: reason` on stderr, and lands every other row.

The cases share two stores (one sensor each), worked on in parallel (see the `runs` fixture).
"""

from __future__ import annotations

import json
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli
from scipy.spatial.transform import Rotation

from iu_tracks import geo
from iu_tracks.store import connect

ORIGIN = (49.8728, 8.6512, 150.0)  # lat_deg, lon_deg, h_m
START = "2026-06-01T14:00:00.000250Z"  # a start that is not on a whole second
START_NS = int(np.datetime64(START.rstrip("Z"), "ns").astype(np.int64))
FPS = 10.0
N_FRAMES = 50
N_TRACKS = 4
TOL_M = 1e-3
SIZE = (1280, 720)
BAD_ID, BAD_FRAME = 99, 7  # the one row per file whose foot point cannot reach the ground
SEED = 20260601


def frame_t_ns(frame: np.ndarray) -> np.ndarray:
    """MOT frame f at START + (f - 1) / FPS, rounded to whole microseconds (the store's resolution)."""
    us = np.rint((np.asarray(frame) - 1) * (1e6 / FPS)).astype(np.int64)
    return START_NS + us * 1000


def look_at(centre, target) -> np.ndarray:
    """World -> camera rotation (OpenCV axes: x right, y down, z forward) looking from centre at target."""
    z = np.asarray(target, float) - np.asarray(centre, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.vstack([x, np.cross(z, x), z])


# --- terrain: heights at nodes, their bilinear surface computed here, independently --------------

@dataclass
class Dem:
    heights: np.ndarray  # as stored in dem.npy, NODATA where there is no height
    x0: float
    y0: float
    dx: float
    dy: float

    NODATA = -9999.0

    def placement(self) -> dict:
        return {"x0_m": self.x0, "y0_m": self.y0, "dx_m": self.dx, "dy_m": self.dy, "nodata": self.NODATA}

    def terrain(self) -> geo.Terrain:
        return geo.Terrain(np.where(self.heights == self.NODATA, np.nan, self.heights), self.x0, self.y0, self.dx, self.dy)

    def bilinear(self, xy: np.ndarray) -> np.ndarray:
        """Height of the bilinear patch through the four nodes around each point (node (i, j) at
        x0 + j dx, y0 + i dy; works for dy < 0 since the patch is bilinear in node indices too)."""
        gx = (xy[:, 0] - self.x0) / self.dx
        gy = (xy[:, 1] - self.y0) / self.dy
        j, i = np.floor(gx).astype(int), np.floor(gy).astype(int)
        s, r = gx - j, gy - i
        h = self.heights
        corners = np.stack([h[i, j], h[i, j + 1], h[i + 1, j], h[i + 1, j + 1]])
        assert (corners != self.NODATA).all(), "movers must stay on cells with data"
        return h[i, j] * (1 - s) * (1 - r) + h[i, j + 1] * s * (1 - r) + h[i + 1, j] * (1 - s) * r + h[i + 1, j + 1] * s * r

    def write(self, folder: Path) -> Path:
        np.save(folder / "dem.npy", self.heights)
        (folder / "dem.json").write_text(json.dumps(self.placement()))
        return folder / "dem.npy"


def make_dem(rng, half_m: float, step_m: float, relief_m: float, *, rows_run_south: bool) -> Dem:
    n = int(round(2 * half_m / step_m)) + 1
    x = -half_m + step_m * np.arange(n)
    y = x[::-1] if rows_run_south else x
    X, Y = np.meshgrid(x, y)
    L = half_m / 3
    h = relief_m * (np.sin(X / L) * np.cos(Y / (1.3 * L)) + 0.4 * X / half_m + 0.2 * Y / half_m)
    h += rng.normal(0.0, 0.02 * relief_m, h.shape)
    h[-3:, :3] = Dem.NODATA  # a no-data corner far from the movers and off every line of sight
    return Dem(h, -half_m, y[0], step_m, -step_m if rows_run_south else step_m)


# --- ground-truth movers ----------------------------------------------------------------------

def movers(rng, centre_xy, half_m: float, speed_mps: float):
    """(track id, frame, xy) of N_TRACKS walkers/drivers, N_FRAMES frames each, sorted by frame."""
    frame = np.tile(np.arange(1, N_FRAMES + 1), N_TRACKS)
    track = np.repeat(np.arange(1, N_TRACKS + 1), N_FRAMES)
    t = (frame - 1) / FPS
    p0 = np.asarray(centre_xy) + rng.uniform(-half_m, half_m, (N_TRACKS, 2))
    heading = rng.uniform(0, 2 * np.pi, N_TRACKS)
    v = speed_mps * np.column_stack([np.cos(heading), np.sin(heading)])
    wiggle = 0.5 * np.sin(1.3 * t)[:, None] * np.column_stack([-v[:, 1], v[:, 0]])[track - 1] / speed_mps
    xy = p0[track - 1] + v[track - 1] * t[:, None] + wiggle
    order = np.lexsort((track, frame))
    return track[order], frame[order], xy[order]


@dataclass
class Case:
    sensor_args: list           # after `sensor add STORE NAME`
    model: geo.SensorModel      # built in this process from the parameters written to the files
    track: np.ndarray
    frame: np.ndarray
    truth: np.ndarray           # (N, 3) LVCS metres
    bad_uv: tuple               # a foot point that cannot reach the ground
    tol_m: float = TOL_M
    image_size: tuple | None = SIZE


def _truth(rng, centre, half, speed, dem: Dem | None):
    track, frame, xy = movers(rng, centre, half, speed)
    z = dem.bilinear(xy) if dem is not None else np.zeros(len(xy))
    return track, frame, np.column_stack([xy, z])


# --- one builder per kind: write the model files, return the in-process model and the truth --------

def homography_case(d: Path, rng, terrain: bool) -> Case:
    assert not terrain
    K = np.array([[800.0, 0, 640], [0, 800, 360], [0, 0, 1]])
    C = np.array([3.0, -45.0, 12.0])
    R = look_at(C, [0.0, 0.0, 0.0])  # 15 deg down: the horizon is at v ~ 146
    G = K @ np.column_stack([R[:, 0], R[:, 1], -R @ C])  # ground (x, y, 1) -> pixel, w = depth > 0
    H = np.linalg.inv(G)
    H /= np.abs(H).max()  # a positive scale keeps w > 0 on the ground side
    # The file holds the same map with the other overall sign: --size makes the image centre the
    # pixel known to see the ground, which must fix the sign (else every row would be rejected).
    (d / "H.txt").write_text("# image -> ground, metres\n" + "\n".join(" ".join(repr(-float(v)) for v in row) for row in H) + "\n")
    model = geo.HomographySensor.from_matrix(H)
    track, frame, truth = _truth(rng, (0.0, 0.0), 12.0, 1.4, None)
    return Case(["--homography", d / "H.txt", "--size", f"{SIZE[0]}x{SIZE[1]}"], model, track, frame, truth,
                bad_uv=(640.0, 40.0))  # above the horizon


FRAME_K = np.array([[1000.0, 0, 640], [0, 1000, 360], [0, 0, 1]])
FRAME_DIST = [-0.25, 0.08, 0.001, -0.0005, -0.01]


def frame_camera_case(d: Path, rng, terrain: bool) -> Case:
    C = np.array([5.0, -80.0, 25.0])
    R = look_at(C, [0.0, 10.0, 0.0])  # 15.5 deg down: the horizon is at v ~ 80
    t = -R @ C
    cam = geo.FrameCamera(FRAME_K, R, t, FRAME_DIST, SIZE)
    if terrain:
        dem = make_dem(rng, 200.0, 4.0, 3.0, rows_run_south=True)
        # the other camera.json vocabulary: fx/fy/cx/cy, Rodrigues rvec, camera centre
        doc = {"image_size": list(SIZE), "fx": 1000.0, "fy": 1000.0, "cx": 640.0, "cy": 360.0,
               "dist": FRAME_DIST, "rvec": Rotation.from_matrix(R).as_rotvec().tolist(), "centre_m": C.tolist(),
               "lvcs_origin": list(ORIGIN)}
        args = ["--camera", d / "camera.json", "--terrain", dem.write(d)]
        ground = dem.terrain()
    else:
        dem = None
        doc = {"image_size": list(SIZE), "K": FRAME_K.tolist(), "dist": FRAME_DIST, "R": R.tolist(),
               "t": t.tolist(), "lvcs_origin": list(ORIGIN), "ground_z_m": 0.0}
        args = ["--camera", d / "camera.json"]
        ground = 0.0
    (d / "camera.json").write_text(json.dumps(doc, indent=1))
    track, frame, truth = _truth(rng, (0.0, 20.0), 30.0, 1.4, dem)
    return Case(args, geo.FrameCameraSensor(cam, ground), track, frame, truth, bad_uv=(640.0, 15.0))


UAV_K = np.array([[600.0, 0, 640], [0, 600, 360], [0, 0, 1]])
UAV_DIST = [-0.05, 0.01, 0.0002, -0.0001, 0.0]


def moving_camera_case(d: Path, rng, terrain: bool) -> Case:
    """An airborne camera orbiting the site (radius 250 m, 120 m up, 2 m of climb), one pose per frame."""
    frames = np.arange(1, N_FRAMES + 1)
    t_ns = frame_t_ns(frames)
    ang = np.radians(-90.0 + 1.2 * (frames - 1))  # 59 deg of arc over the 50 frames
    centres = np.column_stack([250 * np.cos(ang), 250 * np.sin(ang), 120.0 + 0.04 * (frames - 1)])
    quats = Rotation.from_matrix(np.stack([look_at(c, [0.0, 0.0, 0.0]) for c in centres])).as_quat()
    with open(d / "poses.csv", "w") as f:
        f.write("# an orbit; attitude is the world -> camera rotation\nt_ns,x_m,y_m,z_m,qx,qy,qz,qw\n")
        for tt, c, q in zip(t_ns, centres, quats):
            f.write(f"{tt},{','.join(repr(float(v)) for v in (*c, *q))}\n")
    doc = {"image_size": list(SIZE), "K": UAV_K.tolist(), "dist": UAV_DIST, "lvcs_origin": list(ORIGIN)}
    poses = geo.PoseSeries(t_ns, centres, quats)
    if terrain:
        dem = make_dem(rng, 100.0, 2.0, 4.0, rows_run_south=False)
        (d / "camera.json").write_text(json.dumps(doc))  # beside poses.csv: the default
        args = ["--poses", d / "poses.csv", "--terrain", dem.write(d)]
        ground = dem.terrain()
    else:
        dem = None
        (d / "uav_camera.json").write_text(json.dumps(doc))
        args = ["--poses", d / "poses.csv", "--camera", d / "uav_camera.json"]
        ground = 0.0
    model = geo.MovingCameraSensor(UAV_K, UAV_DIST, poses, ground, SIZE)
    track, frame, truth = _truth(rng, (0.0, 0.0), 60.0, 3.0, dem)
    return Case(args, model, track, frame, truth, bad_uv=(640.0, 20.0))  # above the horizon (v ~ 73)


RPC_TEXT_UNITS = {"LINE": "pixels", "SAMP": "pixels", "LAT": "degrees", "LONG": "degrees", "HEIGHT": "meters"}


def write_rpc(model: geo.RpcModel, path: Path) -> None:
    """RPC00B text form written here from docs/geo.md (not by write_rpc_txt), with metadata keys."""
    lines = ["SATID: TEST1", "ERR_BIAS: 0.5 meters"]
    for k, v in model.offsets_scales.items():
        key = "LON_OFF" if k == "LONG_OFF" else k
        lines.append(f"{key}: {v!r} {RPC_TEXT_UNITS[k.split('_')[0]]}")
    for base, arr in zip(("LINE_NUM_COEFF", "LINE_DEN_COEFF", "SAMP_NUM_COEFF", "SAMP_DEN_COEFF"),
                         (model.line_num, model.line_den, model.samp_num, model.samp_den)):
        lines += [f"{base}_{i}: {float(v)!r}" for i, v in enumerate(arr, 1)]
    path.write_text("\n".join(lines) + "\n")


def rpc_case(d: Path, rng, terrain: bool) -> Case:
    """An RPC fitted to a pinhole 500 km up, 20 deg off nadir, ~0.5 m ground sample distance."""
    C = np.array([0.0, -500e3 * np.tan(np.radians(20.0)), 500e3])
    sat = geo.FrameCamera.from_centre([[1e6, 0, 3000.0], [0, 1e6, 3000.0], [0, 0, 1]], look_at(C, [0, 0, 0]), C)
    fit_pts = np.column_stack([rng.uniform(-1500, 1500, 1500), rng.uniform(-1500, 1500, 1500), rng.uniform(-60, 240, 1500)])
    rpc, _ = geo.fit_rpc(geo.lvcs_to_geodetic(*ORIGIN).apply(fit_pts), sat.project(fit_pts))
    write_rpc(rpc, d / "rpc.txt")
    dem = make_dem(rng, 600.0, 10.0, 15.0, rows_run_south=True) if terrain else None
    model = geo.RpcSensor(rpc, ORIGIN, dem.terrain() if dem else 0.0)
    track, frame, truth = _truth(rng, (0.0, 0.0), 300.0, 12.0, dem)
    # Tolerance from the image -> ground iteration: Newton stops within 1e-6 px, which is
    # 1e-6 px x the ground sample distance on the ground; x 10 for the two line-of-sight points.
    jac = np.stack([(model.ground_to_image(truth[:1] + e) - model.ground_to_image(truth[:1] - e))[0] / 2
                    for e in np.eye(3)[:2]], axis=1)  # px per m, 2x2 over x, y
    gsd_m = 1.0 / np.linalg.svd(jac, compute_uv=False).min()
    s = rpc.offsets_scales
    outside = (s["SAMP_OFF"] + 1.5 * s["SAMP_SCALE"], s["LINE_OFF"])  # beyond the RPC's valid box
    args = ["--rpc", d / "rpc.txt"] + (["--terrain", dem.write(d)] if dem else [])
    return Case(args, model, track, frame, truth, bad_uv=outside, tol_m=10 * 1e-6 * gsd_m, image_size=None)


CASES = {
    "homography-plane": (homography_case, False),
    "frame_camera-plane": (frame_camera_case, False),
    "frame_camera-terrain": (frame_camera_case, True),
    "moving_camera-plane": (moving_camera_case, False),
    "moving_camera-terrain": (moving_camera_case, True),
    "rpc-plane": (rpc_case, False),
    "rpc-terrain": (rpc_case, True),
}


def write_mot(path: Path, case: Case, uv: np.ndarray, rng) -> int:
    """MOT rows whose box foot point (left + w/2, top + h) is uv; returns the bad row's line number."""
    w = rng.choice([16.0, 24.0, 40.0], len(uv))
    h = rng.choice([32.0, 48.0, 80.0], len(uv))
    rows = [f"{f},{i},{float(u - ww / 2)!r},{float(v - hh)!r},{float(ww)!r},{float(hh)!r},1,-1,-1,-1"
            for f, i, u, v, ww, hh in zip(case.frame, case.track, uv[:, 0], uv[:, 1], w, h)]
    bu, bv = case.bad_uv
    bad_line = len(rows) // 3 + 1
    rows.insert(bad_line - 1, f"{BAD_FRAME},{BAD_ID},{float(bu) - 10.0!r},{float(bv) - 30.0!r},20.0,30.0,1,-1,-1,-1")
    path.write_text("\n".join(rows) + "\n")
    return bad_line


@dataclass
class Run:
    case: Case
    uv: np.ndarray              # the truth's pixels at the observation times
    mot: Path
    bad_line: int
    store: Path | None = None
    procs: list = field(default_factory=list)  # (args, CompletedProcess): init, sensor add, ingest
    rows: list | None = None    # the sensor's stored observations
    image_size_px: tuple | None = None  # the sensors table's image_width_px, image_height_px


def prepare(name: str, folder: Path) -> Run:
    build, terrain = CASES[name]
    rng = np.random.default_rng([SEED, list(CASES).index(name)])
    case = build(folder, rng, terrain)
    uv = case.model.ground_to_image(case.truth, frame_t_ns(case.frame))
    mot = folder / f"{name}.txt"
    bad_line = write_mot(mot, case, uv, rng) if np.isfinite(uv).all() else 0
    return Run(case, uv, mot, bad_line)


def sensor_name(name: str) -> str:
    return name.replace("-", "_")


def run_group(store: Path, group: dict[str, Run]) -> None:
    """The real CLI on one store: init, then sensor add + ingest per case; then read what landed."""
    init = ("init", store, "--origin", ",".join(map(str, ORIGIN)))
    p_init = run_cli(*init)
    for name, run in group.items():
        run.store = store
        run.procs.append((init, p_init))
        if p_init.returncode != 0:
            continue
        sensor = sensor_name(name)
        add = ("sensor", "add", store, sensor, *run.case.sensor_args)
        run.procs.append((add, run_cli(*add)))
        if run.procs[-1][1].returncode == 0:
            ingest = ("ingest", store, run.mot, "--sensor", sensor, "--format", "mot", "--fps", FPS, "--start", START)
            run.procs.append((ingest, run_cli(*ingest)))
    if p_init.returncode == 0:
        con = connect(store)
        for name, run in group.items():
            run.rows = con.execute("""SELECT track_id, frame, epoch_us(t), u_px, v_px, x_m, y_m, z_m, lat_deg, lon_deg, h_m
                                      FROM observations WHERE sensor = ? ORDER BY frame, track_id""",
                                   [sensor_name(name)]).fetchall()
            run.image_size_px = con.execute("SELECT image_width_px, image_height_px FROM sensors WHERE name = ?",
                                            [sensor_name(name)]).fetchone()
        con.close()


@pytest.fixture(scope="module")
def runs(request, tmp_path_factory) -> dict[str, Run]:
    """Every selected case through the CLI. The CLI processes (~2-4 s of CPU each, mostly imports)
    are this file's cost: the cases share two stores (fewer `init`s; one sensor per case), worked
    on in parallel, one per core (a store has one writer at a time)."""
    names = [it.callspec.params["name"] for it in request.session.items
             if it.originalname == "test_ingest_georegisters_through_every_sensor_kind" and hasattr(it, "callspec")] or list(CASES)
    prepared = {n: prepare(n, tmp_path_factory.mktemp(n)) for n in dict.fromkeys(names)}
    todo = [n for n, r in prepared.items() if r.bad_line]
    groups = [{n: prepared[n] for n in todo[k::2]} for k in range(2)]
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = [pool.submit(run_group, tmp_path_factory.mktemp("store") / "store", g) for g in groups if g]
    for f in futures:
        f.result()
    return prepared


@pytest.mark.parametrize("name", list(CASES))
def test_ingest_georegisters_through_every_sensor_kind(runs, name):
    run = runs[name]
    case, uv, mot, terrain = run.case, run.uv, run.mot, CASES[name][1]
    t_ns = frame_t_ns(case.frame)
    # the scene is well posed: every truth point is seen inside the image, the bad pixel is not
    assert np.isfinite(uv).all()
    if case.image_size:
        assert (uv >= 0).all() and (uv[:, 0] < case.image_size[0]).all() and (uv[:, 1] < case.image_size[1]).all()
    assert np.isnan(case.model.image_to_ground(np.array([case.bad_uv]), frame_t_ns([BAD_FRAME]))).all()

    assert [p.returncode for _, p in run.procs] == [0, 0, 3], "\n".join(
        f"{args}: exit {p.returncode}\n{p.stderr}" for args, p in run.procs)
    p = run.procs[-1][1]
    # exactly one rejected row, reported as file:line: reason, the reason naming the pixel
    reported = [ln for ln in p.stderr.splitlines() if re.match(rf"{re.escape(str(mot.resolve()))}:\d+: ", ln)]
    assert len(reported) == 1, p.stderr
    assert reported[0].startswith(f"{mot.resolve()}:{run.bad_line}: "), reported[0]
    assert f"({case.bad_uv[0]:.1f}, {case.bad_uv[1]:.1f})" in reported[0] and "ground" in reported[0], reported[0]

    # the image size is kept: from --size (homography) or camera.json; an RPC has none
    assert run.image_size_px == (tuple(case.image_size) if case.image_size else (None, None))

    sensor = sensor_name(name)
    got = run.rows
    assert len(got) == len(case.truth)  # every other row landed, the bad one did not
    key = {(f"{sensor}:{i}", int(f)): k for k, (i, f) in enumerate(zip(case.track, case.frame))}
    idx = np.array([key[(r[0], r[1])] for r in got])
    assert len(set(idx)) == len(idx)
    vals = np.array([r[2:] for r in got], dtype=np.float64)
    np.testing.assert_array_equal(vals[:, 0], t_ns[idx] // 1000)
    np.testing.assert_allclose(vals[:, 1:3], uv[idx], rtol=0, atol=1e-9)
    xyz = vals[:, 3:6]
    err = np.abs(xyz - case.truth[idx])
    assert err[:, :2].max() <= case.tol_m, f"max |dx|, |dy| = {err[:, :2].max(axis=0)} m > {case.tol_m} m"
    if terrain:
        assert err[:, 2].max() <= case.tol_m, f"max |dz| = {err[:, 2].max()} m > {case.tol_m} m"
    else:
        np.testing.assert_array_equal(xyz[:, 2], 0.0)
    llh = geo.lvcs_to_geodetic(*ORIGIN).apply(case.truth[idx])
    # degrees of lat/lon: both radii of curvature are below 6.4e6 m, so this is within tol_m on the ground
    tol_deg = np.degrees(case.tol_m / 6.4e6)
    assert np.abs(vals[:, 6] - llh[:, 0]).max() <= tol_deg
    assert np.abs(vals[:, 7] - llh[:, 1]).max() * np.cos(np.radians(ORIGIN[0])) <= tol_deg
    assert np.abs(vals[:, 8] - llh[:, 2]).max() <= case.tol_m


@pytest.mark.parametrize("extra", [
    [],                                                   # no model at all
    ["--camera", "c.json", "--rpc", "r.txt"],             # --camera only goes alone or with --poses
    ["--camera", "c.json", "--homography", "H.txt"],
    ["--ground", "--terrain", "dem.npy"],                 # a ground sensor has no rays to intersect
    ["--homography", "H.txt", "--terrain", "dem.npy"],
])
def test_sensor_add_refuses_arguments_that_describe_no_single_model(extra):
    from iu_tracks.cli import build_parser
    from iu_tracks.commands.sensor import build_model
    from iu_tracks.errors import UsageError

    args = build_parser().parse_args(["sensor", "add", "STORE", "s", *extra])
    with pytest.raises(UsageError, match="give one of|does not go with|--terrain needs"):
        build_model(args, None)

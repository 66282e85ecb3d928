"""The generated site's camera videos (iu_tracks.sim.render): every frame, the movers at their
true boxes over the background, and the ingest's chips and background cut from them."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from iu_tracks import geo
from iu_tracks.ingest.pipeline import ChipOptions, ingest_file
from iu_tracks.ingest.readers import ReadOptions
from iu_tracks.sim import default_cameras, make_scene, observe, write_mot
from iu_tracks.sim import render as R
from iu_tracks.sim.observe import project_samples
from iu_tracks.store import Site, connect, init_store, writer

N = 30  # frames rendered


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    d = tmp_path_factory.mktemp("render")
    scene = make_scene(3, minutes=3.0)
    cam = default_cameras()[0]
    video = R.write_video(scene, cam, d / "cam1.mp4", n_frames=N)
    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    return d, scene, cam, video, frames


def test_every_frame_at_the_camera_size(made):
    _, scene, cam, _, frames = made
    assert len(frames) == N and frames[0].shape == (cam.height_px, cam.width_px, 3)


def test_movers_are_drawn_at_their_true_boxes_and_nothing_elsewhere(made):
    _, scene, cam, _, frames = made
    images, level = R._lit_backgrounds(scene, cam)
    p = project_samples(scene, cam)
    p = p[p["frame"] < N]
    assert len(p) > 20 * N
    k = 10
    now = p[p["frame"] == k]
    lit = images[level[k]].astype(float)
    img = frames[k].astype(float)
    drawn = np.zeros(img.shape[:2], bool)
    big = now[now["h_true_px"] >= 30]  # boxes big enough to look inside
    assert len(big) >= 2
    for r in now.itertuples():  # per box of one frame (a few dozen), for the check only
        x0, x1 = int(r.u_true_px - r.w_true_px / 2), int(r.u_true_px + r.w_true_px / 2)
        y0, y1 = int(r.v_true_px - r.h_true_px), int(r.v_true_px)
        drawn[max(y0 - 3, 0):y1 + 3, max(x0 - 3, 0):x1 + 3] = True
    for r in big.itertuples():
        x0, x1 = int(r.u_true_px - r.w_true_px / 4), int(r.u_true_px + r.w_true_px / 4)
        y0, y1 = int(r.v_true_px - 0.6 * r.h_true_px), int(r.v_true_px - 0.2 * r.h_true_px)
        assert np.abs(img[y0:y1, x0:x1] - lit[y0:y1, x0:x1]).mean() > 15, r.mover_id  # a figure there
    # away from every box the frame is the lit background, up to the codec
    assert np.abs(img[~drawn] - lit[~drawn]).mean() < 4


def test_the_ingest_cuts_chips_and_a_background_from_the_video(made, tmp_path):
    d, scene, cam, video, frames = made
    obs = observe(scene, cam, noise_px=0.0, rng=np.random.default_rng(0))
    obs = obs[obs["frame"] <= N]  # MOT frames 1..N: the video's frames 0..N-1
    mot = write_mot(obs, tmp_path / "cam1.mot.txt") or tmp_path / "cam1.mot.txt"
    store = init_store(tmp_path / "s", Site(*scene.origin))
    model = geo.HomographySensor.from_matrix(cam.H, 0.0, (cam.width_px / 2, cam.height_px / 2)).to_dict()
    with writer(store, "test") as con:
        con.execute("INSERT INTO sensors VALUES ('cam1', 'homography', ?, ?, ?, now())",
                    [json.dumps(model), cam.width_px, cam.height_px])
    r = ingest_file(store, mot, "cam1", "mot", ReadOptions(fps=scene.fps, start_ns=scene.start_ns),
                    chips=ChipOptions(video=video))
    assert r.n_chips == len(obs) == r.n_written
    con = connect(store)
    blob = con.execute("SELECT image FROM backgrounds WHERE sensor = 'cam1'").fetchone()[0]
    bg = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR).astype(float)
    images, level = R._lit_backgrounds(scene, cam)
    assert np.abs(bg - images[level[0]].astype(float)).mean() < 6  # the movers gone: the ground
    # the largest box's chip shows the figure (not the grass it stands on)
    v = obs.sort_values("bb_height", ascending=False)
    assert v.iloc[0]["bb_height"] >= 40
    tid, frame = v.iloc[0]["track_id"], int(v.iloc[0]["frame"])
    t_us = (scene.start_ns + round((frame - 1) * 1e9 / scene.fps)) // 1000
    chip = con.execute("SELECT image FROM chips WHERE track_id = ? AND epoch_us(t) = ?", [tid, t_us]).fetchone()[0]
    img = cv2.imdecode(np.frombuffer(chip, np.uint8), cv2.IMREAD_COLOR).astype(float)
    x0, y0 = int(round(v.iloc[0]["bb_left"])), int(round(v.iloc[0]["bb_top"]))
    ground = bg[y0:y0 + img.shape[0], x0:x0 + img.shape[1]]
    h, w = img.shape[:2]
    mid = (slice(h // 4, h - h // 4), slice(w // 3, w - w // 3))  # the figure's body
    assert np.abs(img[mid] - ground[mid]).mean() > 15

"""What a camera sees of a scene: image boxes per frame, tracker ids, noise, dropout, fragments.

Rules (docs/sim.md):
- A sample is observed by a camera when the box of the mover lies wholly inside the image, both
  its foot point (the image of the true ground position) and its top (the point `HEIGHT_M` above
  it) are in front of the camera, and the box is at least MIN_BOX_HEIGHT_PX tall.
- A mover's observed frames form one track per visible stretch: a gap shorter than
  REENTRY_GAP_S (the tracker coasts) keeps the id, a longer one starts a new track with a new id.
  Ids are 1, 2, ... per camera in order of first appearance (ties by mover id).
- dropout removes about that fraction of each track's samples, in runs (mean DROPOUT_RUN_S).
- fragment switches a track's id after a gap of FRAGMENT_GAP_S at random interior points (one
  switch per FRAGMENT_EVERY_S of track on average, at least one for tracks longer than
  FRAGMENT_MIN_S); fragment ids are numbered after all base ids. The fragments of one track form
  the linked track 'cam1:3+cam1:17' (ids in time order), which is what the truth names.
- Pixel noise: the foot point (u, v) and the box height and width each get independent
  N(0, noise_px^2) errors; the box is rebuilt from the noisy foot point, so the bottom centre of
  every box is the noisy image of the true ground position.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from iu_tracks.errors import InputError
from iu_tracks.sim.camera import Camera
from iu_tracks.sim.scene import ASPECT, HEIGHT_M, Scene

MIN_BOX_HEIGHT_PX = 12.0
REENTRY_GAP_S = 3.0
DROPOUT_RUN_S = 1.0
FRAGMENT_GAP_S = (0.5, 2.0)
FRAGMENT_EVERY_S = 40.0
FRAGMENT_MIN_S = 8.0
MOT_CLASS = {"person": 1, "vehicle": 3}

COLUMNS = ["frame", "t_ns", "id", "track_id", "linked_id", "mover_id", "class", "mot_class",
           "bb_left", "bb_top", "bb_width", "bb_height", "conf", "visibility",
           "u_px", "v_px", "u_true_px", "v_true_px", "x_m", "y_m"]


def project_samples(scene: Scene, camera: Camera) -> pd.DataFrame:
    """Every scene sample the camera sees, with its noise-free box (vectorised)."""
    s = scene.samples
    x, y = s["x_m"].to_numpy(), s["y_m"].to_numpy()
    cls = s["class"].to_numpy()
    height = np.where(cls == "person", HEIGHT_M["person"], HEIGHT_M["vehicle"])
    aspect = np.where(cls == "person", ASPECT["person"], ASPECT["vehicle"])
    u, v, depth = camera.project(x, y, 0.0)
    _, vt, depth_t = camera.project(x, y, height)
    with np.errstate(invalid="ignore"):
        h = v - vt
        w = aspect * h
        ok = ((depth > 0.5) & (depth_t > 0.5) & (h >= MIN_BOX_HEIGHT_PX) & (u - w / 2 >= 0)
              & (u + w / 2 <= camera.width_px) & (vt >= 0) & (v <= camera.height_px))
    out = s.loc[ok, ["mover_id", "class", "frame", "t_ns", "x_m", "y_m"]].reset_index(drop=True)
    out["u_true_px"] = u[ok]
    out["v_true_px"] = v[ok]
    out["h_true_px"] = h[ok]
    out["w_true_px"] = w[ok]
    return out


def _runs(mover: np.ndarray, frame: np.ndarray, max_gap: int) -> np.ndarray:
    """Run number of each row (rows sorted by mover, frame): a new run at a new mover or a gap of
    more than max_gap missing frames."""
    new = np.r_[True, (mover[1:] != mover[:-1]) | (np.diff(frame) > max_gap + 1)]
    return np.cumsum(new) - 1


def observe(scene: Scene, camera: Camera, noise_px: float = 1.0, dropout: float = 0.0, fragment: bool = False,
            rng: np.random.Generator | None = None) -> pd.DataFrame:
    """The camera's observations of the scene, one row per box, sorted by frame then id.

    Columns (COLUMNS): frame (MOT, 1-based), t_ns, id (MOT id), track_id ('cam:id'), linked_id
    (the track's fragments joined by '+'), mover_id, class, mot_class, the MOT box (bb_*), conf,
    visibility, the box's bottom centre (u_px, v_px), the true foot point (u_true_px,
    v_true_px) and the true ground position (x_m, y_m).
    """
    if not (noise_px >= 0 and np.isfinite(noise_px)):
        raise InputError(f"observe: noise_px={noise_px!r}; expected a finite number >= 0")
    if not (0.0 <= dropout < 1.0):
        raise InputError(f"observe: dropout={dropout!r}; expected a fraction in [0, 1)")
    rng = rng if rng is not None else np.random.default_rng(scene.seed)
    fps = scene.fps
    p = project_samples(scene, camera).sort_values(["mover_id", "frame"], kind="stable").reset_index(drop=True)
    mover = p["mover_id"].to_numpy()
    frame = p["frame"].to_numpy()
    run = _runs(mover, frame, int(round(REENTRY_GAP_S * fps)))
    n_runs = int(run.max()) + 1 if len(run) else 0
    # base ids by first appearance
    first_idx = np.r_[0, np.flatnonzero(np.diff(run)) + 1] if len(run) else np.zeros(0, dtype=np.int64)
    order = np.lexsort((mover[first_idx], frame[first_idx]))
    base_id = np.empty(n_runs, dtype=np.int64)
    base_id[order] = np.arange(1, n_runs + 1)
    keep = np.ones(len(p), dtype=bool)
    if dropout > 0 and len(p):
        keep &= ~_dropout_mask(run, dropout, fps, rng)
    seg = np.zeros(len(p), dtype=np.int64)  # fragment number within the run
    if fragment and len(p):
        gap_mask, seg = _fragments(run, frame, fps, rng)
        keep &= ~gap_mask
    p = p.loc[keep].reset_index(drop=True)
    run, seg = run[keep], seg[keep]
    # ids: fragment 0 keeps the base id; later fragments get new ids after every base id, numbered
    # in order of the fragments' first frames
    key = run * 1_000_000 + seg
    ukey, first = np.unique(key, return_index=True)
    is_frag = (ukey % 1_000_000) > 0
    ids = base_id[ukey // 1_000_000].copy()
    frag_first_frames = p["frame"].to_numpy()[first[is_frag]]
    frag_order = np.lexsort((ukey[is_frag], frag_first_frames))
    new_ids = np.empty(is_frag.sum(), dtype=np.int64)
    new_ids[frag_order] = n_runs + 1 + np.arange(is_frag.sum())
    ids[is_frag] = new_ids
    row_key = np.searchsorted(ukey, key)
    p["id"] = ids[row_key]
    p["track_id"] = camera.name + ":" + p["id"].astype(str)
    # linked id per run: its fragments' track ids in time order
    frag_run = ukey // 1_000_000
    frag_tid = np.array([f"{camera.name}:{i}" for i in ids], dtype=object)
    linked = {}
    for r, tid in zip(frag_run, frag_tid):  # one entry per fragment (tracks, not samples)
        linked.setdefault(int(r), []).append(tid)
    run_linked = {r: "+".join(v) for r, v in linked.items()}
    p["linked_id"] = pd.Series(run).map(run_linked).to_numpy()
    # noise
    n = len(p)
    e = rng.normal(0.0, noise_px, size=(n, 4)) if noise_px > 0 else np.zeros((n, 4))
    u = p["u_true_px"].to_numpy() + e[:, 0]
    v = p["v_true_px"].to_numpy() + e[:, 1]
    h = np.maximum(p["h_true_px"].to_numpy() + e[:, 2], 1.0)
    w = np.maximum(p["w_true_px"].to_numpy() + e[:, 3], 1.0)
    p["bb_left"] = u - w / 2.0
    p["bb_top"] = v - h
    p["bb_width"] = w
    p["bb_height"] = h
    p["u_px"] = u
    p["v_px"] = v
    p["conf"] = 1
    p["mot_class"] = np.where(p["class"].to_numpy() == "person", MOT_CLASS["person"], MOT_CLASS["vehicle"])
    p["visibility"] = 1.0
    p["frame"] = p["frame"] + 1  # MOT frames are 1-based
    p = p.sort_values(["frame", "id"], kind="stable").reset_index(drop=True)
    return p[COLUMNS]


def _dropout_mask(run: np.ndarray, fraction: float, fps: float, rng: np.random.Generator) -> np.ndarray:
    """Rows to drop: runs of mean length DROPOUT_RUN_S placed at random in each track, their
    count chosen so that about `fraction` of the rows go (overlaps make it slightly fewer)."""
    n = len(run)
    mean_len = max(1.0, DROPOUT_RUN_S * fps)
    # a run covers mean_len rows on average; solve for the count that drops `fraction` of rows
    # with random placement: 1 - exp(-k * mean_len / n) = fraction
    k_total = -np.log(1.0 - fraction) * n / mean_len
    k = rng.poisson(k_total)
    starts = rng.integers(0, n, size=k)
    lengths = np.maximum(1, rng.geometric(1.0 / mean_len, size=k))
    diff = np.zeros(n + 1, dtype=np.int64)
    np.add.at(diff, starts, 1)
    np.add.at(diff, np.minimum(starts + lengths, n), -1)
    mask = np.cumsum(diff[:-1]) > 0
    return mask  # runs may spill over a track's end into the next track: both are dropouts


def _fragments(run: np.ndarray, frame: np.ndarray, fps: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(rows dropped for the switch gaps, fragment number of every row)."""
    n = len(run)
    bounds = np.r_[0, np.flatnonzero(np.diff(run)) + 1, n]
    gap = np.zeros(n, dtype=bool)
    seg = np.zeros(n, dtype=np.int64)
    for a, b in zip(bounds[:-1], bounds[1:]):  # one iteration per track
        dur = (frame[b - 1] - frame[a]) / fps
        if dur < FRAGMENT_MIN_S:
            continue
        k = max(1, rng.poisson(dur / FRAGMENT_EVERY_S))
        lo, hi = frame[a] + 2.0 * fps, frame[b - 1] - 2.0 * fps
        cuts = np.sort(rng.uniform(lo, hi, size=k))
        glen = rng.uniform(*FRAGMENT_GAP_S, size=k) * fps
        f = frame[a:b]
        for c, g in zip(cuts, glen):
            gap[a:b] |= (f >= c) & (f < c + g)
            seg[a:b] += f >= c + g
    return gap, seg


def write_mot(obs: pd.DataFrame, path: str | Path) -> None:
    """Write observations as MOTChallenge gt: frame,id,bb_left,bb_top,bb_width,bb_height,conf,
    class,visibility (boxes rounded to 1/1000 px)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    cols = {"frame": obs["frame"].to_numpy(np.int64), "id": obs["id"].to_numpy(np.int64)}
    for c in ("bb_left", "bb_top", "bb_width", "bb_height"):
        cols[c] = np.round(obs[c].to_numpy(np.float64), 3) + 0.0  # + 0.0 turns -0.0 into 0.0
    cols["conf"] = obs["conf"].to_numpy(np.int64)
    cols["class"] = obs["mot_class"].to_numpy(np.int64)
    cols["visibility"] = np.round(obs["visibility"].to_numpy(np.float64), 3) + 0.0
    # Arrow writes the shortest repr of each double, so a 3-decimal value is written as such
    pacsv.write_csv(pa.table(cols), str(path), write_options=pacsv.WriteOptions(include_header=False, quoting_style="none"))


def read_mot(path: str | Path) -> pd.DataFrame:
    """Read a MOT gt file written by `write_mot` (9 columns, no header)."""
    names = ["frame", "id", "bb_left", "bb_top", "bb_width", "bb_height", "conf", "class", "visibility"]
    return pd.read_csv(path, header=None, names=names)

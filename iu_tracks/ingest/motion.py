"""Per-sample motion (smoothed position, velocity, speed, heading) for a table sorted by track, time."""

from __future__ import annotations

import numpy as np
import pandas as pd

# below this speed a heading means nothing: it is NaN
HEADING_MIN_SPEED_MPS = 0.2


def track_starts(track_id: np.ndarray) -> np.ndarray:
    """Boolean mask of the first row of each track in a table sorted by track."""
    start = np.ones(len(track_id), dtype=bool)
    start[1:] = track_id[1:] != track_id[:-1]
    return start


def finite_difference(track_id, t_ns, x, y):
    """Velocity by central differences inside each track (one-sided at the ends, 0 for a
    single-sample track). Returns vx, vy in m/s."""
    n = len(t_ns)
    vx = np.zeros(n)
    vy = np.zeros(n)
    if n < 2:
        return vx, vy
    first = track_starts(track_id)
    last = np.roll(first, -1)
    last[-1] = True
    nxt = np.minimum(np.arange(n) + 1, n - 1)
    prv = np.maximum(np.arange(n) - 1, 0)
    nxt = np.where(last, np.arange(n), nxt)
    prv = np.where(first, np.arange(n), prv)
    dt = (t_ns[nxt] - t_ns[prv]) * 1e-9
    ok = dt > 0
    vx[ok] = (x[nxt] - x[prv])[ok] / dt[ok]
    vy[ok] = (y[nxt] - y[prv])[ok] / dt[ok]
    return vx, vy


def heading_deg(vx: np.ndarray, vy: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Degrees clockwise from north in [0, 360); NaN below HEADING_MIN_SPEED_MPS."""
    h = np.degrees(np.arctan2(vx, vy)) % 360.0
    return np.where(speed >= HEADING_MIN_SPEED_MPS, h, np.nan)


def add_motion(obs: pd.DataFrame) -> pd.DataFrame:
    """A copy of `obs` (sorted by track_id, t_ns) with x_smooth_m, y_smooth_m, vx_mps, vy_mps,
    speed_mps, heading_deg."""
    out = obs.copy()
    tid = obs["track_id"].to_numpy()
    t = obs["t_ns"].to_numpy()
    x = obs["x_m"].to_numpy()
    y = obs["y_m"].to_numpy()
    vx, vy = finite_difference(tid, t, x, y)
    speed = np.hypot(vx, vy)
    out["x_smooth_m"] = x
    out["y_smooth_m"] = y
    out["vx_mps"] = vx
    out["vy_mps"] = vy
    out["speed_mps"] = speed
    out["heading_deg"] = heading_deg(vx, vy, speed)
    return out

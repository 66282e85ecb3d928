"""Per-sample motion for a table sorted by (track_id, t_ns): the batch Kalman + RTS smoother."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..smooth import SmoothParams, smooth_tracks

MOTION_COLUMNS = ("x_smooth_m", "y_smooth_m", "vx_mps", "vy_mps", "speed_mps", "heading_deg")


def add_motion(obs: pd.DataFrame, params: SmoothParams = SmoothParams()) -> pd.DataFrame:
    """A copy of `obs` with smoothed position, velocity, speed and heading (see smooth_tracks for
    what is NaN: e.g. the velocity of a single-sample track)."""
    out = obs.copy()
    if obs.empty:
        for c in MOTION_COLUMNS:
            out[c] = np.zeros(0)
        return out
    codes, _ = pd.factorize(obs["track_id"], sort=False)
    s = smooth_tracks(codes, obs["t_ns"].to_numpy(), obs["x_m"].to_numpy(), obs["y_m"].to_numpy(), params)
    for c in MOTION_COLUMNS:
        out[c] = getattr(s, c)
    return out

"""The fused state of a site track: its members' positions, covariance-weighted per second, so a
position does not jump where a second sensor joins or leaves (information form, integer keys and
bincount: no groupby)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from .worldlines import _inv2


def fused_cells(site: np.ndarray, s: np.ndarray, x, y, cxx, cxy, cyy) -> tuple[np.ndarray, np.ndarray, tuple]:
    """The covariance-weighted mean per (site code, second) in information form (P = (sum C_i^-1)^-1,
    x = P sum C_i^-1 x_i), over the rows whose position and covariance are finite: (cell, key, (x, y,
    cxx, cxy, cyy, n)) where cell[i] is row i's cell (-1: not finite) and key the cells' sorted
    (site code, second) keys as site * span + (s - min s). Integer keys and bincount: no groupby."""
    x, y, cxx, cxy, cyy = (np.asarray(a, dtype=float) for a in (x, y, cxx, cxy, cyy))
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(cxx) & np.isfinite(cxy) & np.isfinite(cyy)
    cell = np.full(len(x), -1, dtype=np.int64)
    s = np.asarray(s, dtype=np.int64)
    s0 = int(s[ok].min()) if ok.any() else 0
    span = int(s[ok].max()) - s0 + 1 if ok.any() else 1
    key, cell[ok] = np.unique(np.asarray(site, dtype=np.int64)[ok] * span + (s[ok] - s0), return_inverse=True)
    ia, ib, ic = _inv2(cxx[ok], cxy[ok], cyy[ok])
    k = len(key)
    sums = [np.bincount(cell[ok], weights=w, minlength=k) for w in
            (ia, ib, ic, ia * x[ok] + ib * y[ok], ib * x[ok] + ic * y[ok])]
    pxx, pxy, pyy = _inv2(sums[0], sums[1], sums[2])
    fx, fy = pxx * sums[3] + pxy * sums[4], pxy * sums[3] + pyy * sums[4]
    return cell, (key, s0, span), (fx, fy, pxx, pxy, pyy, np.bincount(cell[ok], minlength=k))


def fused_states(sec: pd.DataFrame, site_of: pd.Series) -> pd.DataFrame:
    """Per (site track, second): the covariance-weighted mean of its members' positions
    (`fused_cells`), so a position does not jump where a second sensor joins or leaves.
    `site_of`: track -> site_track_id. Columns site_track_id, s, x, y, cxx, cxy, cyy, n (members
    that second), sorted by site track and second."""
    code, names = pd.factorize(sec["track"].map(site_of), sort=True)
    _, (key, s0, span), (fx, fy, pxx, pxy, pyy, n) = fused_cells(
        code, sec["s"].to_numpy(), sec["x"], sec["y"], sec["cxx"], sec["cxy"], sec["cyy"])
    return pd.DataFrame({"site_track_id": np.asarray(names, dtype=object)[key // span], "s": key % span + s0,
                         "x": fx, "y": fy, "cxx": pxx, "cxy": pxy, "cyy": pyy, "n": n})

"""A profile's policy for rows of one track at one time (`duplicates = ...` in ingest/*.toml).

- "reject" (the default): a repeated identical row is rejected as a duplicate of the first; rows
  that differ are all rejected, since which one is right cannot be known (the ingest pipeline's
  check, which runs after every reader).
- "first": the first row (by line) of the track at that time is kept; the later ones are skipped
  and counted, for formats whose later fixes repeat or refine nothing.
- "mean": one row at the first row's line, its positions (box, image point, LVCS or WGS84, and
  quality) the mean of the group's; the others are skipped and counted. For clocks coarser than
  the data: AIS times truncated to the minute give a vessel two fixes in one minute.

"first" and "mean" run on the reader's valid rows (vectorised: a sort and bincounts), so the
pipeline's check then finds no two rows at one (track, time).
"""

from __future__ import annotations

import numpy as np

from .readbase import Parsed

MEAN_COLUMNS = ("box_left_px", "box_top_px", "box_width_px", "box_height_px", "u_px", "v_px", "x_m", "y_m", "z_m",
                "lat_deg", "h_m", "quality")
SKIP_REASON = {"first": "later rows of a track at a time it already has (duplicates = 'first')",
               "mean": "rows of a track at one time merged into its first (duplicates = 'mean')"}


def resolve(parsed: Parsed, policy: str) -> Parsed:
    """`parsed` with its same-(track, time) rows resolved by `policy` (in place; returned)."""
    rows = parsed.rows
    if policy == "reject" or len(rows) < 2:
        return parsed
    code = rows["source_id"].cat.codes.to_numpy()
    t = rows["t_ns"].to_numpy()
    order = np.lexsort((np.arange(len(rows)), t, code))  # by track, time, then line
    cs, ts = code[order], t[order]
    head = np.r_[True, (cs[1:] != cs[:-1]) | (ts[1:] != ts[:-1])]
    if head.all():
        return parsed
    if policy == "mean":
        _means(rows, order, np.cumsum(head) - 1, order[head])
    keep = np.ones(len(rows), dtype=bool)
    keep[order[~head]] = False
    lines = rows["line"].to_numpy()
    mask = np.zeros(parsed.rejects.n, dtype=bool)
    mask[lines[~keep] - 1] = True
    parsed.rejects.skip(mask)
    parsed.rows = rows[keep].reset_index(drop=True)
    parsed.n_skipped = parsed.rejects.n_skipped
    reason = SKIP_REASON[policy]
    parsed.skip_reasons = {**parsed.skip_reasons, reason: parsed.skip_reasons.get(reason, 0) + int((~keep).sum())}
    return parsed


def _means(rows, order: np.ndarray, group: np.ndarray, first: np.ndarray) -> None:
    """Each group's mean (NaN ignored) written to its first row; longitudes averaged about the
    first row's, so a group across the antimeridian averages to where its fixes are."""
    n_groups = len(first)

    def mean(values: np.ndarray) -> np.ndarray:
        v = values[order]
        ok = ~np.isnan(v)
        s = np.bincount(group, weights=np.where(ok, v, 0.0), minlength=n_groups)
        c = np.bincount(group, weights=ok.astype(float), minlength=n_groups)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(c > 0, s / c, np.nan)

    for col in MEAN_COLUMNS:
        if col in rows:
            a = rows[col].to_numpy(dtype=np.float64, copy=True)
            a[first] = mean(a)
            rows[col] = a
    if "lon_deg" in rows:
        lon = rows["lon_deg"].to_numpy(dtype=np.float64, copy=True)
        ref = np.empty(len(lon))
        ref[order] = lon[first][group]
        rel = (lon - ref + 180.0) % 360.0 - 180.0
        lon[first] = (lon[first] + mean(rel) + 180.0) % 360.0 - 180.0
        rows["lon_deg"] = lon


class PolicyReader:
    """A reader whose valid rows then go through a duplicate policy (same interface)."""

    def __init__(self, inner, policy: str):
        self.inner, self.policy = inner, policy
        self.name, self.produces, self.first_frame = inner.name, inner.produces, inner.first_frame

    def read(self, path, opts) -> Parsed:
        return resolve(self.inner.read(path, opts), self.policy)

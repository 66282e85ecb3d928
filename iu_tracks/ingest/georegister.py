"""Georegistration of an ingest's valid rows: image boxes through the sensor model (or ground
positions through the LVCS) into columns (`Obs`), rows that do not reach the ground rejected
with their line and reason, and each track's class (the most common of its rows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .. import geo
from ..errors import InputError
from ..parallel import both


@dataclass
class Obs:
    """Valid rows as columns, in input order; `track` indexes `names` ('SENSOR:ID')."""

    track: np.ndarray          # int32 per row
    names: np.ndarray          # object array, one per track
    source_ids: np.ndarray     # object array, one per track
    track_class: np.ndarray    # object array, one per track (the most common class of its rows)
    cols: dict                 # column name -> numpy array, one value per row
    line: np.ndarray           # input line of each row
    by_track: np.ndarray | None = None  # row order by (track, time)
    track_aggs: dict | None = None      # per track: n, t0, t1, x0, x1, y0, y1 (set by the smoother)
    motion: dict | None = None          # smoothed columns in by_track order (not in cols)
    from_track: np.ndarray | None = None  # per row, its position in by_track (the inverse order)
    track_class_source: np.ndarray | None = None  # per track: input / default / inferred (classify.assign)

    def __len__(self) -> int:
        return len(self.track)


def georegister(rows: pd.DataFrame, sensor: str, model, origin, rejects, image_point: str = "foot",
                by_track=None) -> tuple[Obs, np.ndarray]:
    """Valid rows -> observations in the site's LVCS (and the rows' (track, time) order).

    Image boxes go through their foot point (bottom centre; `image_point = 'centre'` for top-down
    views) and the sensor's model, image points (u_px, v_px) likewise; ground rows carry LVCS
    metres (x_m, y_m[, z_m]) or WGS84 (lat_deg, lon_deg[, h_m]). Rows whose point does not reach
    the ground are rejected; so are rows `rejects` marks bad (duplicates). `by_track` may be a
    Future of that order (the duplicate check, still marking `rejects`): it is awaited before
    `rejects` is read."""
    n = len(rows)
    col = lambda c: rows[c].to_numpy(dtype=np.float64) if c in rows else None  # noqa: E731
    t_ns = rows["t_ns"].to_numpy()
    cols: dict[str, np.ndarray] = {}
    if "box_left_px" in rows:
        left, top, w, h = col("box_left_px"), col("box_top_px"), col("box_width_px"), col("box_height_px")
        u = left + 0.5 * w
        v = top + (h if image_point == "foot" else 0.5 * h)
        cols.update(box_left_px=left, box_top_px=top, box_width_px=w, box_height_px=h)
    elif "u_px" in rows:
        u, v = col("u_px"), col("v_px")
    else:
        u = v = None
    x_m = None  # the ground point's columns, if the model made them
    if u is not None:
        x_m, y_m, z_m = _image_to_ground(model, u, v, t_ns)
        cols.update(u_px=u, v_px=v)
        if getattr(model, "pixels", False):  # an image-only camera: pixels have no lat/lon (NULL)
            cols.update(lat_deg=np.full(n, np.nan), lon_deg=np.full(n, np.nan), h_m=np.full(n, np.nan))
        what = lambda i: f"image point ({u[i]:.1f}, {v[i]:.1f}) px does not reach the ground through sensor {sensor!r}'s model"  # noqa: E731
        xyz = None
    elif "x_m" in rows:
        z = col("z_m") if "z_m" in rows else np.zeros(n)
        xyz = np.column_stack([col("x_m"), col("y_m"), z])
        what = lambda i: f"ground point ({xyz[i, 0]}, {xyz[i, 1]}) m is not finite"  # noqa: E731
    elif "lat_deg" in rows:
        h_m = col("h_m") if "h_m" in rows else np.full(n, origin.h0_m)
        llh_in = np.column_stack([col("lat_deg"), col("lon_deg"), h_m])
        xyz = geo.geodetic_to_lvcs(origin.lat0_deg, origin.lon0_deg, origin.h0_m).apply(llh_in)
        cols.update(lat_deg=llh_in[:, 0], lon_deg=llh_in[:, 1], h_m=llh_in[:, 2])
        what = lambda i: f"lat/lon ({llh_in[i, 0]}, {llh_in[i, 1]}) does not convert to the site's LVCS"  # noqa: E731
    else:
        raise InputError("the reader produced neither image boxes nor ground positions")
    if hasattr(by_track, "result"):
        by_track = by_track.result()
    # contiguous columns: the smoother and the writer read them whole (and a test per column is
    # several times faster than one along the rows of (N, 3))
    if x_m is None:
        x_m, y_m, z_m = (np.ascontiguousarray(xyz[:, i]) for i in range(3))
    lines = rows["line"].to_numpy()
    _reject_unreached(lines, x_m, y_m, z_m, rejects, what)
    keep = rejects.ok[lines - 1] if n else np.zeros(0, bool)
    cols.update(x_m=x_m, y_m=y_m, z_m=z_m, t_ns=t_ns)
    del xyz, x_m, y_m, z_m
    if "frame" in rows:
        cols["frame"] = rows["frame"].to_numpy(np.int64)
    cols["quality"] = col("quality") if "quality" in rows else np.full(n, np.nan)
    src = rows["source_id"].cat
    code = src.codes.to_numpy().astype(np.int32)
    cls = rows["class"].cat
    cls_code = cls.codes.to_numpy()
    if not keep.all():
        # new positions of the kept rows; the (track, time) order survives the filter
        newpos = np.cumsum(keep) - 1
        by_track = newpos[by_track[keep[by_track]]] if by_track is not None else None
        cols = {k: a[keep] for k, a in cols.items()}
        code, cls_code, lines = code[keep], cls_code[keep], lines[keep]
    if by_track is None:
        by_track = _track_time_order(code, cols["t_ns"])
    # drop categories no kept row uses: a track is a track only if it has rows
    used = np.bincount(code, minlength=len(src.categories)) > 0 if len(code) else np.zeros(len(src.categories), bool)
    remap = np.cumsum(used) - 1
    if len(code) and not used.all():
        code = remap[code].astype(np.int32)
    source_ids = np.asarray(src.categories, dtype=object)[used]
    names = np.array([f"{sensor}:{s}" for s in source_ids], dtype=object)  # one per track
    track_class = _mode_per_track(code, cls_code, len(names), np.asarray(cls.categories, dtype=object))
    return Obs(code, names, source_ids, track_class, cols, lines, by_track), by_track


def _reject_unreached(lines, x_m, y_m, z_m, rejects, what) -> None:
    """Mark in `rejects` the rows (file lines `lines`) whose ground point is not finite, each with
    `what(row)` as its reason (rows already rejected keep their first reason)."""
    reach = np.isfinite(x_m)
    reach &= np.isfinite(y_m)
    reach &= np.isfinite(z_m)
    if not reach.all():
        bad = np.flatnonzero(~reach & rejects.ok[lines - 1])
        reason = np.full(rejects.n, None, dtype=object)
        reason[lines[bad] - 1] = [what(i) for i in bad]  # the failing rows only
        mask = np.zeros(rejects.n, dtype=bool)
        mask[lines[bad] - 1] = True
        rejects.add(mask, reason)


SPLIT_ROWS = 1 << 20


def _image_to_ground(model, u: np.ndarray, v: np.ndarray, t_ns: np.ndarray) -> tuple[np.ndarray, ...]:
    """LVCS metres x, y, z (contiguous columns) of image points through `model`; a row-wise
    model on a large input runs in two halves on two threads (numpy's array maths releases the
    GIL)."""
    n = len(u)
    if not getattr(model, "row_wise", False) or n < SPLIT_ROWS:  # SensorModel.row_wise: any split, same bits
        return _columns(model, np.column_stack([u, v]), t_ns)
    out = tuple(np.empty(n) for _ in range(3))
    mid = n // 2

    def part(lo, hi):
        for o, c in zip(out, _columns(model, np.column_stack([u[lo:hi], v[lo:hi]]), t_ns[lo:hi])):
            o[lo:hi] = c
    both(lambda: part(0, mid), lambda: part(mid, n))
    return out


def _columns(model, uv: np.ndarray, t_ns: np.ndarray) -> tuple[np.ndarray, ...]:
    if hasattr(model, "image_to_ground_columns"):
        return model.image_to_ground_columns(uv, t_ns)
    xyz = model.image_to_ground(uv, t_ns)  # a plug-in model without it
    return tuple(np.ascontiguousarray(xyz[:, i]) for i in range(3))


def _mode_per_track(track: np.ndarray, cls: np.ndarray, n_tracks: int, names: np.ndarray) -> np.ndarray:
    """The most common class of each track's rows (ties: the first class name in sort order)."""
    if n_tracks == 0:
        return np.zeros(0, dtype=object)
    k = len(names)
    if k == 1:  # one class (a format without classes): every track's
        return np.full(n_tracks, names[0], dtype=object)
    counts = np.bincount(track.astype(np.int64) * k + cls, minlength=n_tracks * k).reshape(n_tracks, k)
    order = np.argsort(names.astype(str))
    best = order[np.argmax(counts[:, order], axis=1)]
    return names[best]

def _track_time_order(code: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Row order by (track, time), stable: time order first (free when the file is time-sorted,
    as MOT files are), then a stable sort by track."""
    if len(t) and not (np.diff(t) >= 0).all():
        by_time = np.argsort(t, kind="stable")
        return by_time[_stable_argsort(code[by_time])]
    return _stable_argsort(code)


def _stable_argsort(code: np.ndarray) -> np.ndarray:
    # numpy's stable sort is a radix sort for 16-bit keys: linear, for files of < 65536 tracks
    if len(code) and 0 <= code.min() and code.max() < 1 << 16:
        return np.argsort(code.astype(np.uint16), kind="stable")
    return np.argsort(code, kind="stable")

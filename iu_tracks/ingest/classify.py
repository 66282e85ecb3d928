"""Mover class from size and speed, for tracks whose input gives none (`class_source = 'inferred'`).

Evidence, per track, all columnar:
- **Size** (image boxes only): the box's width in metres is the ground distance between its
  bottom corners through the sensor model; its height in metres is its height in pixels at the same
  scale (an upright mover at the foot point's depth has the same metres per pixel across and up, for
  a pinhole camera without roll). For a top-down view (`image_point = 'centre'`) the box is the
  mover's footprint: its two sides through the model. Medians over up to `SIZE_SAMPLES` rows.
  A box within `EDGE_PX` of the frame (the sensor's image size known) is no size sample: the frame
  cuts it, so its width is not the mover's (a car's sliver at the side edge is as narrow and tall
  as a person), and one cut at the bottom has no foot in view: its bottom row is farther than
  the foot, so the metres per pixel there are too large (people cut by VIRAT's bottom edge
  measured up to 1.29 m wide, 1 cm under the vehicle split). A track seen only so has no size.
- **Speed**: over a baseline of at least `BASELINE_S` (so position noise does not read as speed),
  the track's median and 90th percentile.

Decision (`decide`), every threshold derived from the physical sizes and speeds below, none fitted
to data: a split is half-way between the largest person and the smallest vehicle. (The labelled
sets it is measured on, tests/events/test_classify.py: VIRAT's misses were looked at when the
frame-edge rule was added, so VIRAT is not fully held out; SDD was looked at, nothing changed for
it; MOTChallenge TUD drove nothing.)
- Oblique view (`image_point = 'foot'`): a box at least `WIDTH_SPLIT_M` wide is a vehicle (any
  view of a car is at least its width); one no wider than the widest person (`PERSON_MAX_M`) is a
  person whatever its shape (squat: sitting, crouching, or hidden below the waist by a car; no
  view of a car is that narrow, and the frame's slivers are left out above), unless its median
  speed is faster than a person runs (`RUN_MPS`). In the band between the two widths, a box taller
  than wide (`ASPECT_SPLIT`) is a person; a squat one (a car partly hidden, two people side by side)
  is left to the speed: the aspect split is not lowered toward an upright car's 1.0, because a
  camera looking down sees a car's top too, so its box is taller than the car (by its length times
  the sine of the depression: VIRAT's car 010201_04.30, 1.58 m wide, has an aspect of 1.13).
- Top-down (`'centre'`): the footprint's longer side at least `TOPDOWN_SPLIT_M` is a vehicle (a
  car's length), a shorter one a person (unless it runs faster than a person).
- Size undecided or absent: a sustained `VEHICLE_SPEED_MPS` or more (90th percentile) is a
  vehicle, a walk (median and 90th percentile within `WALK_MPS`) a person; else `unknown` (the
  evidence is weak: a parked car seen without a box, a cyclist, a box of odd shape).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NS = 1_000_000_000
BASELINE_S = 1.0          # speeds over at least this long
SIZE_SAMPLES = 32         # rows per track whose boxes are projected
SPEED_SAMPLES = 64        # rows per track whose speed is measured
EDGE_PX = 5.0             # a box within this of the frame is cut by it (annotators and trackers clip boxes to
                          # the frame; the linker's border_px default): its size is not the mover's
# physical sizes (m) and speeds (m/s)
PERSON_MAX_M = 1.0          # a walking adult's box, across or from above: shoulders 0.45 m, arms and stride
PERSON_HEIGHT_MIN_M = 1.5   # a standing adult's height (a child or a sitting person: shorter, and narrower)
VEHICLE_WIDTH_MIN_M = 1.6   # a small car's width: the least any view of a car shows across
VEHICLE_HEIGHT_MAX_M = 1.6  # a car's height (vans and lorries are taller, and wider too)
VEHICLE_LENGTH_MIN_M = 3.5  # a small car's length: the longer side of its footprint from above
RUN_MPS = 3.5               # a person-sized box with a median speed above this is not a pedestrian (a jog is 2.5-3.5)
VEHICLE_SPEED_MPS = 4.0     # no size: a 90th percentile speed this high (14 km/h, beyond a run) is a vehicle
WALK_MPS = (0.3, 2.2)       # no size: median and 90th percentile within these (a stroll to a brisk walk) is a person
# the splits: half-way between the largest person and the smallest vehicle
WIDTH_SPLIT_M = (PERSON_MAX_M + VEHICLE_WIDTH_MIN_M) / 2                    # 1.3 m
TOPDOWN_SPLIT_M = (PERSON_MAX_M + VEHICLE_LENGTH_MIN_M) / 2                 # 2.25 m
ASPECT_SPLIT = (PERSON_HEIGHT_MIN_M / PERSON_MAX_M + VEHICLE_HEIGHT_MAX_M / VEHICLE_WIDTH_MIN_M) / 2  # 1.25


@dataclass(frozen=True)
class Evidence:
    """Per track: median box width / height in metres (NaN without boxes), speeds in m/s (NaN when
    the track is shorter than the baseline)."""

    width_m: np.ndarray
    height_m: np.ndarray
    aspect: np.ndarray        # box height / width in pixels
    speed_p50_mps: np.ndarray
    speed_p90_mps: np.ndarray


def track_speeds(track: np.ndarray, t_ns: np.ndarray, x_m: np.ndarray, y_m: np.ndarray, n_tracks: int,
                 order: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per track, the median and 90th percentile of the speed over >= BASELINE_S (NaN if none),
    from up to SPEED_SAMPLES rows of each track."""
    o = np.lexsort((t_ns, track)) if order is None else order
    tr, t = track[o].astype(np.int64), t_ns[o]
    if not len(t):
        return np.full(n_tracks, np.nan), np.full(n_tracks, np.nan)
    key = (tr << 40) + (t - t.min()) // 1000  # (track, us): sorted
    i = _sample_rows(tr, n_tracks, SPEED_SAMPLES)
    # each sampled row's partner: the first row of its track at least a baseline later
    j = np.minimum(np.searchsorted(key, key[i] + int(BASELINE_S * 1e6)), len(tr) - 1)
    ok = tr[j] == tr[i]
    oi, oj = o[i], o[j]
    with np.errstate(invalid="ignore", divide="ignore"):
        sp = np.hypot(x_m[oj] - x_m[oi], y_m[oj] - y_m[oi]) / ((t[j] - t[i]) / NS)
    sp = np.where(ok & np.isfinite(sp), sp, np.nan)
    return tuple(_quantiles(tr[i], sp, n_tracks, (0.5, 0.9)))


def _quantiles(track: np.ndarray, v: np.ndarray, n_tracks: int, qs) -> list[np.ndarray]:
    """Per-track quantiles of v (NaN ignored; NaN for a track without a finite value)."""
    fin = np.isfinite(v)
    tr, v = track[fin], v[fin]
    o = np.lexsort((v, tr))
    tr, v = tr[o], v[o]
    cnt = np.bincount(tr, minlength=n_tracks)
    start = np.r_[0, np.cumsum(cnt)[:-1]]
    out = []
    for q in qs:
        pos = start + np.floor(q * np.maximum(cnt - 1, 0)).astype(np.int64)
        out.append(np.where(cnt > 0, v[np.minimum(pos, max(len(v) - 1, 0))] if len(v) else np.nan, np.nan))
    return out


def _sample_rows(track: np.ndarray, n_tracks: int, most: int, grouped: np.ndarray | None = None) -> np.ndarray:
    """At most `most` rows of each track, spread over its rows in their order: the rows of rank
    0, s, 2s, ... within their track (s = ceil(rows / most)), grouped by track. `grouped`: the
    rows' stable order by track, if known (else sorted here; nothing to sort if `track` is)."""
    if grouped is not None:
        o = grouped
    elif len(track) < 2 or (track[1:] >= track[:-1]).all():
        o = None  # already grouped: the order is the identity
    else:
        o = np.argsort(track, kind="stable")
    cnt = np.bincount(track, minlength=n_tracks)
    start = np.cumsum(cnt) - cnt
    stride = np.maximum(-(-cnt // most), 1)
    take = np.where(cnt > 0, (cnt - 1) // stride + 1, 0)  # the ranks m * stride < cnt
    first = np.cumsum(take) - take
    step = np.arange(int(take.sum())) - np.repeat(first, take)
    pos = np.repeat(start, take) + step * np.repeat(stride, take)
    return pos if o is None else o[pos]


def box_sizes(track, n_tracks, boxes, model, t_ns, image_point="foot",
              image_size: tuple[int, int] | None = None,
              order: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per track: median box width and height in metres through `model`, and the pixel aspect, from
    up to SIZE_SAMPLES of its usable boxes: finite and positive, and (with `image_size`, W x H px)
    not within EDGE_PX of the frame (the frame cuts such a box: a size it shows is not the mover's).
    A track with no usable box has NaN sizes. `order`: the rows' stable order by track (by
    track, then as given), if known."""
    left, top, w, h = boxes
    ok = np.isfinite(w) & (w > 0) & np.isfinite(h) & (h > 0)
    if image_size is not None and image_size[0] and image_size[1]:
        W, H = image_size
        with np.errstate(invalid="ignore"):
            ok &= (left > EDGE_PX) & (top > EDGE_PX) & (left + w < W - EDGE_PX) & (top + h < H - EDGE_PX)
    if order is not None:  # the rows' stable order by track: the usable ones grouped without a sort
        grouped = order[ok[order]]
        rows = grouped[_sample_rows(track[grouped], n_tracks, SIZE_SAMPLES)]
    else:
        usable = np.flatnonzero(ok)
        rows = usable[_sample_rows(track[usable], n_tracks, SIZE_SAMPLES)]
    l_, t_, w_, h_, tt = left[rows], top[rows], w[rows], h[rows], t_ns[rows]
    if image_point == "centre":  # top-down: the footprint's two sides
        cy, cx = t_ + h_ / 2, l_ + w_ / 2
        pts = np.concatenate([np.column_stack([l_, cy]), np.column_stack([l_ + w_, cy]),
                              np.column_stack([cx, t_]), np.column_stack([cx, t_ + h_])])
    else:  # the bottom corners
        foot = t_ + h_
        pts = np.concatenate([np.column_stack([l_, foot]), np.column_stack([l_ + w_, foot])])
    g = np.asarray(model.image_to_ground(pts, np.tile(tt, len(pts) // max(len(tt), 1))), dtype=np.float64)
    n = len(rows)
    width = np.hypot(g[:n, 0] - g[n:2 * n, 0], g[:n, 1] - g[n:2 * n, 1])
    if image_point == "centre":
        height = np.hypot(g[2 * n:3 * n, 0] - g[3 * n:, 0], g[2 * n:3 * n, 1] - g[3 * n:, 1])
    else:
        height = h_ * width / w_
    tr = track[rows].astype(np.int64)
    wm, hm, asp = (_quantiles(tr, v, n_tracks, (0.5,))[0] for v in (width, height, h_ / w_))
    return wm, hm, asp


def evidence(track, n_tracks, t_ns, x_m, y_m, boxes=None, model=None, image_point="foot", order=None,
             image_size: tuple[int, int] | None = None) -> Evidence:
    """The size and speed evidence of every track (rows in any order; `order`: their (track, time)
    order; `image_size`: the camera's W x H px, if known, so boxes cut by the frame are left out)."""
    p50, p90 = track_speeds(track, t_ns, x_m, y_m, n_tracks, order)
    if boxes is not None and model is not None:
        wm, hm, asp = box_sizes(track, n_tracks, boxes, model, t_ns, image_point, image_size,
                                _stable_by_track(track, order))
    else:
        wm = hm = asp = np.full(n_tracks, np.nan)
    s = getattr(model, "px_per_m", None) if getattr(model, "pixels", False) else None
    if s:  # an image-only camera: its pixels in metres by its nominal scale (geo/sensors_image_only.py)
        wm, hm, p50, p90 = wm / s, hm / s, p50 / s, p90 / s
    return Evidence(wm, hm, asp, p50, p90)


def _stable_by_track(track: np.ndarray, order: np.ndarray | None) -> np.ndarray | None:
    """`order` if it is the rows' stable order by track (a (track, time) order is, when the rows
    come in time order), else None."""
    if order is None or len(order) < 2:
        return order
    tr = track[order]
    same = tr[1:] == tr[:-1]
    ok = (tr[1:] >= tr[:-1]).all() and (order[1:][same] > order[:-1][same]).all()
    return order if ok else None


def decide(ev: Evidence, image_point: str = "foot") -> np.ndarray:
    """person / vehicle / unknown per track (object array) from its evidence (rules above)."""
    w, h, a, p50, p90 = ev.width_m, ev.height_m, ev.aspect, ev.speed_p50_mps, ev.speed_p90_mps
    sized = np.isfinite(w) & np.isfinite(h)
    fast = p50 > RUN_MPS
    if image_point == "centre":
        veh = sized & (np.fmax(w, h) >= TOPDOWN_SPLIT_M)
        shaped = sized & ~veh  # a person's footprint
    else:
        veh = sized & (w >= WIDTH_SPLIT_M)
        # a person's size: no wider than a person, or in the band and taller than wide
        shaped = sized & ~veh & ((w <= PERSON_MAX_M) | (a >= ASPECT_SPLIT))
    per = shaped & ~fast
    open_ = ~veh & ~shaped  # size undecided (or none): the speed decides; a person's shape too fast: unknown
    lo, hi = WALK_MPS
    veh |= open_ & (p90 >= VEHICLE_SPEED_MPS)
    per |= open_ & ~veh & (p50 >= lo) & (p90 <= hi)
    out = np.full(len(w), "unknown", dtype=object)
    out[per] = "person"
    out[veh] = "vehicle"
    return out


def given_by_input(categories, default_class: str) -> bool:
    """True if the rows' classes (their categories) came from the input: a reader without a class
    column gives every row the default (the profile's [classes] default, or --class), one category."""
    cats = list(categories)
    return not (len(cats) <= 1 and (not cats or cats[0] == default_class))


def assign(obs, categories, default_class: str, model, image_point: str = "foot",
           image_size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(class, class_source) per track of an ingest's `obs` (pipeline.Obs; `categories`: its rows'
    class categories): `input` where the file
    gave classes, `default` where the profile or --class named one, else `inferred` from the
    tracks' size and speed (`unknown` where the evidence is weak; `image_size`: the sensor's W x H
    px, NULL-able, for the frame-edge test)."""
    n = len(obs.names)
    if given_by_input(categories, default_class):
        return obs.track_class, np.full(n, "input", dtype=object)
    if default_class != "unknown":
        return obs.track_class, np.full(n, "default", dtype=object)
    c = obs.cols
    boxes = (c["box_left_px"], c["box_top_px"], c["box_width_px"], c["box_height_px"]) if "box_width_px" in c else None
    ev = evidence(obs.track, n, c["t_ns"], c["x_m"], c["y_m"], boxes, model, image_point, obs.by_track, image_size)
    return decide(ev, image_point), np.full(n, "inferred", dtype=object)

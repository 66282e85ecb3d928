"""Format readers: a tracker's file -> the normalised box table, with every bad row rejected by line.

One small interface: a reader has a `name` and `read(path, opts) -> Parsed`. The normalised table
has one row per valid input row: line, source_id, frame, t_ns, box_left_px, box_top_px,
box_width_px, box_height_px, quality (NaN when the format has none), class.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import UsageError
from .fields import Rejects, number, read_lines, require, split_fields

# MOTChallenge 16/17/20 ground-truth class ids
MOT_CLASSES = {1: "person", 2: "person", 3: "vehicle", 4: "bicycle", 5: "motorbike", 6: "vehicle",
               7: "person", 8: "distractor", 9: "occluder", 10: "occluder", 11: "occluder", 12: "reflection"}
# VIRAT Release 2.0 object_type
VIRAT_CLASSES = {1: "person", 2: "vehicle", 3: "vehicle", 4: "object", 5: "bicycle"}

NS_PER_US = 1000


@dataclass(frozen=True)
class ReadOptions:
    """How to read a file: the clock and the class when the format has none."""

    fps: float | None = None        # frames per second
    start_ns: int | None = None     # UTC ns of the format's first frame (MOT frame 1, VIRAT frame 0)
    default_class: str = "unknown"  # class of tracks whose format carries none


@dataclass
class Parsed:
    rows: pd.DataFrame
    rejects: Rejects
    n_rows: int


def frame_times_ns(frame: np.ndarray, first_frame: int, opts: ReadOptions) -> np.ndarray:
    """Frame numbers -> UTC ns, rounded to whole microseconds (the store's resolution)."""
    if opts.fps is None or opts.start_ns is None:
        raise UsageError("this format is timed by frame number: give --fps and --start")
    if not opts.fps > 0:
        raise UsageError(f"--fps {opts.fps}: expected a positive number of frames per second")
    us = np.rint((frame - first_frame) * (1e6 / opts.fps)).astype(np.int64)
    return (opts.start_ns // NS_PER_US + us) * NS_PER_US


def _boxes(cols, rejects: Rejects, first: int):
    left = number(cols[first], "bb_left", rejects)
    top = number(cols[first + 1], "bb_top", rejects)
    width = number(cols[first + 2], "bb_width", rejects)
    height = number(cols[first + 3], "bb_height", rejects)
    require(width <= 0, rejects, "bb_width", width, "> 0")
    require(height <= 0, rejects, "bb_height", height, "> 0")
    return left, top, width, height


def _frame(col, rejects: Rejects, first_frame: int) -> np.ndarray:
    frame = number(col, "frame", rejects, integer=True)
    require(frame < first_frame, rejects, "frame", frame, f">= {first_frame}, frames are {first_frame}-based")
    return frame


class MotReader:
    """MOTChallenge CSV: `frame,id,bb_left,bb_top,bb_width,bb_height,conf,x,y,z` (detections and
    tracker output, 10 columns, or 7 without world coordinates) or the ground-truth form
    `frame,id,bb_left,bb_top,bb_width,bb_height,flag,class,visibility` (9 columns).
    Frames are 1-based: frame f is at start + (f - 1) / fps."""

    name = "mot"
    first_frame = 1

    def read(self, path: Path, opts: ReadOptions) -> Parsed:
        lines = read_lines(path)
        rejects = Rejects(len(lines))
        k, cols = split_fields(lines, ",", (6, 7, 9, 10), rejects)
        frame = _frame(cols[0], rejects, self.first_frame)
        ident = number(cols[1], "id", rejects, integer=True)
        require(ident < 0, rejects, "id", ident, ">= 0")
        left, top, width, height = _boxes(cols, rejects, 2)
        quality = number(cols[6], "conf", rejects) if k >= 7 else np.full(len(lines), np.nan)
        cls = np.full(len(lines), opts.default_class, dtype=object)
        if k == 9:
            code = number(cols[7], "class", rejects, integer=True)
            known = np.isin(code, list(MOT_CLASSES))
            require(~known, rejects, "class", code, f"a MOTChallenge class id in {sorted(MOT_CLASSES)}")
            cls = pd.Series(code).map(MOT_CLASSES).fillna(opts.default_class).to_numpy(dtype=object)
        return _parsed(lines, rejects, frame, self.first_frame, ident, left, top, width, height, quality, cls, opts)


class ViratReader:
    """VIRAT Release 2.0 `*.viratdata.objects.txt`: whitespace-separated
    `object_id duration frame bbox_left bbox_top bbox_w bbox_h object_type`, frames 0-based."""

    name = "virat"
    first_frame = 0

    def read(self, path: Path, opts: ReadOptions) -> Parsed:
        lines = read_lines(path)
        rejects = Rejects(len(lines))
        _, cols = split_fields(lines, None, (8,), rejects)
        ident = number(cols[0], "object_id", rejects, integer=True)
        require(ident < 0, rejects, "object_id", ident, ">= 0")
        frame = _frame(cols[2], rejects, self.first_frame)
        left, top, width, height = _boxes(cols, rejects, 3)
        code = number(cols[7], "object_type", rejects, integer=True)
        require(~np.isin(code, list(VIRAT_CLASSES)), rejects, "object_type", code,
                f"a VIRAT object type in {sorted(VIRAT_CLASSES)}")
        cls = pd.Series(code).map(VIRAT_CLASSES).fillna(opts.default_class).to_numpy(dtype=object)
        quality = np.full(len(lines), np.nan)
        return _parsed(lines, rejects, frame, self.first_frame, ident, left, top, width, height, quality, cls, opts)


def _parsed(lines, rejects, frame, first_frame, ident, left, top, width, height, quality, cls, opts) -> Parsed:
    ok = rejects.ok
    f = frame[ok].astype(np.int64)
    rows = pd.DataFrame({
        "line": np.flatnonzero(ok) + 1,
        "source_id": ident[ok].astype(np.int64).astype(str),
        "frame": f,
        "t_ns": frame_times_ns(f, first_frame, opts),
        "box_left_px": left[ok],
        "box_top_px": top[ok],
        "box_width_px": width[ok],
        "box_height_px": height[ok],
        "quality": quality[ok],
        "class": cls[ok],
    })
    return Parsed(rows=rows, rejects=rejects, n_rows=rejects.n_data)


READERS = {r.name: r for r in (MotReader(), ViratReader())}


def reader(name: str):
    try:
        return READERS[name]
    except KeyError:
        raise UsageError(f"--format {name!r}: expected one of {sorted(READERS)}") from None

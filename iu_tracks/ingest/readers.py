"""Format readers: a tracker's file -> the normalised table, with every bad row rejected by line.

One small interface: a reader has a `name`, `produces` ("observations" or "events") and
`read(path, opts) -> Parsed`. The normalised observation table has one row per valid input row:
line, source_id, frame (when the format has frames), t_ns, then an image box (box_left_px,
box_top_px, box_width_px, box_height_px), an image point (u_px, v_px), LVCS metres (x_m, y_m[,
z_m]) or WGS84 (lat_deg, lon_deg[, h_m]); quality (NaN when the format has none) and class.
Text ids and classes are pandas Categoricals: a million rows of ten tracks hold ten strings.

Built-in readers: MOTChallenge (`mot`), VIRAT objects (`virat`), VIRAT events + mapping
(`virat-events`, making events), UCY spline annotations (`vsp`); `TableReader` reads any delimited
text or Parquet file described by a profile (ingest/*.toml, see profile.py).
"""

from __future__ import annotations

import csv
import re
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from ..errors import InputError, UsageError
from .fields import (NUMBER_RE, Rejects, fast_numeric_block, field_counts, iter_line_blocks, number, read_lines,
                     require, split_fields, take_fields, _count_reasons)
from .profile import LENGTH_UNITS, Profile, offset_ns

# MOTChallenge 16/17/20 ground-truth class ids
MOT_CLASSES = {1: "person", 2: "person", 3: "vehicle", 4: "bicycle", 5: "motorbike", 6: "vehicle",
               7: "person", 8: "distractor", 9: "occluder", 10: "occluder", 11: "occluder", 12: "reflection"}
# VIRAT Release 2.0 object_type
VIRAT_CLASSES = {1: "person", 2: "vehicle", 3: "vehicle", 4: "object", 5: "bicycle"}
# VIRAT Release 2.0 event_type (docs: annotations/README_annotations.txt)
VIRAT_EVENTS = {1: "LOADING", 2: "UNLOADING", 3: "OPEN_TRUNK", 4: "CLOSE_TRUNK", 5: "GET_INTO_VEHICLE",
                6: "GET_OUT_OF_VEHICLE", 7: "GESTURING", 8: "DIGGING", 9: "CARRYING", 10: "RUNNING",
                11: "ENTERING_FACILITY", 12: "EXITING_FACILITY"}

NS_PER_US = 1000
NS_PER_S = 1_000_000_000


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
    first_frame: int | None = None                       # frame number of the video's first frame
    extra_rejects: list[str] = field(default_factory=list)  # file:line: reason of companion files
    n_skipped: int = 0
    skip_reasons: dict[str, int] = field(default_factory=dict)
    identities: bool = False  # the ids are annotated identities (ground truth): not linked unless asked


def frame_times_ns(frame: np.ndarray, first_frame: int, opts: ReadOptions) -> np.ndarray:
    """Frame numbers -> UTC ns, rounded to whole microseconds (the store's resolution)."""
    if opts.fps is None or opts.start_ns is None:
        raise UsageError("this format is timed by frame number: give --fps and --start")
    if not opts.fps > 0:
        raise UsageError(f"--fps {opts.fps}: expected a positive number of frames per second")
    step_us = 1e6 / opts.fps
    if frame.dtype.kind in "iu" and step_us.is_integer() and len(frame) and \
            int(np.abs(frame).max()) + abs(first_frame) < 2**52 // max(int(step_us), 1):
        # a whole number of us per frame (25 fps: 40000): integer maths gives the same values
        # as the float product rounded (exact below 2^53) in a third of the time
        us = (frame - first_frame) * int(step_us)
    else:
        us = np.rint((frame - first_frame) * step_us).astype(np.int64)
    return (opts.start_ns // NS_PER_US + us) * NS_PER_US


def categorical(values) -> pd.Categorical:
    """Integer ids, numpy strings or an Arrow string array -> a Categorical of text."""
    if isinstance(values, (pa.Array, pa.ChunkedArray)):
        enc = pc.dictionary_encode(values)
        if isinstance(enc, pa.ChunkedArray):
            enc = enc.combine_chunks()
        return pd.Categorical.from_codes(enc.indices.to_numpy(zero_copy_only=False).astype(np.int32),
                                         pd.Index(enc.dictionary.to_pylist(), dtype=object))
    values = np.asarray(values)
    if values.dtype.kind in "fiu":
        codes, uniq = pd.factorize(values.astype(np.int64))
        return pd.Categorical.from_codes(codes.astype(np.int32), pd.Index(np.asarray(uniq).astype(str), dtype=object))
    codes, uniq = pd.factorize(values)
    return pd.Categorical.from_codes(codes.astype(np.int32), pd.Index(np.asarray(uniq, dtype=object), dtype=object))


def constant_class(n: int, name: str) -> pd.Categorical:
    return pd.Categorical.from_codes(np.zeros(n, dtype=np.int32), pd.Index([name], dtype=object))


def _boxes(cols, rejects: Rejects, first: int, names=("bb_left", "bb_top", "bb_width", "bb_height")):
    left = number(cols[first], names[0], rejects)
    top = number(cols[first + 1], names[1], rejects)
    width = number(cols[first + 2], names[2], rejects)
    height = number(cols[first + 3], names[3], rejects)
    return left, top, width, height


def _check_boxes(width, height, rejects: Rejects, names=("bb_width", "bb_height")) -> None:
    require(width <= 0, rejects, names[0], width, "> 0")
    require(height <= 0, rejects, names[1], height, "> 0")


def _check_frame(frame, rejects: Rejects, first_frame: int, name="frame") -> None:
    require(frame < first_frame, rejects, name, frame, f">= {first_frame}, frames are {first_frame}-based")


def _first_field_count(buf: pa.Buffer, sep: bytes | None) -> int | None:
    """Fields in the first non-blank line of a block (None if the block has none)."""
    for raw in buf[: min(buf.size, 1 << 16)].to_pybytes().split(b"\n", 64)[:64]:
        s = raw.strip()
        if s:
            return len(s.split(sep)) if sep is not None else len(s.split())
    return None


def _concat_blocks(blocks: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate per-block columns one column at a time (peak memory: the result plus one column)."""
    if not blocks:
        return {}
    out = {}
    for name in list(blocks[0]):
        out[name] = np.concatenate([b.pop(name) for b in blocks]) if len(blocks) > 1 else blocks[0].pop(name)
    return out


class MotReader:
    """MOTChallenge CSV: `frame,id,bb_left,bb_top,bb_width,bb_height,conf,x,y,z` (detections and
    tracker output, 10 columns, or 7 without world coordinates) or the ground-truth form
    `frame,id,bb_left,bb_top,bb_width,bb_height,flag,class,visibility` (9 columns).
    Frames are 1-based: frame f is at start + (f - 1) / fps.

    Read in blocks of whole lines: a clean block is one typed Arrow CSV call, any other block is
    checked line by line; the columns are kept as float64 arrays (about 70 bytes per row)."""

    name = "mot"
    produces = "observations"
    first_frame = 1
    NCOLS = (6, 7, 9, 10)

    def read(self, path: Path, opts: ReadOptions) -> Parsed:
        blocks, parts, k = [], [], None
        # once the column count is known (first data block), the next blocks are parsed ahead in
        # two threads (Arrow releases the GIL) while this one is checked and the file read on;
        # blocks are taken in file order, so line numbers and reasons are those of a serial read
        ahead: deque = deque()
        with ThreadPoolExecutor(2) as pool:
            for buf in iter_line_blocks(path):
                if k is None:
                    k0 = _first_field_count(buf, b",")
                    if k0 is None:
                        lines = read_lines(buf)  # blank lines only
                        rj = Rejects(len(lines))
                        field_counts(lines, ",", rj)
                        parts.append(rj)
                        continue
                    k = k0 if k0 in self.NCOLS else None
                    k = self._block(buf, k, self._fast(buf, k), blocks, parts)
                    continue
                ahead.append((buf, pool.submit(self._fast, buf, k)))
                if len(ahead) > 2:  # memory: at most three blocks in flight
                    buf0, fast = ahead.popleft()
                    k = self._block(buf0, k, fast.result(), blocks, parts)
            while ahead:
                buf0, fast = ahead.popleft()
                k = self._block(buf0, k, fast.result(), blocks, parts)
        rejects = Rejects.concat(parts)
        k = k or 10
        cols = _concat_blocks(blocks) if blocks else {n: np.zeros(0) for n in self._names(k)}
        if len(parts) != len(blocks):  # leading blank-only blocks hold no columns
            pad = sum(p.n for p in parts[: len(parts) - len(blocks)])
            cols = {n: np.concatenate([np.full(pad, np.nan), v]) for n, v in cols.items()}
        return self._finish(cols, rejects, k, opts)

    def _fast(self, buf, k: int | None):
        """The block's columns by the one-call Arrow parse, or None (the per-line path decides)."""
        if not k:
            return None
        fast = fast_numeric_block(buf, ",", k, self._use(k), ints=tuple(self._integer_positions(k)))
        if fast is not None and not all(_integral(fast[j]) for j in self._integer_positions(k)):
            return None  # a fractional frame or id: the per-line path words its reason
        return fast

    def _block(self, buf, k: int | None, fast, blocks: list, parts: list) -> int:
        """Append one block's columns and rejects; returns the column count (fixed by the first
        data block)."""
        if fast is not None:
            cols = dict(zip(self._names(k), fast))
            rj = Rejects(len(fast[0]))
        else:
            lines = read_lines(buf)
            rj = Rejects(len(lines))
            k, fields = split_fields(lines, ",", self.NCOLS, rj, k=k)
            cols = self._slow(fields, k, rj)
        blocks.append(cols)
        parts.append(rj)
        return k

    @staticmethod
    def _use(k: int) -> list[int]:
        return list(range(6)) + ([6] if k >= 7 else []) + ([7] if k == 9 else [])

    @staticmethod
    def _integer_positions(k: int) -> list[int]:
        """Positions in the used columns of frame, id (and class in the 9-column form)."""
        return [0, 1] + ([7] if k == 9 else [])

    @staticmethod
    def _names(k: int) -> list[str]:
        return ["frame", "id", "left", "top", "width", "height"] + (["conf"] if k >= 7 else []) + \
            (["class"] if k == 9 else [])

    def _slow(self, fields, k, rj) -> dict[str, np.ndarray]:
        cols = {"frame": number(fields[0], "frame", rj, integer=True),
                "id": number(fields[1], "id", rj, integer=True)}
        cols["left"], cols["top"], cols["width"], cols["height"] = _boxes(fields, rj, 2)
        if k >= 7:
            cols["conf"] = number(fields[6], "conf", rj)
        if k == 9:
            cols["class"] = number(fields[7], "class", rj, integer=True)
        return cols

    def _finish(self, cols, rejects: Rejects, k: int, opts: ReadOptions) -> Parsed:
        n = rejects.n
        frame, ident = cols["frame"], cols["id"]  # integral: checked per block on either path
        _check_frame(frame, rejects, self.first_frame)
        require(ident < 0, rejects, "id", ident, ">= 0")
        _check_boxes(cols["width"], cols["height"], rejects)
        quality = cols.get("conf", np.full(n, np.nan))
        if k == 9:
            code = cols["class"]
            lut = _lookup(MOT_CLASSES)
            known = np.isin(code, list(MOT_CLASSES))
            require(~known & np.isfinite(code), rejects, "class", code, f"a MOTChallenge class id in {sorted(MOT_CLASSES)}")
        ok = rejects.ok
        if k == 9:
            cls = lut(code[ok])
        else:
            cls = constant_class(int(ok.sum()), opts.default_class)
        parsed = _parsed(rejects, ok, frame, self.first_frame, ident, cols["left"], cols["top"], cols["width"],
                         cols["height"], quality, cls, opts)
        parsed.identities = k == 9  # the ground-truth form: one id per annotated object
        return parsed


def _integral(values: np.ndarray) -> bool:
    if values.dtype.kind in "iu":
        return True
    return bool((values == np.floor(values)).all())


def _check_integral(values: np.ndarray, name: str, rejects: Rejects) -> None:
    """The fast path parses integers as float64: a non-integral value is rejected like the slow path."""
    frac = np.isfinite(values) & (values != np.floor(values))
    if frac.any():
        require(frac, rejects, name, values, "an integer")


def _lookup(table: dict[int, str]):
    """Integer codes -> Categorical of the table's names (vectorised)."""
    names = sorted(set(table.values()))
    index = {nm: i for i, nm in enumerate(names)}
    lut = np.full(max(table) + 1, -1, dtype=np.int32)
    for code, nm in table.items():
        lut[code] = index[nm]

    def apply(codes: np.ndarray) -> pd.Categorical:
        return pd.Categorical.from_codes(lut[codes.astype(np.int64)], pd.Index(names, dtype=object))
    return apply


VIRAT_CLIP_RE = re.compile(r"^VIRAT_S_(\d{6}_\d{2})_\d+_\d+\.viratdata\.")


def virat_clip(path: Path) -> str | None:
    """'010000_03' of VIRAT_S_010000_03_000442_000528.viratdata.*.txt (None for other names)."""
    m = VIRAT_CLIP_RE.match(Path(path).name)
    return m[1] if m else None


def virat_track_id(clip: str | None, object_id) -> str:
    """Object ids are unique within a clip only: tracks are named CLIP.ID, so several clips of a
    scene can share one sensor ('v0100:010000_03.5')."""
    return f"{clip}.{int(object_id)}" if clip else str(int(object_id))


class ViratReader:
    """VIRAT Release 2.0 `*.viratdata.objects.txt`: whitespace-separated
    `object_id duration frame bbox_left bbox_top bbox_w bbox_h object_type`, frames 0-based.
    Track ids are CLIP.OBJECT_ID (see virat_track_id) when the file has VIRAT's clip name."""

    name = "virat"
    produces = "observations"
    first_frame = 0

    def read(self, path: Path, opts: ReadOptions) -> Parsed:
        lines = read_lines(path)
        rejects = Rejects(len(lines))
        _, cols = split_fields(lines, None, (8,), rejects)
        ident = number(cols[0], "object_id", rejects, integer=True)
        require(ident < 0, rejects, "object_id", ident, ">= 0")
        frame = number(cols[2], "frame", rejects, integer=True)
        _check_frame(frame, rejects, self.first_frame)
        left, top, width, height = _boxes(cols, rejects, 3)
        _check_boxes(width, height, rejects)
        code = number(cols[7], "object_type", rejects, integer=True)
        require(~np.isin(code, list(VIRAT_CLASSES)) & np.isfinite(code), rejects, "object_type", code,
                f"a VIRAT object type in {sorted(VIRAT_CLASSES)}")
        ok = rejects.ok
        cls = _lookup(VIRAT_CLASSES)(code[ok])
        quality = np.full(len(lines), np.nan)
        parsed = _parsed(rejects, ok, frame, self.first_frame, ident, left, top, width, height, quality, cls, opts)
        parsed.identities = True  # annotations: an object id is one object
        clip = virat_clip(path)
        if clip:
            sid = parsed.rows["source_id"].cat
            parsed.rows["source_id"] = sid.rename_categories([virat_track_id(clip, c) for c in sid.categories])
        return parsed


def _parsed(rejects, ok, frame, first_frame, ident, left, top, width, height, quality, cls, opts) -> Parsed:
    every = bool(ok.all())
    sel = (lambda a: a) if every else (lambda a: a[ok])  # noqa: E731 (no copy when every row is good)
    f = sel(frame).astype(np.int64, copy=False)
    rows = pd.DataFrame({
        "line": np.arange(1, len(ok) + 1) if every else np.flatnonzero(ok) + 1,
        "source_id": categorical(sel(ident)),
        "frame": f,
        "t_ns": frame_times_ns(f, first_frame, opts),
        "box_left_px": sel(left),
        "box_top_px": sel(top),
        "box_width_px": sel(width),
        "box_height_px": sel(height),
        "quality": sel(quality),
        "class": cls,
    }, copy=False)
    return Parsed(rows=rows, rejects=rejects, n_rows=rejects.n_data, first_frame=first_frame)


# -- VIRAT events + mapping -------------------------------------------------------------------

VIRAT_SUFFIXES = (".viratdata.events.txt", ".viratdata.mapping.txt")


def _virat_pair(path: Path) -> tuple[Path | None, Path | None]:
    name = path.name
    for suffix in VIRAT_SUFFIXES:
        if name.endswith(suffix):
            clip = name[: -len(suffix)]
            ev, mp = (path.with_name(clip + s) for s in VIRAT_SUFFIXES)
            return (ev if ev.is_file() else None), (mp if mp.is_file() else None)
    raise InputError(f"{path}: a VIRAT events file is named CLIP.viratdata.events.txt (or .mapping.txt)")


class ViratEventsReader:
    """VIRAT Release 2.0 events: `CLIP.viratdata.events.txt` (one box per event per frame:
    event_id event_type duration start_frame end_frame current_frame left top width height) and
    `CLIP.viratdata.mapping.txt` (event_id event_type duration start_frame end_frame n_objects,
    then a 0/1 flag per object id 0, 1, ...). Either file may be given; the other is read when it
    is beside it. Each event becomes one row of `events`, type VIRAT_<NAME>, members the mapped
    objects' tracks ('SENSOR:OBJECT_ID', as the `virat` reader names them)."""

    name = "virat-events"
    produces = "events"
    first_frame = 0

    def read(self, path: Path, opts: ReadOptions) -> Parsed:
        ev_path, map_path = _virat_pair(path)
        clip = virat_clip(path)
        per_file: dict[Path, Rejects] = {}
        events = self._events(ev_path, per_file) if ev_path else None
        mapping = self._mapping(map_path, per_file) if map_path else None
        ids = sorted(set(events or {}) | set(mapping or {}))
        rows = []
        for eid in ids:  # one iteration per event (tens per clip)
            e, m = (events or {}).get(eid), (mapping or {}).get(eid)
            if e and m and (e["type"], e["start"], e["end"]) != (m["type"], m["start"], m["end"]):
                r = per_file[map_path]
                r.add(_one(r.n, m["line"] - 1), f"event {eid}: type/start/end ({m['type']}, {m['start']}, "
                      f"{m['end']}) disagree with the events file ({e['type']}, {e['start']}, {e['end']}); the "
                      "events file is used")
            src = e or m
            rows.append({"line": src["line"], "source_id": str(eid), "type": "VIRAT_" + VIRAT_EVENTS[src["type"]],
                         "start_frame": src["start"], "end_frame": src["end"],
                         "members": [virat_track_id(clip, o) for o in m["objects"]] if m else [],
                         "box": e["box"] if e else None,
                         "virat_type": src["type"]})
        df = pd.DataFrame(rows, columns=["line", "source_id", "type", "start_frame", "end_frame", "members", "box",
                                         "virat_type"])
        start = frame_times_ns(df["start_frame"].to_numpy(np.int64), self.first_frame, opts)
        end = frame_times_ns(df["end_frame"].to_numpy(np.int64), self.first_frame, opts)
        df["t_start_ns"], df["t_end_ns"] = start, end
        main = per_file.get(path) or Rejects(0)
        extra = [m for p, r in per_file.items() if p != path for m in r.messages(p)]
        n_rows = sum(r.n_data for r in per_file.values())
        return Parsed(rows=df, rejects=main, n_rows=n_rows, first_frame=self.first_frame, extra_rejects=extra)

    def _events(self, path: Path, per_file) -> dict:
        lines = read_lines(path)
        rj = Rejects(len(lines))
        per_file[path] = rj
        _, f = split_fields(lines, None, (10,), rj)
        names = ["event_id", "event_type", "duration", "start_frame", "end_frame", "current_frame",
                 "bbox_left", "bbox_top", "bbox_width", "bbox_height"]
        v = {n: number(f[i], n, rj, integer=i < 6) for i, n in enumerate(names)}
        _virat_event_checks(v, rj)
        require(v["bbox_width"] <= 0, rj, "bbox_width", v["bbox_width"], "> 0")
        require(v["bbox_height"] <= 0, rj, "bbox_height", v["bbox_height"], "> 0")
        cf = v["current_frame"]
        require((cf < v["start_frame"]) | (cf > v["end_frame"]), rj, "current_frame", cf,
                "within the event's start_frame..end_frame")
        return _group_events(v, rj)

    def _mapping(self, path: Path, per_file) -> dict:
        lines = read_lines(path)
        rj = Rejects(len(lines))
        per_file[path] = rj
        parts, counts = field_counts(lines, None, rj)
        require(~rj.blank & (counts < 6), rj, "number of columns", counts, ">= 6")
        k = int(counts.max()) if len(counts) else 6
        fields = take_fields(pc.if_else(pa.array(counts < k), _pad(parts, k), parts), np.ones(len(lines), bool), k)
        names = ["event_id", "event_type", "duration", "start_frame", "end_frame", "n_objects"]
        v = {n: number(fields[i], n, rj, integer=True) for i, n in enumerate(names)}
        _virat_event_checks(v, rj)
        flags = np.column_stack([number(fields[j], f"object flag (column {j + 1})", rj, integer=True)
                                 if j < k else np.zeros(len(lines)) for j in range(6, k)]) if k > 6 else np.zeros((len(lines), 0))
        present = np.arange(k - 6)[None, :] < (counts[:, None] - 6)
        bad_flag = present & np.isfinite(flags) & ~np.isin(flags, (0, 1))
        row_bad = bad_flag.any(axis=1)
        require(row_bad, rj, "an object flag", np.where(row_bad, flags[np.arange(len(lines)), bad_flag.argmax(axis=1)], 0),
                "0 or 1")
        n_set = np.where(present, flags == 1, False).sum(axis=1).astype(float)
        require(np.isfinite(v["n_objects"]) & (n_set != v["n_objects"]), rj, "n_objects", v["n_objects"],
                "the number of object flags set to 1 on the line")
        out = _group_events(v, rj)
        for eid, e in out.items():  # a few events per clip
            i = e["line"] - 1
            e["objects"] = [int(j) for j in np.flatnonzero(present[i] & (flags[i] == 1))]
        return out


def _pad(parts: pa.ListArray, k: int) -> pa.ListArray:
    """Each list padded with '0' to k items (mapping lines list flags only up to the last object)."""
    py = parts.to_pylist()  # mapping files are a few lines per clip
    return pa.array([p + ["0"] * (k - len(p)) for p in py], pa.list_(pa.string()))


def _one(n: int, i: int) -> np.ndarray:
    m = np.zeros(n, dtype=bool)
    m[i] = True
    return m


def _virat_event_checks(v, rj) -> None:
    t = v["event_type"]
    require(~np.isin(t, list(VIRAT_EVENTS)) & np.isfinite(t), rj, "event_type", t,
            f"a VIRAT event type in {sorted(VIRAT_EVENTS)}")
    require(v["start_frame"] < 0, rj, "start_frame", v["start_frame"], ">= 0, frames are 0-based")
    require(v["end_frame"] < v["start_frame"], rj, "end_frame", v["end_frame"], ">= start_frame")


def _group_events(v, rj) -> dict:
    """Valid rows -> {event_id: {type, start, end, line, box}}; a row disagreeing with its event's
    first row is rejected."""
    ok = rj.ok
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return {}
    eid = v["event_id"][idx].astype(np.int64)
    key = np.column_stack([v["event_type"][idx], v["start_frame"][idx], v["end_frame"][idx]]).astype(np.int64)
    order = np.lexsort((idx, eid))
    eid_s, idx_s, key_s = eid[order], idx[order], key[order]
    first = np.r_[True, eid_s[1:] != eid_s[:-1]]
    head = np.maximum.accumulate(np.where(first, np.arange(len(eid_s)), 0))
    differs = (key_s != key_s[head]).any(axis=1)
    if differs.any():
        bad = np.zeros(rj.n, dtype=bool)
        reason = np.full(rj.n, None, dtype=object)
        for i, h in zip(idx_s[differs], idx_s[head[differs]]):
            bad[i] = True
            reason[i] = f"event {int(v['event_id'][i])} has type/start/end that differ from line {h + 1}"
        rj.add(bad, reason)
    out = {}
    keep = ~differs
    has_box = "bbox_left" in v
    for g in np.split(np.flatnonzero(keep), np.flatnonzero(np.diff(eid_s[keep])) + 1):
        rows = idx_s[g]
        e = int(eid_s[g[0]])
        t, s, en = (int(x) for x in key_s[g[0]])
        rec = {"type": t, "start": s, "end": en, "line": int(rows[0]) + 1}
        if has_box:
            l, tp = v["bbox_left"][rows], v["bbox_top"][rows]
            r, b = l + v["bbox_width"][rows], tp + v["bbox_height"][rows]
            rec["box"] = [float(l.min()), float(tp.min()), float(r.max() - l.min()), float(b.max() - tp.min())]
        out[e] = rec
    return out


# -- UCY spline annotations ----------------------------------------------------------------------

VSP_HEADER_RE = r"^\s*(?P<n>\d+)\s*-\s*(?P<what>the number of splines|Num of control points)\s*$"
VSP_POINT_RE = r"^\s*(?P<x>\S+)\s+(?P<y>\S+)\s+(?P<frame>\S+)\s+(?P<gaze>\S+)\s*-\s*\(2D point, m_id\)\s*$"


class VspReader:
    """UCY 'Crowds by Example' `annotation.vsp`: a count of splines, then per spline a line
    `N - Num of control points` and N lines `x y frame gaze_deg - (2D point, m_id)`; x, y are
    pixels from the frame centre (the sensor's homography maps them, e.g. zara01's H.txt), frames
    are 0-based. Each spline's control points become one track, id = its 1-based number."""

    name = "vsp"
    produces = "observations"
    first_frame = 0

    def read(self, path: Path, opts: ReadOptions) -> Parsed:
        lines = read_lines(path)
        rj = Rejects(len(lines))
        rj.blank |= pc.equal(pc.utf8_trim_whitespace(lines), "").to_numpy(zero_copy_only=False)
        head = pc.extract_regex(lines, VSP_HEADER_RE)
        is_head = head.is_valid().to_numpy(zero_copy_only=False)
        point = pc.extract_regex(lines, VSP_POINT_RE)
        is_point = point.is_valid().to_numpy(zero_copy_only=False)
        rj.add(~is_head & ~is_point & ~rj.blank, "expected 'N - Num of control points' or "
               "'x y frame gaze - (2D point, m_id)'")
        # header lines hold no observation: checked, then counted as blank
        count = pc.cast(pc.fill_null(pc.struct_field(head, [0]), "0"), pa.float64()).to_numpy(zero_copy_only=False)
        count = np.where(is_head, count, np.nan)
        is_spline = is_head & pc.fill_null(pc.equal(pc.struct_field(head, [1]), "Num of control points"),
                                           False).to_numpy(zero_copy_only=False)
        spline = np.cumsum(is_spline)
        fields = [pc.struct_field(point, [j]) for j in range(4)] if is_point.any() else None
        cols = {}
        for j, nm in enumerate(("x_px", "y_px", "frame", "gaze_deg")):
            col = pc.if_else(pa.array(is_point), pc.fill_null(fields[j], "0"), "0") if fields else pa.array(["0"] * len(lines))
            cols[nm] = number(col, nm, rj, integer=nm == "frame")
        require(is_point & (spline == 0), rj, "spline", spline, "a control point after a 'Num of control points' line")
        _check_frame(np.where(is_point, cols["frame"], 0), rj, 0)
        # each spline header must announce the points that follow it
        have = np.bincount(spline[is_point & rj.ok], minlength=int(spline.max()) + 1)
        said = np.zeros(int(spline.max()) + 1)
        said[spline[is_spline]] = count[is_spline]
        bad_head = is_spline & (have[spline] != said[spline])
        require(bad_head, rj, "Num of control points", count,
                "the number of point lines that follow (" + ", ".join(
                    f"spline {int(s)}: {int(have[s])}" for s in np.unique(spline[bad_head])[:3]) + ")")
        n_splines = count[is_head & ~is_spline]
        if n_splines.size and np.isfinite(n_splines[0]) and int(n_splines[0]) != int(is_spline.sum()):
            first = int(np.flatnonzero(is_head & ~is_spline)[0])
            rj.add(_one(rj.n, first), f"the file says {int(n_splines[0])} splines, it has {int(is_spline.sum())}")
        rj.blank |= is_head & rj.ok
        rj.blank |= ~is_point & rj.ok
        ok = rj.ok
        f = cols["frame"][ok].astype(np.int64)
        rows = pd.DataFrame({
            "line": np.flatnonzero(ok) + 1,
            "source_id": categorical(spline[ok]),
            "frame": f,
            "t_ns": frame_times_ns(f, self.first_frame, opts),
            "u_px": cols["x_px"][ok],
            "v_px": cols["y_px"][ok],
            "quality": np.full(int(ok.sum()), np.nan),
            "class": constant_class(int(ok.sum()), opts.default_class if opts.default_class != "unknown" else "person"),
        }, copy=False)
        return Parsed(rows=rows, rejects=rj, n_rows=int(is_point.sum()), first_frame=self.first_frame)


# -- the generic, profile-driven reader -------------------------------------------------------

NUMERIC_FIELDS = ("frame", "x_m", "y_m", "z_m", "lat_deg", "lon_deg", "h_m", "box_left_px", "box_top_px",
                  "box_width_px", "box_height_px", "box_right_px", "box_bottom_px", "u_px", "v_px", "quality")
EPOCH_SCALE = {"epoch_s": 1e9, "epoch_ms": 1e6, "epoch_us": 1e3, "epoch_ns": 1.0}
ZONE_RE = r"(Z|z|[+-]\d\d(:?\d\d)?)$"


class TableReader:
    """Any delimited text or Parquet file, as a profile's [source] / [columns] / [time] /
    [coords] / [classes] / [[skip]] describe it (see profile.py)."""

    produces = "observations"

    def __init__(self, profile: Profile):
        self.profile = profile
        self.name = profile.name
        self.first_frame = profile.time.first_frame

    # reading ---------------------------------------------------------------------------------
    def read(self, path: Path, opts: ReadOptions) -> Parsed:
        p = self.profile
        if p.source.kind == "parquet":
            blocks, rejects = self._read_parquet(path)
        else:
            blocks, rejects = self._read_text(path)
        vals = {}
        for name in blocks[0] if blocks else self._wanted():
            parts = [b[name] for b in blocks]
            vals[name] = _concat_any(parts)
        return self._finish(vals, rejects, opts)

    def _wanted(self) -> dict[str, tuple]:
        p = self.profile
        want = {k: v for k, v in p.columns.refs.items()}
        for i, s in enumerate(p.skip):
            want[f"skip{i}"] = (s.column,)
        return want

    def _read_text(self, path: Path):
        p = self.profile
        sep = None if p.source.delimiter == "whitespace" else p.source.delimiter
        blocks, parts = [], []
        k = index = None
        line0 = 0
        for buf in iter_line_blocks(path):
            lines = read_lines(buf)
            rj = Rejects(len(lines))
            rel = np.arange(len(lines)) + line0
            rj.blank |= rel < p.source.skip_lines
            if p.source.comment:
                rj.blank |= pc.starts_with(pc.utf8_ltrim_whitespace(lines), p.source.comment).to_numpy(zero_copy_only=False)
            if p.source.kind == "csv":
                fields_list, counts = _split_csv(lines, sep or ",", rj)
            else:
                fields_list, counts = field_counts(lines, sep, rj)
            if index is None and p.source.header:
                hdr = np.flatnonzero(~rj.blank)
                if hdr.size:
                    h = int(hdr[0])
                    names = [_unquote(s.strip()) for s in fields_list[h].as_py()]
                    index = self._index_by_name(names, path)
                    k = len(names)
                    rj.blank[h] = True
            if index is None and not p.source.header:
                index = self._index_by_number()
            data = ~rj.blank
            if k is None and data.any():
                k = int(np.bincount(counts[data]).argmax())
            if k is not None:
                bad = data & (counts != k)
                rj.add(bad, _count_reasons(counts, bad, k))
                fields = take_fields(fields_list, counts == k, k)
                need = max(index.values(), default=-1) + 1 if index else 0
                if need > k:
                    raise InputError(f"{path}: the profile {p.name!r} reads column {need}, the file has {k} columns")
                blocks.append(self._block_values(fields, index, rj))
            else:
                blocks.append(None)
            parts.append(rj)
            line0 += len(lines)
        rejects = Rejects.concat(parts)
        filled = [b for b in blocks if b is not None]
        if filled and len(filled) != len(blocks):
            tmpl = filled[0]
            blocks = [b if b is not None else {n: _empty_like(v, parts[i].n) for n, v in tmpl.items()}
                      for i, b in enumerate(blocks)]
        return [b for b in blocks if b is not None], rejects

    def _index_by_number(self) -> dict[str, int]:
        return {key: int(ref) - 1 for key, refs in self._wanted().items() for ref in refs[:1]} | {
            f"{key}#{j}": int(ref) - 1 for key, refs in self._wanted().items() for j, ref in enumerate(refs) if j}

    def _index_by_name(self, names: list[str], path: Path) -> dict[str, int]:
        out = {}
        for key, refs in self._wanted().items():
            for j, ref in enumerate(refs):
                if isinstance(ref, int):
                    col = ref - 1
                elif ref in names:
                    col = names.index(ref)
                else:
                    raise InputError(f"{path}: the profile {self.profile.name!r} maps {key} to column {ref!r}, "
                                     f"which the header does not have (it has {', '.join(names)})")
                out[key if j == 0 else f"{key}#{j}"] = col
        return out

    def _read_parquet(self, path: Path):
        import pyarrow.parquet as pq

        try:
            pf = pq.ParquetFile(path)
        except (OSError, pa.ArrowInvalid) as exc:
            raise InputError(f"{path}: not a readable Parquet file: {exc}") from None
        names = pf.schema_arrow.names
        index = self._index_by_name(names, path)
        cols = sorted(set(index.values()))
        blocks, parts = [], []
        for batch in pf.iter_batches(batch_size=1 << 20, columns=[names[c] for c in cols]):
            rj = Rejects(batch.num_rows)
            fields = {c: batch.column(names[c]) for c in cols}
            blocks.append(self._block_values(fields, index, rj))
            parts.append(rj)
        return blocks, Rejects.concat(parts)

    # converting ------------------------------------------------------------------------------
    def _label(self, key: str) -> str:
        ref = self.profile.columns.get(key) if not key.startswith("skip") else None
        if ref is None:
            return key
        return f"{key} (column {ref!r})" if isinstance(ref, str) else f"{key} (column {ref})"

    def _block_values(self, fields, index: dict[str, int], rj: Rejects) -> dict:
        """One block's fields -> typed values (NaN / None where rejected)."""
        p = self.profile
        out = {}
        text = lambda c: _as_text(fields[c])  # noqa: E731
        # skip rules first: a skipped row is not checked further
        for i, s in enumerate(p.skip):
            v = pc.utf8_trim_whitespace(_unquote_arr(text(index[f"skip{i}"])))
            mask = pc.is_in(v, pa.array(list(s.equals), pa.string())).to_numpy(zero_copy_only=False)
            out[f"skip{i}"] = mask
            rj.skip(mask)
        for key in p.columns.refs:
            col = fields[index[key]]
            if key in NUMERIC_FIELDS:
                out[key] = _number_any(col, self._label(key), rj, integer=key == "frame")
            elif key == "time":
                out[key] = self._time(col, rj)
            elif key == "id":
                parts = [_unquote_arr(text(index[key]))] + [_unquote_arr(text(index[f"id#{j}"]))
                                                            for j in range(1, len(p.columns.refs["id"]))]
                parts = [pc.utf8_trim_whitespace(x) for x in parts]
                for j, part in enumerate(parts):  # every part of a multi-column id must be there
                    ref = p.columns.refs["id"][j]
                    empty = pc.equal(pc.utf8_length(part), 0).to_numpy(zero_copy_only=False)
                    rj.add(empty, f"id (column {ref!r}) is empty" if isinstance(ref, str) else f"id (column {ref}) is empty")
                ident = parts[0] if len(parts) == 1 else pc.binary_join_element_wise(*parts, p.columns.id_separator)
                out[key] = ident
            elif key == "class":
                out[key] = pc.utf8_trim_whitespace(_unquote_arr(text(index[key])))
        return out

    def _time(self, col, rj: Rejects) -> np.ndarray:
        t = self.profile.time
        label = self._label("time")
        if t.base in EPOCH_SCALE:
            v = _number_any(col, label, rj)
            ns = np.rint(v * EPOCH_SCALE[t.base])
            out = np.where(np.isfinite(ns), ns, 0).astype(np.int64)
            return out
        s = pc.utf8_trim_whitespace(_unquote_arr(_as_text(col)))
        if t.base == "strptime":
            parsed = pc.strptime(s, format=t.format, unit="us", error_is_null=True)
            us = pc.cast(parsed, pa.int64()).to_numpy(zero_copy_only=False)
            bad = parsed.is_null().to_numpy(zero_copy_only=False)
            _reject_text(s, bad, rj, f"{label} does not match the format {t.format!r}")
            ns = np.where(bad, 0, us).astype(np.int64) * NS_PER_US - t.offset_ns
            return ns
        # iso: DuckDB's parser takes 'T' or ' ', fractions, 'Z' and offsets
        import duckdb

        con = duckdb.connect()
        con.execute("SET TimeZone = 'UTC'")
        tbl = pa.table({"s": s})
        res = con.execute("SELECT epoch_us(TRY_CAST(s AS TIMESTAMPTZ)) FROM tbl").to_arrow_table().column(0)
        con.close()
        bad = res.is_null().to_numpy(zero_copy_only=False)
        _reject_text(s, bad, rj, f"{label} is not an ISO 8601 time")
        us = pc.fill_null(res, 0).to_numpy(zero_copy_only=False).astype(np.int64)
        zoned = pc.match_substring_regex(s, ZONE_RE).to_numpy(zero_copy_only=False)
        return us * NS_PER_US - np.where(zoned, 0, t.offset_ns)

    def _finish(self, v: dict, rejects: Rejects, opts: ReadOptions) -> Parsed:
        p = self.profile
        n = rejects.n
        c = p.columns
        nan = lambda: np.full(n, np.nan)  # noqa: E731
        out = {}
        if "frame" in v:
            frame = v["frame"]
            if p.time.base == "frame":
                _check_frame(frame, rejects, p.time.first_frame, self._label("frame"))
        if p.coords.frame == "image" and "box_left_px" in c:
            left, top = v["box_left_px"], v["box_top_px"]
            width = v["box_width_px"] if "box_width_px" in c else v["box_right_px"] - left
            height = v["box_height_px"] if "box_height_px" in c else v["box_bottom_px"] - top
            wname = self._label("box_width_px") if "box_width_px" in c else f"box width ({self._label('box_right_px')} - left)"
            hname = self._label("box_height_px") if "box_height_px" in c else f"box height ({self._label('box_bottom_px')} - top)"
            _check_boxes(width, height, rejects, (wname, hname))
            out.update(box_left_px=left, box_top_px=top, box_width_px=width, box_height_px=height)
        elif p.coords.frame == "image":
            out.update(u_px=v["u_px"], v_px=v["v_px"])
        elif p.coords.frame == "lvcs":
            s = LENGTH_UNITS[p.coords.length_unit]
            out.update(x_m=v["x_m"] * s, y_m=v["y_m"] * s)
            if "z_m" in c:
                out["z_m"] = v["z_m"] * s
        else:
            lat, lon = v["lat_deg"], v["lon_deg"]
            require(np.abs(lat) > 90, rejects, self._label("lat_deg"), lat, "a latitude in [-90, 90]")
            require(np.abs(lon) > 180, rejects, self._label("lon_deg"), lon, "a longitude in [-180, 180]")
            out.update(lat_deg=lat, lon_deg=lon)
            if "h_m" in c:
                out["h_m"] = v["h_m"]
        quality = v["quality"] if "quality" in c else nan()
        cls_arr = self._classes(v.get("class"), rejects, opts, n)
        skip_reasons = {}
        for i, s in enumerate(p.skip):
            skip_reasons[s.reason] = int((v[f"skip{i}"] & rejects.skipped).sum())
        ids = _integral_ids(categorical(v["id"]))
        plus = np.array(["+" in str(c) for c in ids.categories], dtype=bool)  # one per distinct id
        if plus.any():
            require(plus[ids.codes], rejects, self._label("id"), np.asarray(ids.categories, dtype=object)[ids.codes],
                    "no '+', which joins the fragments of a linked track")
        ok = rejects.ok
        rows = {"line": np.flatnonzero(ok) + 1, "source_id": _compact(ids[ok])}
        if p.time.base == "frame":
            f = v["frame"][ok].astype(np.int64)
            rows["frame"] = f
            fo = ReadOptions(fps=opts.fps or p.time.fps, start_ns=opts.start_ns, default_class=opts.default_class)
            rows["t_ns"] = frame_times_ns(f, p.time.first_frame, fo)
        else:
            if "frame" in v:
                rows["frame"] = v["frame"][ok].astype(np.int64)
            rows["t_ns"] = v["time"][ok]
        for k, a in out.items():
            rows[k] = a[ok]
        rows["quality"] = quality[ok]
        rows["class"] = cls_arr[ok] if not isinstance(cls_arr, pd.Categorical) else cls_arr[ok]
        df = pd.DataFrame(rows, copy=False)
        return Parsed(rows=df, rejects=rejects, n_rows=rejects.n_data,
                      first_frame=p.time.first_frame if p.time.base == "frame" or "frame" in v else None,
                      n_skipped=rejects.n_skipped, skip_reasons=skip_reasons)

    def _classes(self, raw, rejects: Rejects, opts: ReadOptions, n: int) -> pd.Categorical:
        cl = self.profile.classes
        default = opts.default_class if opts.default_class != "unknown" else cl.default
        if raw is None:
            return constant_class(n, default)
        cat = categorical(raw)
        if not cl.map:
            return cat
        names = list(cat.categories)
        mapped = [cl.map.get(x) for x in names]
        unknown = np.array([m is None for m in mapped], dtype=bool)
        if unknown.any() and cl.unknown == "reject":
            bad = unknown[cat.codes]
            require(bad, rejects, self._label("class"), np.asarray(names, dtype=object)[cat.codes],
                    f"one of {', '.join(sorted(cl.map))} (the profile's [classes] map)")
        fill = {"default": default}.get(cl.unknown)
        final = [m if m is not None else (fill if fill else x) for m, x in zip(mapped, names)]
        cats = sorted(set(final))
        lut = np.array([cats.index(f) for f in final], dtype=np.int32)
        return pd.Categorical.from_codes(lut[cat.codes], pd.Index(cats, dtype=object))


def _integral_ids(cat: pd.Categorical) -> pd.Categorical:
    """Ids written as numbers with a fraction or exponent ('1.0000000e+00', as in ETH/UCY obsmat)
    read as the integer they are ('1'); other ids ('0042', 'A7') stay as written."""
    names = np.asarray(cat.categories, dtype=object)
    if not len(names):
        return cat
    s = pd.Series(names, dtype=object)
    numeric = s.str.fullmatch(r"[-+]?(\d+\.\d*|\d*\.\d+|\d+(\.\d*)?[eE][-+]?\d+)").fillna(False).to_numpy(bool)
    if not numeric.any():
        return cat
    val = pd.to_numeric(s[numeric], errors="coerce").to_numpy(np.float64)
    whole = np.isfinite(val) & (val == np.floor(val)) & (np.abs(val) < 2**53)
    new = names.copy()
    idx = np.flatnonzero(numeric)[whole]
    new[idx] = [str(int(x)) for x in val[whole]]
    uniq, inv = np.unique(new.astype(str), return_inverse=True)
    if len(uniq) != len(new):  # '1' and '1.0' are one id
        return pd.Categorical.from_codes(inv[cat.codes].astype(np.int32), pd.Index(uniq.astype(object), dtype=object))
    return pd.Categorical.from_codes(cat.codes, pd.Index(new, dtype=object))


def _compact(cat: pd.Categorical) -> pd.Categorical:
    """Drop the categories no row uses (rejected rows' ids)."""
    return cat.remove_unused_categories()


def _concat_any(parts):
    if not parts:
        return np.zeros(0)
    if isinstance(parts[0], (pa.Array, pa.ChunkedArray)):
        return pa.chunked_array([p if isinstance(p, pa.Array) else p.combine_chunks() for p in parts]).combine_chunks()
    return np.concatenate(parts)


def _empty_like(v, n):
    if isinstance(v, (pa.Array, pa.ChunkedArray)):
        return pa.array([""] * n, pa.string())
    return np.full(n, np.nan) if v.dtype.kind == "f" else np.zeros(n, dtype=v.dtype)


def _as_text(col) -> pa.Array:
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
        return pc.fill_null(col.cast(pa.string()), "")
    return pc.fill_null(pc.cast(col, pa.string()), "")


def _unquote(s: str) -> str:
    return s[1:-1].replace('""', '"') if len(s) >= 2 and s[0] == s[-1] == '"' else s


def _unquote_arr(col: pa.Array) -> pa.Array:
    return pc.replace_substring_regex(col, r'^\s*"(.*)"\s*$', r"\1")


def _number_any(col, label: str, rj: Rejects, integer: bool = False) -> np.ndarray:
    """A text or typed (Parquet) column as float64, bad values rejected with the column's label."""
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    if pa.types.is_floating(col.type) or pa.types.is_integer(col.type):
        nulls = col.is_null().to_numpy(zero_copy_only=False)
        v = pc.cast(col, pa.float64()).to_numpy(zero_copy_only=False).copy()
        rj.add(nulls, f"{label} is missing (null)")
        bad = ~np.isfinite(v) & ~nulls
        require(bad, rj, label, v, "a finite number")
        if integer:
            _check_integral(v, label, rj)
        v[nulls | bad] = np.nan
        return v
    return number(pc.utf8_trim_whitespace(_unquote_arr(_as_text(col))), label, rj, integer=integer)


def _reject_text(col: pa.Array, bad: np.ndarray, rj: Rejects, what: str) -> None:
    idx = np.flatnonzero(bad & rj.ok)
    if idx.size == 0:
        return
    reason = np.full(len(bad), None, dtype=object)
    reason[idx] = [f"{what}: {v!r}" for v in pc.take(col, pa.array(idx)).to_pylist()]
    rj.add(bad, reason)


def _split_csv(lines: pa.StringArray, sep: str, rj: Rejects):
    """Split quoted CSV lines: lines without quotes split columnar; quoted fields that hold no
    delimiter lose their quotes columnar too; the few lines with a delimiter or an escaped quote
    inside quotes go through Python's csv module. A quote left open at the line end is rejected
    (a value spanning lines is not supported)."""
    n_quotes = pc.subtract(pc.utf8_length(lines), pc.utf8_length(pc.replace_substring(lines, '"', "")))
    odd = pc.equal(pc.bit_wise_and(n_quotes, 1), 1).to_numpy(zero_copy_only=False)
    rj.add(odd & ~rj.blank, "unbalanced quotes (a quoted value must end on its line)")
    esc = re.escape(sep)
    tricky = pc.match_substring_regex(lines, f'"[^"]*{esc}[^"]*"|""').to_numpy(zero_copy_only=False) & ~odd
    simple = pc.replace_substring(lines, '"', "")
    parts, counts = field_counts(pc.if_else(pa.array(odd), "", simple), sep, rj)
    rj.blank &= ~odd  # an unbalanced line is a rejected row, not a blank one
    if tricky.any():
        idx = np.flatnonzero(tricky)
        py = parts.to_pylist()
        for i, text in zip(idx, pc.take(lines, pa.array(idx)).to_pylist()):  # only the tricky lines
            py[i] = next(csv.reader([text], delimiter=sep))
        parts = pa.array(py, pa.list_(pa.string()))
        counts = pc.list_value_length(parts).to_numpy(zero_copy_only=False)
    return parts, counts


def reader_for(profile: Profile):
    """The reader a profile names."""
    builtin = {"mot": MotReader, "virat": ViratReader, "virat-events": ViratEventsReader, "vsp": VspReader}
    if profile.reader in builtin:
        return builtin[profile.reader]()
    return TableReader(profile)


READERS = {r.name: r for r in (MotReader(), ViratReader(), ViratEventsReader(), VspReader())}


def reader(name: str):
    try:
        return READERS[name]
    except KeyError:
        raise UsageError(f"--format {name!r}: expected one of {sorted(READERS)}") from None


__all__ = ["MOT_CLASSES", "NUMBER_RE", "Parsed", "ReadOptions", "READERS", "TableReader", "frame_times_ns",
           "reader", "reader_for"]

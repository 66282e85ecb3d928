"""Observations, one streamed window at a time, into the batched mover entities.

A window arrives sorted by sensor, class, time and track. Each (sensor, class) slice becomes one
`send_columns` per entity: one row per instant, the instants' tracks as instances. Per entity:
    camera boxes    /cameras/S/boxes/C              Boxes2D, label = track id without 'S:'
    ground          /ground/lvcs/tracks/S/C/positions Points2D, LVCS metres, label = track id
    ground trails   /ground/lvcs/tracks/S/C/trails    LineStrips2D, one segment per sample
    map             /map/tracks/S/C/positions        GeoPoints (lat, lon)
    map trails      /map/tracks/S/C/trails           GeoLineStrings, one segment per sample
A trail is drawn as one segment from a track's previous sample to each sample (none across a
gap longer than max_gap_s); the views show the segments of the last trail_s seconds.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import rerun as rr

from . import columns as C
from . import entities as E
from .layout import Layout
from .source import NS_PER_S, Scene


def _np(table: pa.Table, name: str, dtype=np.float64, fill=np.nan) -> np.ndarray:
    col = table.column(name)
    if col.null_count:
        col = pc.fill_null(col, fill)
    return col.to_numpy().astype(dtype, copy=False)


def _valid(table: pa.Table, *names: str) -> np.ndarray | None:
    """Rows where every column is non-null; None when that is every row."""
    mask = None
    for name in names:
        col = table.column(name)
        if col.null_count == 0:
            continue
        m = pc.is_valid(col).to_numpy(zero_copy_only=False)
        mask = m if mask is None else mask & m
    return mask


class ObservationStream:
    """Logs observation windows into the batched entities; counts instances per entity."""

    def __init__(self, rec: rr.RecordingStream, layout: Layout, scene: Scene):
        self.rec = rec
        self.layout = layout
        self.scene = scene
        self.instances: Counter[str] = Counter()
        self.rows: Counter[str] = Counter()
        self.selected = pa.array(list(scene.selection.tracks), type=pa.utf8())
        self.max_gap_ns = int(layout.params.max_gap_s * NS_PER_S)
        self.frame_notes: set[str] = set()

    def log_window(self, table: pa.Table) -> int:
        n = table.num_rows
        if n == 0:
            return 0
        sensor = table.column("sensor").combine_chunks()
        cls = table.column("class").combine_chunks()
        change = np.zeros(n, dtype=bool)
        change[0] = True
        if n > 1:
            change[1:] = (pc.not_equal(sensor.slice(1), sensor.slice(0, n - 1)).to_numpy(zero_copy_only=False)
                          | pc.not_equal(cls.slice(1), cls.slice(0, n - 1)).to_numpy(zero_copy_only=False))
        bounds = np.r_[np.flatnonzero(change), n]
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist()):  # per (sensor, class) slice
            self._slice(sensor[a].as_py(), cls[a].as_py(), table.slice(a, b - a))
        return n

    def _send(self, path: str, times: list, lengths: np.ndarray, comps: list[tuple[rr.ComponentDescriptor, pa.Array]]) -> None:
        offs = C.offsets_from_lengths(lengths)
        self.rec.send_columns(path, times, [C.column(d, a, offs) for d, a in comps])
        self.instances[path] += int(offs[-1])
        self.rows[path] += len(lengths)

    def _slice(self, sensor: str, cls: str, t: pa.Table) -> None:
        info = self.scene.sensors.get(sensor)
        t_ns = t.column("t_ns").to_numpy()
        starts = C.group_starts(t_ns)
        times_ns = t_ns[starts]
        frame = t.column("frame")
        if frame.null_count == 0:
            times = C.time_columns(times_ns, frame.to_numpy()[starts])
        else:
            if frame.null_count < len(frame) and sensor not in self.frame_notes:
                self.frame_notes.add(sensor)
            times = C.time_columns(times_ns)
        track = t.column("track_id").combine_chunks()
        everyone = np.ones(t.num_rows, dtype=bool)

        def lengths_of(mask):
            return np.diff(np.r_[starts, t.num_rows]) if mask is None else C.counts_per_group(mask, starts)

        def pick(arr: np.ndarray, mask):
            return arr if mask is None else arr[mask]

        def pick_pa(arr: pa.Array, mask):
            return arr if mask is None else arr.filter(pa.array(mask))

        # camera boxes
        if info is not None and info.n_boxes:
            m = _valid(t, "box_left_px", "box_top_px", "box_width_px", "box_height_px")
            if m is None or m.any():
                left, top = pick(_np(t, "box_left_px"), m), pick(_np(t, "box_top_px"), m)
                w, h = pick(_np(t, "box_width_px"), m), pick(_np(t, "box_height_px"), m)
                labels = pc.utf8_slice_codeunits(pick_pa(track, m), start=len(sensor) + 1)
                self._send(E.camera_boxes(sensor, cls), times, lengths_of(m), [
                    (rr.Boxes2D.descriptor_centers(), C.vec2(left + w / 2, top + h / 2)),
                    (rr.Boxes2D.descriptor_half_sizes(), C.vec2(w / 2, h / 2)),
                    (rr.Boxes2D.descriptor_labels(), labels),
                ])
        # ground plane (LVCS metres) and map (WGS84)
        x, y = _np(t, "x_m"), _np(t, "y_m")
        m = _valid(t, "x_m", "y_m")
        if m is None or m.any():
            self._send(E.ground_positions(sensor, cls), times, lengths_of(m), [
                (rr.Points2D.descriptor_positions(), C.vec2(pick(x, m), pick(y, m))),
                (rr.Points2D.descriptor_labels(), pick_pa(track, m)),
            ])
            prev_t = _np(t, "prev_t_ns", np.int64, fill=np.iinfo(np.int64).min)
            seg = (m if m is not None else everyone) & (t_ns - prev_t <= self.max_gap_ns) & (prev_t != np.iinfo(np.int64).min)
            pm = _valid(t, "prev_x_m", "prev_y_m")
            if pm is not None:
                seg &= pm
            if seg.any():
                px, py = _np(t, "prev_x_m"), _np(t, "prev_y_m")
                self._send(E.ground_trails(sensor, cls), times, lengths_of(seg), [
                    (rr.LineStrips2D.descriptor_strips(), C.segments(px[seg], py[seg], x[seg], y[seg])),
                ])
        lat, lon = _np(t, "lat_deg"), _np(t, "lon_deg")
        m = _valid(t, "lat_deg", "lon_deg")
        if m is None or m.any():
            self._send(E.map_positions(sensor, cls), times, lengths_of(m), [
                (rr.GeoPoints.descriptor_positions(), C.vec2(pick(lat, m), pick(lon, m), dtype=np.float64)),
            ])
            prev_t = _np(t, "prev_t_ns", np.int64, fill=np.iinfo(np.int64).min)
            seg = (m if m is not None else everyone) & (t_ns - prev_t <= self.max_gap_ns) & (prev_t != np.iinfo(np.int64).min)
            pm = _valid(t, "prev_lat_deg", "prev_lon_deg")
            if pm is not None:
                seg &= pm
            if seg.any():
                plat, plon = _np(t, "prev_lat_deg"), _np(t, "prev_lon_deg")
                self._send(E.map_trails(sensor, cls), times, lengths_of(seg), [
                    (rr.GeoLineStrings.descriptor_line_strings(), C.segments(plat[seg], plon[seg], lat[seg], lon[seg], dtype=np.float64)),
                ])
        if len(self.selected):
            self._highlight(sensor, t, track, t_ns, info)

    def _highlight(self, sensor: str, t: pa.Table, track: pa.Array, t_ns: np.ndarray, info) -> None:
        """The selected tracks' own entities: a sample row each, and an empty row where a run ends."""
        sel = pc.is_in(track, value_set=self.selected).to_numpy(zero_copy_only=False)
        if not sel.any():
            return
        sub = t.filter(pa.array(sel))
        sub = sub.sort_by([("track_id", "ascending"), ("t_ns", "ascending")])
        ids = sub.column("track_id").combine_chunks()
        tns = sub.column("t_ns").to_numpy()
        prev_t = _np(sub, "prev_t_ns", np.int64, fill=np.iinfo(np.int64).min)
        hold_ns = self.hold_ns(sensor)
        bounds = np.r_[np.flatnonzero(np.r_[True, pc.not_equal(ids.slice(1), ids.slice(0, len(ids) - 1)).to_numpy(zero_copy_only=False)]), len(ids)] \
            if len(ids) > 1 else np.array([0, len(ids)])
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist()):  # per selected track (a few)
            tid = ids[a].as_py()
            s = sub.slice(a, b - a)
            tt, pt = tns[a:b], prev_t[a:b]
            # a run ends before a sample whose previous one is more than max_gap_s back
            gap = (pt != np.iinfo(np.int64).min) & (tt - pt > self.max_gap_ns)
            clear_t = pt[gap] + hold_ns
            frame = s.column("frame")
            times = C.time_columns(tt, frame.to_numpy() if frame.null_count == 0 else None)
            one = np.ones(b - a, dtype=np.int64)
            label = pa.array([tid] * (b - a), type=pa.utf8())
            groups = []
            if info is not None and info.n_boxes:
                m = _valid(s, "box_left_px", "box_width_px")
                if m is None:
                    left, top, w, h = (_np(s, c) for c in ("box_left_px", "box_top_px", "box_width_px", "box_height_px"))
                    groups.append((E.camera_selection(sensor, tid), [
                        (rr.Boxes2D.descriptor_centers(), C.vec2(left + w / 2, top + h / 2)),
                        (rr.Boxes2D.descriptor_half_sizes(), C.vec2(w / 2, h / 2)),
                        (rr.Boxes2D.descriptor_labels(), pc.utf8_slice_codeunits(label, start=len(sensor) + 1)),
                    ], rr.Boxes2D.descriptor_centers()))
            if _valid(s, "x_m", "y_m") is None:
                groups.append((E.ground_selection(tid), [
                    (rr.Points2D.descriptor_positions(), C.vec2(_np(s, "x_m"), _np(s, "y_m"))),
                    (rr.Points2D.descriptor_labels(), label),
                ], rr.Points2D.descriptor_positions()))
            if _valid(s, "lat_deg", "lon_deg") is None:
                groups.append((E.map_selection(tid), [
                    (rr.GeoPoints.descriptor_positions(), C.vec2(_np(s, "lat_deg"), _np(s, "lon_deg"), dtype=np.float64)),
                ], rr.GeoPoints.descriptor_positions()))
            for path, comps, main in groups:
                self._send(path, times, one, comps)
                if len(clear_t):
                    empty = np.zeros(len(clear_t), dtype=np.int64)
                    self._send(path, C.time_columns(clear_t), empty, [(main, pa.array([], type=comps[0][1].type))])

    def hold_ns(self, sensor: str) -> int:
        """How long a position stays shown after its sample (0: until the next instant)."""
        p = self.layout.params
        info = self.scene.sensors.get(sensor)
        if p.hold_s is not None:
            return max(int(p.hold_s * NS_PER_S), 1)
        if info is not None and info.frame_per_s:
            return max(int(NS_PER_S / info.frame_per_s), 1)
        if info is not None and info.median_interval_s:
            return int(1.5 * info.median_interval_s * NS_PER_S)
        return NS_PER_S

    def end_highlights(self) -> None:
        """Empty the highlights after each selected track's last sample in the window."""
        tr = self.scene.tracks
        if not len(self.selected) or tr.num_rows == 0:
            return
        sel = pc.is_in(tr.column("track_id"), value_set=self.selected).to_numpy(zero_copy_only=False)
        for row in tr.filter(pa.array(sel)).to_pylist():  # a few selected tracks
            if int(row["t_end_ns"]) >= self.scene.window.end_ns:
                continue  # still on at the window's end: stays shown, as its box does
            end = int(row["t_end_ns"]) + self.hold_ns(row["sensor"])
            tid, sensor = row["track_id"], row["sensor"]
            targets = [(E.ground_selection(tid), rr.Points2D.descriptor_positions(), C.VEC2_F32),
                       (E.map_selection(tid), rr.GeoPoints.descriptor_positions(), C.VEC2_F64)]
            info = self.scene.sensors.get(sensor)
            if info is not None and info.n_boxes:
                targets.append((E.camera_selection(sensor, tid), rr.Boxes2D.descriptor_centers(), C.VEC2_F32))
            for path, desc, typ in targets:
                if self.rows[path]:
                    self._send(path, C.time_columns(np.array([end])), np.zeros(1, dtype=np.int64), [(desc, pa.array([], type=typ))])

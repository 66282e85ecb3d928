"""Chips: each track's newest chip pasted into its box over the camera background (the light
table's reconstituted video), and the selected tracks' chips side by side.

rerun cannot draw several images in one entity, so a camera gets a few chip *slots*
(/cameras/S/chips/NNN), each an EncodedImage plus a Transform3D that maps the chip onto the
current box (scale box/chip, then translate to the box corner). Tracks that never overlap in time
share a slot (lanes.pack); a slot is cleared when its track ends. The image rows come at chip
times, the transform rows at observation times: latest-at keeps the newest chip in the moving box.
Chips are fetched in small streamed batches, so their bytes never pile up in memory.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import rerun as rr

from . import columns as C
from . import entities as E
from . import source
from .lanes import pack
from .scene import DRAW_CHIPS, media_type
from .source import Scene

CHIP_BATCH_ROWS = 2048


class ChipSlots:
    """Slot assignment of the window's tracks that have chips, and the logging of their chips."""

    def __init__(self, rec: rr.RecordingStream, con, scene: Scene, max_slots: int, messages: list[str]):
        self.rec = rec
        self.con = con
        self.scene = scene
        self.messages = messages
        self.n_images = 0
        self.n_poses = 0
        self.skipped_format: dict[str, int] = {}
        self.slot_paths: set[str] = set()
        self.selected_paths: set[str] = set()
        tw = source.tracks_with_chips(con, scene.window, list(scene.sensors))
        ids = np.array(tw.column("track_id").to_pylist(), dtype=object)
        sensors = np.array(tw.column("sensor").to_pylist(), dtype=object)
        s = np.maximum(tw.column("t_start_ns").to_numpy(), scene.window.start_ns)
        e = np.minimum(tw.column("t_end_ns").to_numpy(), scene.window.end_ns)
        slot = np.full(len(ids), -1, dtype=np.int64)
        for name in np.unique(sensors).tolist():  # per sensor
            m = sensors == name
            if scene.sensors.get(name) is None or not scene.sensors[name].n_boxes:
                continue
            slot[m] = pack(s[m], e[m], max_slots if max_slots > 0 else 0)
        placed = slot >= 0
        n_out = int((~placed).sum())
        if n_out:
            messages.append(f"{n_out} tracks with chips get no pasted chip: more than replay.chip_slots = {max_slots} "
                            "were in view at once (raise it in the layout)")
        self.track_ids = ids[placed]
        self.track_sensor = sensors[placed]
        self.track_slot = slot[placed]
        self.track_end = e[placed]
        self.lookup = pa.array(self.track_ids.tolist(), type=pa.utf8())
        self.selected = [t for t in scene.selection.tracks if t in set(ids.tolist())]
        self.selected_arr = pa.array(self.selected, type=pa.utf8())
        source.set_chip_tracks(con, sorted(set(self.track_ids.tolist()) | set(self.selected)))
        self._clear_slots()
        self._place_selected()

    @property
    def active(self) -> bool:
        return len(self.track_ids) > 0 or len(self.selected) > 0

    def _slot_path(self, sensor: str, slot: int) -> str:
        return E.camera_chip_slot(sensor, int(slot))

    def _clear_slots(self) -> None:
        """A Clear on a slot right after each of its tracks ends, so no stale chip lingers."""
        if not len(self.track_ids):
            return
        key = np.char.add(self.track_sensor.astype(str), np.char.add("\x00", self.track_slot.astype(str)))
        order = np.lexsort((self.track_end, key))
        key, end = key[order], self.track_end[order]
        sensor, slot = self.track_sensor[order], self.track_slot[order]
        bounds = np.r_[np.flatnonzero(np.r_[True, key[1:] != key[:-1]]), len(key)]
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist()):  # per slot
            path = self._slot_path(sensor[a], slot[a])
            self.slot_paths.add(path)
            self.rec.send_columns(path, C.time_columns(end[a:b] + 1), rr.Clear.columns(is_recursive=np.zeros(b - a, dtype=bool)))

    def _place_selected(self) -> None:
        """The selected tracks' chip entities side by side (a static offset each)."""
        if not self.selected:
            return
        row = self.con.execute("SELECT max(width_px) FROM chips WHERE list_contains(?, track_id)", [self.selected]).fetchone()
        step = float((row[0] or 64) + 8)
        for i, tid in enumerate(self.selected):  # the few selected tracks
            path = E.selection_chip(tid)
            self.selected_paths.add(path)
            self.rec.log(path, rr.Transform3D(translation=[i * step, 0.0, 0.0]), static=True)

    def log_window(self, lo_us: int, hi_us: int, first: bool) -> None:
        if not self.active:
            return
        if len(self.track_ids):
            self._log_poses(source.read_chip_poses(self.con, lo_us, hi_us))
        if first:
            before = source.read_chips_before(self.con, lo_us)
            t = pc.max_element_wise(before.column("t_ns"), pa.scalar(self.scene.window.start_ns, pa.int64()))
            self._log_images(before.set_column(before.schema.get_field_index("t_ns"), "t_ns", t))
        for batch in source.stream_chips(self.con, lo_us, hi_us, CHIP_BATCH_ROWS):
            if batch.num_rows:
                self._log_images(pa.Table.from_batches([batch]))

    def _slots_of(self, ids: pa.Array) -> np.ndarray:
        idx = pc.index_in(ids, value_set=self.lookup).to_numpy(zero_copy_only=False)
        return np.where(np.isnan(idx.astype(float)), -1, idx).astype(np.int64)

    def _by_slot(self, table: pa.Table):
        """(path, row indices in time order) for each slot present in `table`."""
        ids = table.column("track_id").combine_chunks()
        k = self._slots_of(ids)
        ok = k >= 0
        if not ok.any():
            return
        rows = np.flatnonzero(ok)
        k = k[ok]
        sensor, slot = self.track_sensor[k], self.track_slot[k]
        t = table.column("t_ns").to_numpy()[rows]
        key = np.char.add(sensor.astype(str), np.char.add("\x00", slot.astype(str)))
        order = np.lexsort((t, key))
        key = key[order]
        bounds = np.r_[np.flatnonzero(np.r_[True, key[1:] != key[:-1]]), len(key)]
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist()):  # per slot (<= chip_slots)
            i = order[a]
            yield self._slot_path(sensor[i], slot[i]), rows[order[a:b]]

    def _log_poses(self, poses: pa.Table) -> None:
        if poses.num_rows == 0:
            return
        for path, rows in self._by_slot(poses):
            sub = poses.take(pa.array(rows))
            left, top = sub.column("box_left_px").to_numpy(), sub.column("box_top_px").to_numpy()
            w, h = sub.column("box_width_px").to_numpy(), sub.column("box_height_px").to_numpy()
            cw = sub.column("chip_width_px").to_numpy(zero_copy_only=False).astype(float)
            ch = sub.column("chip_height_px").to_numpy(zero_copy_only=False).astype(float)
            cw = np.where(np.isfinite(cw) & (cw > 0), cw, w)
            ch = np.where(np.isfinite(ch) & (ch > 0), ch, h)
            frame = sub.column("frame")
            times = C.time_columns(sub.column("t_ns").to_numpy(), frame.to_numpy() if frame.null_count == 0 else None)
            one = np.arange(len(rows) + 1, dtype=np.int32)
            self.rec.send_columns(path, times, [
                C.column(rr.Transform3D.descriptor_translation(), C.vec3(left, top, np.zeros(len(rows))), one),
                C.column(rr.Transform3D.descriptor_scale(), C.vec3(w / cw, h / ch, np.ones(len(rows))), one),
            ])
            self.n_poses += len(rows)

    def _media(self, table: pa.Table) -> tuple[pa.Table, pa.Array]:
        fmts = table.column("format").to_pylist()
        types = [media_type(f) for f in fmts]
        ok = np.array([m is not None for m in types], dtype=bool)
        if not ok.all():
            for f, m in zip(fmts, types):  # only the rejected chips' formats
                if m is None:
                    self.skipped_format[str(f)] = self.skipped_format.get(str(f), 0) + 1
            table = table.filter(pa.array(ok))
            types = [m for m in types if m is not None]
        return table, pa.array(types, type=pa.utf8())

    def _send_images(self, path: str, sub: pa.Table, mtypes: pa.Array) -> None:
        frame = sub.column("frame")
        times = C.time_columns(sub.column("t_ns").to_numpy(), frame.to_numpy() if frame.null_count == 0 else None)
        n = sub.num_rows
        one = np.arange(n + 1, dtype=np.int32)
        self.rec.send_columns(path, times, [
            C.column(rr.EncodedImage.descriptor_blob(), C.blobs(sub.column("image")), one),
            C.column(rr.EncodedImage.descriptor_media_type(), mtypes, one),
            C.column(rr.EncodedImage.descriptor_draw_order(), pa.array(np.full(n, DRAW_CHIPS, np.float32)), one),
        ])
        self.n_images += n

    def _log_images(self, table: pa.Table) -> None:
        if table.num_rows == 0:
            return
        table, mtypes = self._media(table)
        if table.num_rows == 0:
            return
        table = table.append_column("media_type", mtypes)
        for path, rows in self._by_slot(table):
            sub = table.take(pa.array(rows))
            self._send_images(path, sub, sub.column("media_type").combine_chunks())
        if self.selected:
            sel = pc.is_in(table.column("track_id"), value_set=self.selected_arr).to_numpy(zero_copy_only=False)
            if sel.any():
                sub = table.filter(pa.array(sel))
                ids = np.array(sub.column("track_id").to_pylist(), dtype=object)
                for tid in np.unique(ids).tolist():  # the few selected tracks
                    one = sub.filter(pa.array(ids == tid)).sort_by("t_ns")
                    self._send_images(E.selection_chip(tid), one, one.column("media_type").combine_chunks())

    def finish(self) -> None:
        if self.skipped_format:
            kinds = ", ".join(f"{k} ({v})" for k, v in sorted(self.skipped_format.items()))
            self.messages.append(f"chips in formats rerun does not decode were not logged: {kinds}")

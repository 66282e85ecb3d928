"""Replay (issue 7): recordings of real-data stores, checked with rerun's own reader and CLI.

Every recording here passes `rerun rrd verify`; its contents are read back with
rerun.chunk.RrdReader and compared with the store (counts, values, times), never with what the
replay code believes it wrote.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from iu_tracks.cli import main as cli_main
from iu_tracks.replay import write_replay

from helpers import run_cli
from test_replay_store import CHIP_PX, T0_NS, build_bus_store, build_virat_store, virat  # noqa: F401 (virat: a fixture)

RERUN = Path(sys.executable).parent / "rerun"
REPO = Path(__file__).resolve().parents[1]


class Recording:
    """A recording read back with rerun's reader: component rows per entity, static apart."""

    def __init__(self, path: Path, store: str = "recording"):
        reader = RrdReader(path)
        entry = reader.recordings()[0] if store == "recording" else reader.blueprints()[0]
        self.temporal: dict[str, list[pa.RecordBatch]] = defaultdict(list)
        self.static: dict[str, list[pa.RecordBatch]] = defaultdict(list)
        for ch in reader.stream(store=entry):
            (self.static if ch.is_static else self.temporal)[ch.entity_path].append(ch.to_record_batch())

    @property
    def entities(self) -> set[str]:
        return set(self.temporal) | set(self.static)

    def rows(self, entity: str, comp: str) -> tuple[np.ndarray, list]:
        """(time ns, component value) of the rows that carry `comp`, in time order."""
        times, values = [], []
        for rb in self.temporal.get(entity, []):
            if comp not in rb.schema.names:
                continue
            col = rb.column(comp)
            ok = pc.is_valid(col).to_numpy(zero_copy_only=False)
            t = rb.column("time").cast(pa.int64()).to_numpy()
            times.append(t[ok])
            values += [v for v, k in zip(col.to_pylist(), ok) if k]
        if not times:
            return np.zeros(0, dtype=np.int64), []
        t = np.concatenate(times)
        order = np.argsort(t, kind="stable")
        return t[order], [values[i] for i in order]

    def instances(self, entity: str, comp: str) -> int:
        return sum(len(v) for v in self.rows(entity, comp)[1])

    def static_value(self, entity: str, comp: str):
        for rb in self.static.get(entity, []):
            if comp in rb.schema.names:
                return rb.column(comp).to_pylist()[0]
        return None

    def under(self, prefix: str) -> list[str]:
        return sorted(e for e in self.entities if e.startswith(prefix))


def verify(path: Path) -> None:
    p = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120,
                       env={"RERUN_ANALYTICS": "false", "PATH": "/usr/bin:/bin"})
    assert p.returncode == 0, p.stdout + p.stderr
    assert "verified without error" in p.stdout + p.stderr


@pytest.fixture(scope="module")
def default_replay(virat, tmp_path_factory):
    store = virat[0]
    out = tmp_path_factory.mktemp("rrd") / "replay.rrd"
    summary = write_replay(store, out=out)
    return out, summary, Recording(out)


# -- the test store itself (test_replay_store.py builds it from the real data) --------------

def test_the_virat_test_store_holds_the_clip(virat):
    path, info, obs = virat
    virat_obs = obs[obs["sensor"] == "virat"]
    assert len(virat_obs) == len(info["obs"]) > 1000
    # the time round trip: int64 ns -> TIMESTAMPTZ -> ns, exact at the store's microseconds
    assert np.array_equal(np.sort(virat_obs["t_ns"].to_numpy()), np.sort(info["obs"]["t_ns"].to_numpy()))
    totals = info["store_totals"]
    assert totals["track_n_obs"] == len(info["obs"]) + len(info["tud"]) == len(obs)
    assert totals["chips"] == len(info["chips"]) > 10
    assert {"EXIT", "CARRY", "START"} <= totals["event_types"]


# -- the default replay of the VIRAT clip (+ TUD-Stadtmitte as a second camera) ---------------

def test_recording_verifies_and_has_a_blueprint(default_replay):
    out, summary, rec = default_replay
    verify(out)
    bp = Recording(out, store="blueprint")
    kinds = []
    for entity, batches in bp.temporal.items():
        for rb in batches:
            if "ViewBlueprint:class_identifier" in rb.schema.names:
                kinds += [v[0] for v in rb.column("ViewBlueprint:class_identifier").to_pylist() if v]
    # map, ground, 2 cameras, chips (all 2D but the map), state timeline, text log, info page
    assert sorted(kinds) == sorted(["Map", "2D", "2D", "2D", "2D", "StateTimeline", "TextLog", "TextDocument"])
    # the trails look back trail_s on the time timeline (and in frames on the frame timeline)
    ranges = [rb.column("VisibleTimeRanges:ranges").to_pylist()[0] for e, bs in bp.temporal.items()
              for rb in bs if "VisibleTimeRanges:ranges" in rb.schema.names and e.endswith("/trails/visualizers")]
    assert ranges and all(r[0] == {"timeline": "time", "range": {"start": -30 * 10**9, "end": 0}} for r in ranges)


def test_entities_are_batched_per_sensor_and_class(default_replay, virat):
    out, summary, rec = default_replay
    obs = virat[2]
    pairs = sorted(set(zip(obs["sensor"], obs["class"])))
    boxes = rec.under("/cameras/")
    assert sorted(e for e in boxes if "/boxes/" in e) == sorted(f"/cameras/{s}/boxes/{c}" for s, c in pairs)
    for s, c in pairs:
        for e in (f"/ground/lvcs/tracks/{s}/{c}/positions", f"/ground/lvcs/tracks/{s}/{c}/trails",
                  f"/map/tracks/{s}/{c}/positions", f"/map/tracks/{s}/{c}/trails"):
            assert e in rec.entities, e
    # far fewer entities than tracks: nothing is one entity per track
    n_tracks = obs["track_id"].nunique()
    movers = [e for e in rec.entities if e.startswith(("/map/tracks/", "/ground/lvcs/tracks/")) or "/boxes/" in e]
    assert len(movers) == 5 * len(pairs) < n_tracks
    assert summary["n_chip_slots"] <= 64 and len(rec.under("/cameras/virat/chips/")) == summary["n_chip_slots"]


def test_one_box_instance_per_observation_and_one_row_per_instant(default_replay, virat):
    out, summary, rec = default_replay
    obs = virat[2]
    assert summary["n_observations"] == len(obs) == summary["n_boxes"]
    for (s, c), grp in obs.groupby(["sensor", "class"]):
        e = f"/cameras/{s}/boxes/{c}"
        t, centers = rec.rows(e, "Boxes2D:centers")
        assert sum(len(v) for v in centers) == len(grp)
        assert np.array_equal(t, np.unique(grp["t_ns"])), "one row per instant, no instant split or lost"
        for e2, comp in ((f"/ground/lvcs/tracks/{s}/{c}/positions", "Points2D:positions"),
                         (f"/map/tracks/{s}/{c}/positions", "GeoPoints:positions")):
            assert rec.instances(e2, comp) == len(grp)


def test_box_values_labels_and_frames_round_trip(default_replay, virat):
    out, summary, rec = default_replay
    obs = virat[2][virat[2]["sensor"] == "virat"]
    t, centers = rec.rows("/cameras/virat/boxes/person", "Boxes2D:centers")
    _, halves = rec.rows("/cameras/virat/boxes/person", "Boxes2D:half_sizes")
    _, labels = rec.rows("/cameras/virat/boxes/person", "Boxes2D:labels")
    person = obs[obs["class"] == "person"]
    for k in (0, len(t) // 2, len(t) - 1):
        at = person[person["t_ns"] == t[k]].copy()
        got = {lab: (c, h) for lab, c, h in zip(labels[k], centers[k], halves[k])}
        assert set(got) == {tid.split(":", 1)[1] for tid in at["track_id"]}
        for r in at.itertuples():
            c, h = got[r.track_id.split(":", 1)[1]]
            np.testing.assert_allclose(c, [r.box_left_px + r.box_width_px / 2, r.box_top_px + r.box_height_px / 2], rtol=1e-6)
            np.testing.assert_allclose(h, [r.box_width_px / 2, r.box_height_px / 2], rtol=1e-6)
    # the frame timeline carries the camera's frame numbers
    rb = rec.temporal["/cameras/virat/boxes/person"][0]
    frames = dict(zip(rb.column("time").cast(pa.int64()).to_numpy(), rb.column("frame").to_numpy()))
    sample = person.drop_duplicates("t_ns").iloc[::50]
    assert all(frames[r.t_ns] == r.frame for r in sample.itertuples() if r.t_ns in frames)
    # ground positions in LVCS metres and map positions in degrees, as stored
    _, gpos = rec.rows("/ground/lvcs/tracks/virat/person/positions", "Points2D:positions")
    _, glab = rec.rows("/ground/lvcs/tracks/virat/person/positions", "Points2D:labels")
    _, mpos = rec.rows("/map/tracks/virat/person/positions", "GeoPoints:positions")
    at = person[person["t_ns"] == t[0]].set_index("track_id")
    for lab, p, m in zip(glab[0], gpos[0], mpos[0]):
        np.testing.assert_allclose(p, at.loc[lab, ["x_m", "y_m"]].to_numpy(float), rtol=1e-6, atol=1e-4)
        np.testing.assert_allclose(m, at.loc[lab, ["lat_deg", "lon_deg"]].to_numpy(float), rtol=0, atol=1e-12)


def test_trails_are_one_segment_per_sample_with_a_recent_predecessor(default_replay, virat):
    out, summary, rec = default_replay
    obs = virat[2].sort_values(["track_id", "t_ns"])
    prev_t = obs.groupby("track_id")["t_ns"].shift(1)
    expect = obs[(obs["t_ns"] - prev_t) <= 3.0e9].groupby(["sensor", "class"]).size()
    for (s, c), n in expect.items():
        _, strips = rec.rows(f"/ground/lvcs/tracks/{s}/{c}/trails", "LineStrips2D:strips")
        assert sum(len(v) for v in strips) == n
        assert all(len(seg) == 2 for row in strips for seg in row)
        assert rec.instances(f"/map/tracks/{s}/{c}/trails", "GeoLineStrings:line_strings") == n


def test_events_are_state_bars_and_log_lines(default_replay, virat):
    out, summary, rec = default_replay
    events = virat[1]["events"]
    lanes = rec.under("/timeline/events/")
    starts = []
    for e in lanes:
        t, states = rec.rows(e, "StateChange:state")
        starts += [s[0] for s in states if s]
        # each lane alternates: a state, then a reset (an empty row) before the next state
        assert all(bool(a) != bool(b) for a, b in zip(states, states[1:]))
        colors = rec.static_value(e, "StateConfiguration:colors")
        kind = e.split("/")[3]
        assert colors and len(set(colors)) == 1, "one colour per event type"
    assert sorted(starts) == sorted(events["event_id"])
    t, text = rec.rows("/events", "TextLog:text")
    _, level = rec.rows("/events", "TextLog:level")
    assert len(text) == len(events)
    for ev in events.itertuples():
        line = [x[0] for x in text if ev.event_id in x[0]]
        assert len(line) == 1 and ev.type in line[0]
    assert sorted(v[0] for v in level) == sorted(events["type"])
    assert kind  # the lanes are named by type


def test_track_extents_pack_into_non_overlapping_lanes(default_replay, virat):
    out, summary, rec = default_replay
    obs = virat[2]
    seen = {}
    for e in rec.under("/timeline/tracks/"):
        t, states = rec.rows(e, "StateChange:state")
        open_at = None
        for ti, s in zip(t, states):
            if s:
                assert open_at is None, f"{e}: two tracks overlap in one lane"
                open_at, tid = ti, s[0]
            else:
                seen[tid] = (open_at, ti)
                open_at = None
        if open_at is not None:
            seen[tid] = (open_at, None)
    extent = obs.groupby("track_id")["t_ns"].agg(["min", "max"])
    assert set(seen) == set(extent.index)
    for tid, (a, b) in seen.items():
        assert a == extent.loc[tid, "min"]
        assert b is None or b >= extent.loc[tid, "max"]


def test_chips_are_encoded_images_pasted_into_their_boxes(default_replay, virat):
    out, summary, rec = default_replay
    chips = virat[1]["chips"]
    jpeg = chips[chips["format"] == "jpeg"]
    webp = chips[chips["format"] == "webp"]
    assert len(webp) and len(jpeg)
    blobs, types = [], []
    for e in rec.under("/cameras/virat/chips/"):
        _, b = rec.rows(e, "EncodedImage:blob")
        _, m = rec.rows(e, "EncodedImage:media_type")
        blobs += [bytes(v[0]) for v in b]
        types += [v[0] for v in m]
        _, scale = rec.rows(e, "Transform3D:scale")
        assert scale, f"{e} has no placement"
    assert set(types) == {"image/jpeg"}
    # every JPEG chip of the clip, byte for byte (zero-copy: each track's chips share one size);
    # the WebP track's chips re-encoded to JPEG of their size (rerun cannot play WebP sequences)
    stored = {bytes(b) for b in jpeg["image"]}
    assert summary["n_chips"] == len(chips) == len(blobs)
    assert sorted(b for b in blobs if b in stored) == sorted(bytes(b) for b in jpeg["image"])
    redone = [b for b in blobs if b not in stored]
    assert len(redone) == len(webp) and not any("webp" in m for m in summary["messages"])
    for b in blobs[:5] + redone[:5]:
        img = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape[:2] == (CHIP_PX[1], CHIP_PX[0])
    # a placement maps the chip onto its box: scale = box / chip, translation = box corner
    obs = virat[2][virat[2]["sensor"] == "virat"]
    e = rec.under("/cameras/virat/chips/")[0]
    t, tr = rec.rows(e, "Transform3D:translation")
    _, sc = rec.rows(e, "Transform3D:scale")
    row = obs[obs["t_ns"] == t[0]]
    match = row[np.isclose(row["box_left_px"], tr[0][0][0]) & np.isclose(row["box_top_px"], tr[0][0][1])]
    assert len(match) >= 1
    np.testing.assert_allclose(sc[0][0][:2], [match.iloc[0].box_width_px / CHIP_PX[0], match.iloc[0].box_height_px / CHIP_PX[1]], rtol=1e-6)


def test_chips_as_stored_leave_webp_out_with_a_note(virat, tmp_path):
    layout = tmp_path / "store.toml"
    layout.write_text('[replay]\nchip_px = "store"\n')
    s = write_replay(virat[0], out=tmp_path / "store.rrd", layout=layout)
    chips = virat[1]["chips"]
    assert s["n_chips"] == int((chips["format"] == "jpeg").sum()) < len(chips)
    assert any("webp" in m for m in s["messages"])


def test_chips_of_many_sizes_come_one_size_per_slot(tmp_path):
    """Chips at half their box's size (sizes change along each track): each track's chips are
    re-encoded to its size class, so every slot's image stream keeps one size (the viewer would
    warn once per slot otherwise), and each placement scales that size onto the box."""
    from iu_tracks.replay.chips import size_class

    store = tmp_path / "store"
    info = build_virat_store(store, chip_size=None, second_camera=False, background=False, objects=False)
    chips = info["chips"]
    per_track = chips.groupby("track_id")[["width_px", "height_px"]].nunique().max(axis=1)
    assert (per_track > 1).sum() >= 3, "the test's chips do not change size along tracks"
    out = tmp_path / "sizes.rrd"
    s = write_replay(store, out=out)
    verify(out)
    assert s["n_chips"] == len(chips) and not any("sizes" in m for m in s["messages"]), s["messages"]
    rec = Recording(out)
    slots = rec.under("/cameras/virat/chips/")
    assert slots
    obs = info["obs"]
    med = chips.groupby("track_id")[["width_px", "height_px"]].median().round()
    n = 0
    for e in slots:
        _, blobs = rec.rows(e, "EncodedImage:blob")
        shapes = {cv2.imdecode(np.frombuffer(bytes(b[0]), np.uint8), cv2.IMREAD_COLOR).shape[:2] for b in blobs}
        assert len(shapes) == 1, (e, shapes)
        (h, w), = shapes
        n += len(blobs)
        # the slot's size is the class of (one of) its tracks' median chip size
        t, tr = rec.rows(e, "Transform3D:translation")
        _, sc = rec.rows(e, "Transform3D:scale")
        row = obs[(obs["t_ns"] == t[0]) & np.isclose(obs["box_left_px"], tr[0][0][0]) & np.isclose(obs["box_top_px"], tr[0][0][1])]
        tid = row.iloc[0].track_id
        cw, ch = size_class(med.loc[[tid], "width_px"].to_numpy(), med.loc[[tid], "height_px"].to_numpy(),
                            np.array([per_track[tid] == 1]))  # a track of one chip size keeps it
        assert (w, h) == (cw[0], ch[0])
        np.testing.assert_allclose(sc[0][0][:2], [row.iloc[0].box_width_px / w, row.iloc[0].box_height_px / h], rtol=1e-6)
    assert n == len(chips)
    # as stored, the same chips change size within slots, and the replay says so
    layout = tmp_path / "store.toml"
    layout.write_text('[replay]\nchip_px = "store"\n')
    s2 = write_replay(store, out=tmp_path / "as-stored.rrd", layout=layout)
    assert any("sizes" in m for m in s2["messages"])


def test_scene_objects_footprints_and_background(default_replay):
    out, summary, rec = default_replay
    labels = rec.static_value("/ground/lvcs/objects", "LineStrips2D:labels")
    assert labels.count("lot") == 2  # the lot's outline and its hole
    assert rec.static_value("/ground/lvcs/objects/points", "Points2D:labels") == ["facility"]
    assert rec.static_value("/map/objects", "GeoLineStrings:line_strings")
    assert summary["footprints"] == ["virat"]  # tud has no sensor model
    foot = rec.static_value("/ground/lvcs/sensors/virat/footprint", "LineStrips2D:strips")[0]
    assert np.allclose(foot[0], foot[-1]) and len(foot) > 4
    bg = rec.static_value("/cameras/virat/background", "EncodedImage:blob")
    assert cv2.imdecode(np.frombuffer(bytes(bg[0]), np.uint8), cv2.IMREAD_COLOR).shape[:2] == (720, 1280)
    assert "/cameras/tud/background" not in rec.entities
    assert any("'tud' has no background" in m for m in summary["messages"])


# -- selections, windows, other stores --------------------------------------------------------

def test_event_selection_opens_on_its_window_with_actors_highlighted(virat, tmp_path):
    store, info, all_obs = virat
    ev = info["events"].query("type == 'CARRY'").iloc[0]
    layout = tmp_path / "l.toml"
    layout.write_text(f"[replay]\nselection_pad_s = 2.0\nchip_px = [{CHIP_PX[0]}, {CHIP_PX[1]}]\n")
    out = tmp_path / "event.rrd"
    s = write_replay(store, out=out, event_id=ev.event_id, layout=layout)
    verify(out)
    rec = Recording(out)
    lo, hi = int(ev.t_start_ns) - 2 * 10**9, int(ev.t_end_ns) + 2 * 10**9
    assert s["window"] == [str(np.datetime64(lo, "ns").astype("datetime64[us]")) + "Z",
                           str(np.datetime64(hi, "ns").astype("datetime64[us]")) + "Z"]
    obs = all_obs[(all_obs["t_ns"] >= lo) & (all_obs["t_ns"] <= hi)]
    assert s["n_observations"] == len(obs) == s["n_boxes"]
    actor = ev.members[0]
    mine = obs[obs["track_id"] == actor]
    part = rr.escape_entity_path_part(actor)
    assert rec.instances(f"/ground/lvcs/selection/{part}", "Points2D:positions") == len(mine)
    assert rec.instances(f"/map/selection/{part}", "GeoPoints:positions") == len(mine)
    assert rec.instances(f"/cameras/virat/selection/{part}", "Boxes2D:centers") == len(mine)
    assert rec.static_value(f"/ground/lvcs/selection/{part}", "Points2D:colors") == [0xFFE000FF]
    # its chips beside the views, re-encoded to chip_px; the time panel selects the event
    _, chip = rec.rows(f"/selection/chips/{part}", "EncodedImage:blob")
    assert chip and cv2.imdecode(np.frombuffer(bytes(chip[0][0]), np.uint8), cv2.IMREAD_COLOR).shape[:2] == (CHIP_PX[1], CHIP_PX[0])
    bp = Recording(out, store="blueprint")
    sel = [rb.column("TimePanelBlueprint:time_selection").to_pylist()[0] for bs in bp.temporal.values() for rb in bs
           if "TimePanelBlueprint:time_selection" in rb.schema.names]
    assert sel == [[{"min": ev.t_start_ns, "max": ev.t_end_ns}]]
    assert not any("webp" in m for m in s["messages"])  # re-encoded, so shown


def test_a_sensor_without_background_and_chips(virat, tmp_path):
    out = tmp_path / "tud.rrd"
    s = write_replay(virat[0], out=out, sensors=["tud"])
    verify(out)
    rec = Recording(out)
    assert s["cameras"] == ["tud"] and s["n_chips"] == 0 and s["n_boxes"] == s["n_observations"] == len(virat[1]["tud"])
    assert not rec.under("/cameras/virat") and not rec.under("/cameras/tud/chips")
    assert any("no background" in m for m in s["messages"])


def test_an_empty_window_is_a_valid_recording_with_a_note(virat, tmp_path):
    out = tmp_path / "empty.rrd"
    s = write_replay(virat[0], out=out, start_ns=T0_NS + 3600 * 10**9, end_ns=T0_NS + 7200 * 10**9)
    verify(out)
    rec = Recording(out)
    assert s["n_observations"] == 0 and s["n_boxes"] == 0 and s["windows"] == 0
    assert any("no observations between" in m for m in s["messages"])
    assert not [e for e in rec.temporal if "/boxes/" in e or "/tracks/" in e]
    assert "/info/replay" in rec.entities


def test_streamed_windows_give_the_same_recording(virat, default_replay, tmp_path, monkeypatch):
    from iu_tracks.replay import chips as chipmod

    whole = chipmod.ChipSlots.log_window

    def in_spans(self, lo_us, hi_us, first):  # chips logged in 5 spans, as when the scene is in early
        cuts = np.linspace(lo_us, hi_us, 6).astype(np.int64).tolist()
        for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
            whole(self, a, b, first and i == 0)

    monkeypatch.setattr(chipmod.ChipSlots, "log_window", in_spans)
    layout = tmp_path / "small.toml"
    layout.write_text("[replay]\nwindow_rows = 700\nchip_slots = 64\n")
    out = tmp_path / "small.rrd"
    s = write_replay(virat[0], out=out, layout=layout)
    base = default_replay[1]
    assert s["windows"] >= 5 > base["windows"]
    assert s["instances"] == base["instances"]  # trails included: predecessors cross window edges
    assert s["n_chips"] == base["n_chips"]
    rec = Recording(out)
    t, _ = rec.rows("/cameras/virat/boxes/person", "Boxes2D:centers")
    assert len(t) == len(np.unique(t)), "an instant was split between two windows"
    # the chips logged span by span (each span's chip sizes after the previous spans' newest) are
    # placed and shown as when logged at once
    slots = default_replay[2].under("/cameras/virat/chips/")
    assert slots and rec.under("/cameras/virat/chips/") == slots
    for e in slots:
        for comp in ("Transform3D:scale", "Transform3D:translation", "EncodedImage:blob"):
            ta, va = rec.rows(e, comp)
            tb, vb = default_replay[2].rows(e, comp)
            assert np.array_equal(ta, tb) and va == vb, (e, comp)


def test_slow_scene_queries_still_give_the_same_chips_and_scene(virat, default_replay, tmp_path, monkeypatch):
    """The static scene and the chip slots are logged before the windows (which are read ahead
    meanwhile): with slow scene queries and small windows, every window's chips are logged once,
    in time order, and the recording is the default one."""
    import time as _time

    from iu_tracks.replay import chips as chips_mod
    from iu_tracks.replay import source

    real_objects = source.read_objects

    def slow_objects(con):
        _time.sleep(1.5)
        return real_objects(con)

    calls = []
    real_log_window = chips_mod.ChipSlots.log_window

    def spy(self, lo_us, hi_us, first):
        calls.append((lo_us, hi_us, first))
        return real_log_window(self, lo_us, hi_us, first)

    monkeypatch.setattr(source, "read_objects", slow_objects)
    monkeypatch.setattr(chips_mod.ChipSlots, "log_window", spy)
    layout = tmp_path / "small.toml"
    layout.write_text("[replay]\nwindow_rows = 700\nchip_slots = 64\n")
    out = tmp_path / "late.rrd"
    s = write_replay(virat[0], out=out, layout=layout)
    assert s["windows"] > 2, "one window: this test checks nothing"
    assert len(calls) == s["windows"]
    assert calls[0][2] and not any(c[2] for c in calls[1:])
    assert all(a[1] == b[0] for a, b in zip(calls, calls[1:])), "chips of some windows were skipped"
    _, base, base_rec = default_replay
    assert s["instances"] == base["instances"] and s["n_chips"] == base["n_chips"]
    assert s["n_objects"] == base["n_objects"] and s["footprints"] == base["footprints"]
    rec = Recording(out)
    slots = base_rec.under("/cameras/virat/chips/")
    assert slots and rec.under("/cameras/virat/chips/") == slots
    for e in slots:
        for comp in ("EncodedImage:blob", "Transform3D:translation"):
            t0, v0 = base_rec.rows(e, comp)
            t1, v1 = rec.rows(e, comp)
            assert list(t1) == list(t0) and sorted(t1) == list(t1), (e, comp)
            assert [np.asarray(v).tolist() for v in v1] == [np.asarray(v).tolist() for v in v0], (e, comp)


def test_a_ground_tracker_and_a_moving_camera(tmp_path):
    store = tmp_path / "bus"
    obs, drone = build_bus_store(store, drone=True)
    out = tmp_path / "bus.rrd"
    s = write_replay(store, out=out)
    verify(out)
    rec = Recording(out)
    assert s["cameras"] == ["drone"] and s["n_boxes"] == len(drone["obs"])
    assert s["n_observations"] == len(obs) + len(drone["obs"])
    assert rec.instances("/map/tracks/bus/bus/positions", "GeoPoints:positions") == len(obs)
    assert not rec.under("/cameras/bus")
    # asynchronous bus samples stay shown ~1.5 sampling intervals (a visible time range on their entities)
    bp = Recording(out, store="blueprint")
    holds = {e: rb.column("VisibleTimeRanges:ranges").to_pylist()[0][0]["range"]["start"] for e, bs in bp.temporal.items()
             for rb in bs if "VisibleTimeRanges:ranges" in rb.schema.names and e.endswith("positions/visualizers")}
    assert holds and all("/bus/" in e and -10**12 < h < -10**9 for e, h in holds.items())
    # the drone: a footprint per pose (moving over the ground as the poses do), and its trajectory
    t, strips = rec.rows("/ground/lvcs/sensors/drone/footprint", "LineStrips2D:strips")
    assert np.array_equal(t, drone["t_pose"])
    centre_x = np.array([np.mean(np.array(st[0])[:-1, 0]) for st in strips])
    np.testing.assert_allclose(centre_x, drone["centres"][:, 0], atol=0.5)  # nadir: centred under the camera
    # 640 x 480 px at f = 500 px from 50 m: 64 m x 48 m on the ground
    fp = np.array(strips[0][0])
    assert np.ptp(fp[:, 0]) == pytest.approx(64.0, abs=0.1) and np.ptp(fp[:, 1]) == pytest.approx(48.0, abs=0.1)
    traj = np.array(rec.static_value("/ground/lvcs/sensors/drone/trajectory", "LineStrips2D:strips")[0])
    np.testing.assert_allclose(traj, drone["centres"][:, :2], atol=1e-3)
    assert rec.rows("/map/sensors/drone/footprint", "GeoLineStrings:line_strings")[1]


# -- the command line ---------------------------------------------------------------------------

def test_cli_writes_a_replay_and_says_how_to_open_it(virat, tmp_path):
    out = tmp_path / "cli.rrd"
    p = run_cli("replay", virat[0], "--track", "virat:3", "-o", out, check=0, timeout=300)
    assert f"rerun {out}" in p.stdout and "Traceback" not in p.stderr
    verify(out)
    assert "/ground/lvcs/selection/" + rr.escape_entity_path_part("virat:3") in Recording(out).entities


@pytest.mark.parametrize("args, code, text", [
    (["--event", "no-such-event"], 1, "event 'no-such-event' is not in the store"),
    (["--track", "virat:999"], 1, "track 'virat:999' is not in the store"),
    (["--sensor", "nope"], 1, "sensor 'nope' is not in the store"),
    (["--start", "yesterday"], 2, "not an ISO 8601 time"),
    (["--start", "2026-01-02T04:00:00Z", "--end", "2026-01-02T03:00:00Z"], 2, "ends before it starts"),
    (["--port", "9999"], 2, "--port goes with --web or --spawn"),
    (["--layout", "no-such-layout"], 1, "neither a file nor a shipped layout"),
])
def test_cli_errors_are_clear(virat, tmp_path, capsys, args, code, text):
    out = tmp_path / "x.rrd"
    assert cli_main(["replay", str(virat[0]), *args, "-o", str(out)]) == code
    err = capsys.readouterr().err
    assert text in err and "Traceback" not in err
    assert not out.exists()


def test_spawn_without_a_display_says_so(virat, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli_main(["replay", str(virat[0]), "--spawn"]) == 2
    err = capsys.readouterr().err
    assert "no display" in err and "--web" in err


def test_a_failed_replay_leaves_no_partial_file_and_keeps_the_old_one(virat, tmp_path, monkeypatch):
    from iu_tracks.replay import stream

    out = tmp_path / "keep.rrd"
    out.write_bytes(b"an earlier recording")

    def broken(self, raw, lo_ns):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(stream.ObservationStream, "prepare_window", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_replay(virat[0], out=out)
    assert out.read_bytes() == b"an earlier recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.rrd"]


def test_no_query_thread_outlives_a_replay(virat, tmp_path, monkeypatch):
    """The scene's and the reader's threads (and their cursors) end with the replay, after a
    success and after a failure half-way through the observations."""
    import threading

    from iu_tracks.replay import stream

    def ours():
        return sorted(t.name for t in threading.enumerate() if t.name.startswith("replay-"))

    seen = []
    real = stream.ObservationStream.prepare_window

    def spy(self, raw, lo_ns):
        seen.append(ours())
        return real(self, raw, lo_ns)

    monkeypatch.setattr(stream.ObservationStream, "prepare_window", spy)
    write_replay(virat[0], out=tmp_path / "a.rrd")
    assert seen and any(seen), "the replay ran no query threads: this test checks nothing"
    assert ours() == []

    def broken(self, raw, lo_ns):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(stream.ObservationStream, "prepare_window", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_replay(virat[0], out=tmp_path / "b.rrd")
    assert ours() == []


def test_cli_needs_one_output(virat, capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main(["replay", str(virat[0])])
    assert exc.value.code == 2 and "one of the arguments -o/--output --spawn --web is required" in capsys.readouterr().err


def test_summary_is_json(default_replay):
    json.dumps(default_replay[1])
    assert REPO.is_dir()


# -- the observation stream's arrangement on rows as a store may hold them ---------------------

def _scrambled_store(path: Path, orphan: int = 5):
    """A camera's 12 tracks over 200 frames at 25 fps in three classes, with random dropouts and
    one track absent for 4 s (a gap longer than max_gap_s), inserted in three batches of
    shuffled rows (so a scan is not in time order), and track `orphan` missing from the tracks
    table. Returns the observations (class 'unknown' for the orphan)."""
    from iu_tracks.store import Site, init_store, writer
    from test_replay_store import _insert, _tracks_sql

    rng = np.random.default_rng(7)
    f = np.repeat(np.arange(200), 12)
    k = np.tile(np.arange(12), 200)
    keep = (rng.random(len(f)) > 0.15) & ~((k == 3) & (f >= 50) & (f < 150))
    f, k = f[keep], k[keep]
    n = len(f)
    x, y = rng.normal(0, 20, n), rng.normal(0, 20, n)
    obs = pd.DataFrame({
        "track_id": "cam:" + pd.Series(k).astype(str), "sensor": "cam", "t_ns": T0_NS + f * 40_000_000, "frame": f + 1,
        "box_left_px": rng.uniform(0, 600, n), "box_top_px": rng.uniform(0, 400, n),
        "box_width_px": rng.uniform(5, 60, n), "box_height_px": rng.uniform(5, 90, n),
        "x_m": x, "y_m": y, "z_m": 0.0, "lat_deg": 48.1 + y * 1e-5, "lon_deg": 11.5 + x * 1e-5, "h_m": 500.0,
        "class": np.array(["person", "car", "bicycle"])[k % 3],
    })
    obs.loc[k == orphan, "class"] = "unknown"
    init_store(path, Site(48.1, 11.5, 500.0))
    with writer(path, "test") as con:
        con.execute("INSERT INTO sensors VALUES ('cam', 'camera', NULL, 1280, 720, now())")
        for part in np.array_split(rng.permutation(n), 3):
            _insert(con, "observations", obs.iloc[part].drop(columns=["class"]))
        _tracks_sql(con, obs[k != orphan])
    return obs


def test_scrambled_rows_and_a_track_missing_from_the_tracks_table(tmp_path):
    from iu_tracks.store import connect

    store = tmp_path / "scrambled"
    obs = _scrambled_store(store)
    con = connect(store)
    t_scan = con.execute("SELECT epoch_ns(t) FROM observations").fetchnumpy()["epoch_ns(t)"]
    con.close()
    assert (np.diff(t_scan) < 0).any(), "the store's scan is out of time order, as the test needs"
    layout = tmp_path / "small.toml"
    layout.write_text("[replay]\nwindow_rows = 400\n")
    out = tmp_path / "scrambled.rrd"
    s = write_replay(store, out=out, layout=layout)
    verify(out)
    rec = Recording(out)
    assert s["windows"] >= 4 and s["n_observations"] == s["n_boxes"] == len(obs)
    prev_t = obs.sort_values("t_ns").groupby("track_id")["t_ns"].shift(1)
    trail = obs[(obs["t_ns"] - prev_t.reindex(obs.index)) <= 3.0e9]
    for cls, grp in obs.groupby("class"):  # the orphan's rows are kept, under class 'unknown'
        t, centers = rec.rows(f"/cameras/cam/boxes/{cls}", "Boxes2D:centers")
        _, labels = rec.rows(f"/cameras/cam/boxes/{cls}", "Boxes2D:labels")
        assert np.array_equal(t, np.unique(grp["t_ns"])), "one row per instant, in time order"
        assert sum(len(v) for v in centers) == len(grp)
        for i in (0, len(t) // 2, len(t) - 1):  # each instant's boxes are its observations
            at = grp[grp["t_ns"] == t[i]]
            got = dict(zip(labels[i], centers[i]))
            assert set(got) == {tid.split(":")[1] for tid in at["track_id"]}
            for r in at.itertuples():
                np.testing.assert_allclose(got[r.track_id.split(":")[1]],
                                           [r.box_left_px + r.box_width_px / 2, r.box_top_px + r.box_height_px / 2], rtol=1e-6)
        _, strips = rec.rows(f"/ground/lvcs/tracks/cam/{cls}/trails", "LineStrips2D:strips")
        assert sum(len(v) for v in strips) == (trail["class"] == cls).sum()
        # a segment joins a track's sample to its previous one: the segment's end is a position of that instant
        _, pos = rec.rows(f"/ground/lvcs/tracks/cam/{cls}/positions", "Points2D:positions")
        ends = {tuple(np.round(seg[1], 3)) for row in strips for seg in row}
        assert ends <= {tuple(np.round(p, 3)) for row in pos for p in row}
    assert rec.instances("/map/tracks/cam/unknown/positions", "GeoPoints:positions") == (obs["class"] == "unknown").sum()


def test_chip_images_carry_their_observations_frames(virat, default_replay):
    """The chip batches (chip_reads.read_chips) are the chips of the chip tracks in the span, in time
    order, each with the frame of the observation at its track and time (null where there is
    none); in the recording, the slots' image rows are on the frame timeline too."""
    from iu_tracks.replay import chip_reads
    from iu_tracks.store import connect

    store = virat[0]
    con = connect(store)
    tracks = [r[0] for r in con.execute("SELECT DISTINCT track_id FROM chips ORDER BY 1").fetchall()][::2]  # some of them
    chip_reads.set_chip_tracks(con, tracks)
    lo, hi = con.execute("SELECT epoch_us(min(t)), epoch_us(max(t)) + 1 FROM observations").fetchone()
    frames = {(k, t): f for k, t, f in con.execute("SELECT track_id, epoch_ns(t), frame FROM observations").fetchall()}
    chips = con.execute("SELECT track_id, epoch_ns(t) FROM chips WHERE image IS NOT NULL").fetchall()
    for a, b in ((lo, hi), (lo + (hi - lo) // 3, lo + (hi - lo) // 2), (hi, hi + 10**6)):
        got = chip_reads.read_chips(con, a, b)
        keys = list(zip(got.column("track_id").to_pylist(), got.column("t_ns").to_pylist()))
        want = sorted((t, k) for k, t in chips if k in tracks and a * 1000 <= t < b * 1000)
        assert [(t, k) for k, t in keys] == want and (len(want) > 0) == (a < hi)
        assert got.column("frame").to_pylist() == [frames.get(key) for key in keys]
    assert pc.sum(pc.is_valid(chip_reads.read_chips(con, lo, hi).column("frame"))).as_py() > 0
    con.close()
    rec = default_replay[2]
    slots = rec.under("/cameras/virat/chips/")
    on_frames = [(e, f) for e in slots for rb in rec.temporal[e]
                 if "EncodedImage:blob" in rb.schema.names and "frame" in rb.schema.names for f in rb.column("frame").to_pylist()]
    assert slots and on_frames and default_replay[1]["n_chips"] > 0


def test_an_event_is_found_by_a_prefix_of_its_id(virat):
    """`--event` takes a unique prefix of the id, as `explain` does (the help shows `--event 3f2a9c`);
    a prefix of several ids names a few of them."""
    from iu_tracks.errors import InputError
    from iu_tracks.replay.source import find_event
    from iu_tracks.store import connect

    store, info, _ = virat
    ids = sorted(info["events"]["event_id"])
    con = connect(store)
    try:
        unique = next(i[:k] for i in ids for k in range(4, len(i)) if sum(j.startswith(i[:k]) for j in ids) == 1)
        assert find_event(con, unique)["event_id"].startswith(unique)
        assert find_event(con, ids[0])["event_id"] == ids[0]
        with pytest.raises(InputError, match="give more of the id"):
            find_event(con, "")
    finally:
        con.close()

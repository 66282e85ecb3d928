"""Ingest one file: read and validate, georegister, smooth, write, link, cut chips; one transaction.

Rows already in the store (same track and time) are not written again, and a file whose content
was ingested before for the same sensor adds nothing: re-running an ingest is safe. A file counts
as ingested (an `ingests` row) only when rows of it landed; `replace` deletes the earlier ingests
of the file (same content or path, for the sensor) in the commit that lands the new rows
(`undo.py`).

Layout of the work (10 M rows fit in a few GB): the file is parsed in blocks into compact numpy
columns (about 70 bytes a row); georegistration is one vectorised call; the smoother runs on
whole tracks in chunks of about a million rows (tracks never split); observations are written in
time order, in batches, inside the one transaction, so every data file covers a short time span
and a time window reads few of them (`write.py`; an event file goes to `annotated.py`). A `kill -9`
before the commit leaves the store as it was.

Two cores: the parse runs while the store opens; duplicates are found while the sensor model maps
the rows; the tracks are smoothed in the order the time batches need them (by the first batch
holding each), and a batch is encoded to Parquet (two writer threads) as soon as the smoother has
finished every track in it, while the smoother (which holds the GIL in its per-step loop) goes on
(the batches' WGS84 positions are worked out meanwhile, in a thread of their own); the tracks
table is refreshed and fragments linked while the last files are encoded.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError, UsageError
from ..parallel import Tasks, background
from ..timetext import iso_ns
from ..store import transact
from ..store import site as store_site
from . import annotated, classify, linking, motion, table_layout, undo
from .prefetch import Prefetch, file_sha256  # noqa: F401 (file_sha256 re-exported)
from .georegister import SPLIT_ROWS, Obs, _track_time_order, georegister  # noqa: F401 (re-exported)
from .profile import Profile, find_profile
from .readers import Parsed, ReadOptions, reader_for
from .sensors import sensor_model
from .write import OBS_COLUMNS, TS, WRITE_BATCH_ROWS, ObservationWriter, write_observations  # noqa: F401 (re-exported)

log = logging.getLogger("iu_tracks")



@dataclass
class IngestResult:
    ingest_id: str
    file: Path
    n_rows: int = 0          # data rows in the file
    n_valid: int = 0         # rows that passed validation
    n_written: int = 0       # rows written (valid rows not already in the store)
    n_already: int = 0       # valid rows the store holds as they are (the same track, time, place): not written again
    n_conflicts: int = 0     # rows rejected: the store holds their track and time at another place
    n_rejected: int = 0
    n_skipped: int = 0       # rows the profile declares are not observations (e.g. SDD lost=1)
    n_tracks: int = 0
    n_events: int = 0        # events written (event formats)
    n_linked: int = 0        # fragments that joined a linked track
    linking: str = ""        # whether linking ran: "on", "off" (asked or the profile) or "off: annotated ids"
    n_chips: int = 0
    already: bool = False    # the same file was ingested before for this sensor
    earlier: tuple = ()      # already: (ingest_id, format) of that earlier ingest
    replaced: list = field(default_factory=list)  # what `replace` deleted: undo.forget's counts per earlier ingest
    rejects: list[str] = field(default_factory=list)
    reject_file: Path | None = None
    skip_reasons: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)  # wall seconds per step
    cpu: dict = field(default_factory=dict)      # CPU seconds per step (all threads)
    cpu_main: dict = field(default_factory=dict)  # CPU seconds per step of the calling thread (the serial part)

    @property
    def every_row_rejected(self) -> bool:
        """Not one row of the file could be read: the format, not the rows, is wrong (rows rejected
        for a conflict with the store were read)."""
        return self.n_rows > 0 and self.n_rejected - self.n_conflicts >= self.n_rows and not self.n_written


class NothingLanded(InputError):
    """`replace`: the new ingest landed no row, so nothing was replaced (rolled back); `result`
    holds its rejects."""

    def __init__(self, message: str, result: IngestResult):
        super().__init__(message)
        self.result = result


@dataclass(frozen=True)
class ChipOptions:
    """Where chips come from and how they are encoded (ingest --video/--frames)."""

    video: Path | None = None      # a video file cv2.VideoCapture can read
    frames: Path | None = None     # or a folder of frame images, sorted by name
    format: str | None = None      # jpeg | webp (default: the profile's [chips] format)
    quality: int | None = None     # 1..100 (default: the profile's)
    every: int = 1                 # the video (frames) holds every n-th frame of the boxes' clock

    @property
    def wanted(self) -> bool:
        return self.video is not None or self.frames is not None


def new_run_id(kind: str) -> str:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return f"{kind}-{stamp}-{uuid.uuid4().hex[:8]}"


class _Clock:
    """Wall and CPU seconds per step (result.timings, result.cpu)."""

    def __init__(self, result: IngestResult, progress):
        import time

        self._time, self._cpu, self._main = time.perf_counter, time.process_time, time.thread_time
        self.t, self.c, self.m = self._time(), self._cpu(), self._main()
        self.result, self.progress = result, progress

    def step(self, name: str) -> None:
        now, cpu, main = self._time(), self._cpu(), self._main()
        r = self.result
        r.timings[name] = r.timings.get(name, 0.0) + now - self.t
        r.cpu[name] = r.cpu.get(name, 0.0) + cpu - self.c
        r.cpu_main[name] = r.cpu_main.get(name, 0.0) + main - self.m
        self.t, self.c, self.m = now, cpu, main
        if self.progress is not None:
            self.progress.step(name)  # an iu_tracks.progress.Progress


def ingest_file(store, path, sensor: str, fmt: str | None, opts: ReadOptions, command: str | None = None,
                progress=None, *, profile=None, chips: ChipOptions = ChipOptions(),
                link: bool | None = None, replace: bool = False, prefetch: Prefetch | None = None) -> IngestResult:
    """Ingest `path` as observations (or events) of `sensor`, read as format `fmt` (a shipped
    profile or built-in reader) or by `profile` (a Profile or a profile file); one transaction.

    `link`: link the sensor's fragments in the ingested time range (default: the profile's
    [link] enabled, except for annotated inputs, whose ids are identities: MOT ground truth,
    VIRAT objects). `chips`: cut appearance chips from a video or frames. `replace`: delete
    the earlier ingests of this file for `sensor` (same content or path) in the same commit; if
    the new one lands no row, NothingLanded is raised and the store is left as it was.
    `prefetch`: the hash and parse begun for the file before this was imported (prefetch.begin).
    """
    typed, path = path, Path(path).resolve()  # the messages name the path as typed
    store = Path(store).resolve()
    if path.is_dir():
        raise UsageError(f"input file {typed} is a directory; give a file")
    if not path.is_file():
        raise UsageError(f"input file {typed} does not exist")
    prof = profile if isinstance(profile, Profile) else find_profile(fmt, profile)
    rd = reader_for(prof)
    opts = dataclasses.replace(
        opts, fps=opts.fps if opts.fps is not None else prof.time.fps,
        default_class=opts.default_class if opts.default_class != "unknown" else prof.classes.default)
    boxes = prof.reader in ("mot", "virat") or (prof.reader == "table" and "box_left_px" in prof.columns
                                                 and "frame" in prof.columns)
    if chips.wanted and not boxes:
        raise UsageError(f"--video/--frames: the {prof.name} format has no image boxes with frame numbers "
                         "to cut chips from")
    result = IngestResult(ingest_id=new_run_id("ingest"), file=path)
    clock = _Clock(result, progress)
    started = datetime.now(timezone.utc)
    # the content hash and the parse run while the store opens (both need nothing from it, and
    # hashlib, Arrow and numpy release the GIL); a file found to be ingested already is dropped
    early = prefetch.take(path, rd) if prefetch is not None else None
    digest_f = early[0] if early else background(file_sha256, path)
    if early and early[1] is not None:
        parsed_f = background(lambda: rd.finish(early[1].result(), opts))
    else:
        parsed_f = background(rd.read, path, opts)

    def body(con):
        digest = digest_f.result()
        if replace:
            result.replaced = [undo.forget(con, i) for i in undo.earlier_ingests(con, sensor, str(path), digest)]
        earlier = con.execute("SELECT ingest_id, format FROM ingests WHERE sha256 = ? AND sensor = ? "
                              "ORDER BY ingest_id LIMIT 1", [digest, sensor]).fetchone()
        result.already, result.earlier = earlier is not None, tuple(earlier or ())
        if result.already and not chips.wanted:
            parsed_f.cancel()
            if early and early[1] is not None:
                early[1].cancel()
            return
        clock.step("open")
        parsed = parsed_f.result()
        clock.step("read")
        do_link = link if link is not None else prof.link.enabled and not parsed.identities
        result.linking = "on" if do_link else "off: annotated ids" if link is None and prof.link.enabled else "off"
        table_layout.ensure(con)
        if rd.produces == "events":
            annotated.ingest_events(con, parsed, sensor, path, result)
        else:
            _ingest_observations(con, parsed, sensor, prof, path, result, clock, chips, do_link, opts.default_class)
        if result.already:  # a chips-only pass: its own run row, no second ingest row
            details = {"file": str(path), "sensor": sensor, "format": prof.name, "chips": result.n_chips}
            con.execute("INSERT INTO runs VALUES (?, 'chips', ?, now(), NULL, NULL, NULL, 'ok', ?, ?)",
                        [result.ingest_id.replace("ingest-", "chips-", 1), started, command, json.dumps(details)])
            return
        _record_ingest(con, store, path, sensor, prof, parsed, digest, result, started, command)

    transact(store, body, command)
    clock.step("commit")
    if result.reject_file:
        _write_rejects(path, result)
    return result


def _record_ingest(con, store, path, sensor, prof, parsed, digest, result, started, command) -> None:
    """The ingest's counts on `result`, its `ingests` row (only if it landed rows: a file counts
    as ingested only with the rows it landed) and its `runs` row; NothingLanded for a --replace
    that would replace the old rows with none."""
    result.rejects = parsed.rejects.messages(path) + parsed.extra_rejects
    result.n_rejected = len(result.rejects)
    result.n_rows = parsed.n_rows
    result.n_skipped = parsed.n_skipped
    result.skip_reasons = {k: v for k, v in parsed.skip_reasons.items() if v}
    landed = result.n_written > 0
    # no list of a file of which every row was rejected (the wrong format): it would be the whole
    # file again, on every failed attempt; the error names the first reasons, `runs` the count
    keep = result.rejects and not result.every_row_rejected
    result.reject_file = store / "rejects" / f"{result.ingest_id}.txt" if keep else None
    if not landed and result.replaced:
        raise NothingLanded(f"{path}: --replace: the new ingest lands no row ({result.n_rejected} rejected, "
                            f"{result.n_valid} valid rows already stored); nothing was replaced", result)
    if landed:
        con.execute("INSERT INTO ingests VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    [result.ingest_id, str(path), digest, sensor, prof.name, result.n_rows, result.n_valid,
                     result.n_rejected, str(result.reject_file) if result.reject_file else None])
    details = {"file": str(path), "sensor": sensor, "format": prof.name, "rows": result.n_rows,
               "valid": result.n_valid, "written": result.n_written, "rejected": result.n_rejected,
               "skipped": result.n_skipped, "skip_reasons": result.skip_reasons, "tracks": result.n_tracks,
               "events": result.n_events, "linked_fragments": result.n_linked, "chips": result.n_chips,
               "profile": str(prof.path) if prof.path else prof.name, "replaced": result.replaced,
               "reject_file": str(result.reject_file) if result.reject_file else None}
    run_status = "empty" if not landed else "partial" if result.rejects else "ok"
    con.execute("INSERT INTO runs VALUES (?, 'ingest', ?, now(), NULL, NULL, NULL, ?, ?, ?)",
                [result.ingest_id, started, run_status, command, json.dumps(details)])


def _write_rejects(path, result) -> None:
    """The reject list, after the commit: it describes a run that happened (and a full disk here
    loses the list, not the committed ingest)."""
    try:
        result.reject_file.parent.mkdir(exist_ok=True)
        result.reject_file.write_text("\n".join(result.rejects) + "\n")
    except OSError as exc:
        log.warning("%s: the ingest is committed, but its reject list could not be written to %s: %s",
                    path, result.reject_file, exc.strerror or exc)
        result.reject_file = None


# -- observations ------------------------------------------------------------------------------

def _ingest_observations(con, parsed: Parsed, sensor, prof: Profile, path, result: IngestResult, clock,
                         chips: ChipOptions, do_link: bool, default_class: str = "unknown") -> None:
    model = sensor_model(con, sensor)
    if getattr(model, "pixels", False):  # metre parameters in the camera's pixels (geo/sensors_image_only.py)
        prof = dataclasses.replace(prof, smooth=model.in_pixels(prof.smooth),
                                   link=dataclasses.replace(prof.link, params=model.in_pixels(prof.link.params)))
    origin = store_site(con)
    size = _image_size(con, sensor)  # looked up once: a query costs ~10 ms in a DuckLake transaction
    rows = parsed.rows
    _reject_nul(rows, parsed.rejects)
    # duplicates are found (a sort: numpy releases the GIL) while the sensor model maps the rows
    with Tasks(1, name="ingest-duplicates") as pool:
        by_track = pool.submit(_reject_duplicates, rows, parsed.rejects)
        obs, by_track = georegister(rows, sensor, model, origin, parsed.rejects, prof.coords.image_point, by_track)
    # the class where the file gives none: inferred from size and speed (class_source)
    obs.track_class, obs.track_class_source = classify.assign(obs, rows["class"].cat.categories, default_class, model,
                                                              prof.coords.image_point, size)
    clock.step("georegister")
    result.n_valid = len(obs)
    if result.already:  # chips for a file ingested before: no observation is written again
        from . import chips as chipmod

        result.n_chips = chipmod.cut_chips(con, obs, sensor, parsed.first_frame, chips, prof.chips, result.ingest_id)
        clock.step("chips")
        return
    # the observations are written while the smoother runs: a time-ordered batch goes to the
    # writer's threads (WGS84 conversion, Arrow, Parquet encoding: numpy and pyarrow release the
    # GIL) as soon as every track in it is smoothed; the smoother's per-step loop holds the GIL,
    # so the two share the cores
    # (the smoother's results stay in (track, time) order; each batch gathers its rows from
    # them in its writer thread)
    out = ObservationWriter(con, obs, sensor, origin, result.ingest_id)
    result.n_conflicts = _reject_conflicts(obs, out, parsed.rejects)
    result.n_already = len(obs) - out.n_fresh - result.n_conflicts
    result.n_valid -= result.n_conflicts
    try:
        n = len(obs)
        obs.motion = {c: np.empty(n) for c in motion.MOTION_COLUMNS}
        obs.from_track = np.empty(n, np.intp)
        obs.from_track[by_track] = np.arange(n)
        _, summaries = motion.smooth_obs(obs, by_track, prof.smooth, sensor, want_summaries=do_link,
                                         velocity_window_s=prof.link.params.velocity_window_s,
                                         out=obs.motion, on_chunk=out.smoothed, track_order=True,
                                         order_key=out.track_key)
        clock.step("smooth")
        # the last batches are still being encoded: the tracks table is refreshed and the
        # fragments linked meanwhile (the linker registers the files first if it must read
        # observations: a fragment continuing one stored before)
        result.n_written, result.n_tracks = out.close(register=False)
        if do_link and result.n_written:
            t0, t1 = int(obs.cols["t_ns"].min()), int(obs.cols["t_ns"].max())
            result.n_linked = linking.relink(con, sensor, t0, t1, summaries, prof.link.params, prof.smooth,
                                             prof.link.border_px, _edges(obs, size),
                                             observations_ready=out.register, image_size=size)
            clock.step("link")
        out.register()
    except BaseException:
        out.abort()
        raise
    clock.step("write")
    if chips.wanted:
        from . import chips as chipmod

        result.n_chips = chipmod.cut_chips(con, obs, sensor, parsed.first_frame, chips, prof.chips, result.ingest_id)
        clock.step("chips")


def _image_size(con, sensor: str) -> tuple[int, int] | None:
    """The sensor's image W x H px (None where the sensors table does not know it)."""
    size = con.execute("SELECT image_width_px, image_height_px FROM sensors WHERE name = ?", [sensor]).fetchone()
    return (int(size[0]), int(size[1])) if size and size[0] and size[1] else None


def _edges(obs: Obs, size: tuple[int, int] | None) -> pd.DataFrame | None:
    """Distance of each track's first and last box to the image edge, px (None: no boxes or no
    size: the sensor's W x H px)."""
    c = obs.cols
    if "box_left_px" not in c or not size or not len(obs):
        return None
    w, h = size
    order = obs.by_track
    cnt = obs.track_aggs["n"] if obs.track_aggs is not None else None
    if cnt is not None and cnt.size and (cnt > 0).all() and int(cnt.sum()) == len(order):
        # every track's rows, by code: where each starts in the (track, time) order, without a pass over it
        track = np.arange(cnt.size)
        starts = np.cumsum(cnt) - cnt
        ends = starts + cnt - 1
    else:
        track = obs.track[order]
        starts = np.flatnonzero(np.r_[True, track[1:] != track[:-1]])
        ends = np.r_[starts[1:], len(order)] - 1
        track = track[starts]

    def edge(rows):
        left, top = c["box_left_px"][rows], c["box_top_px"][rows]
        return np.minimum.reduce([left, top, w - left - c["box_width_px"][rows], h - top - c["box_height_px"][rows]])
    return pd.DataFrame({"track_id": obs.names[track], "first_edge_px": edge(order[starts]),
                         "last_edge_px": edge(order[ends])})


def _reject_nul(rows: pd.DataFrame, rejects) -> None:
    """Rows whose track id or class holds a NUL character: the catalog cannot store it (a
    DuckLake statistic is a C string), so the row is rejected, not the file."""
    for col in ("source_id", "class"):
        if col not in rows or not len(rows):
            continue
        cats = rows[col].cat.categories
        bad_cat = np.asarray(cats.astype(str).str.contains("\x00", regex=False), dtype=bool)
        if not bad_cat.any():
            continue
        codes = rows[col].cat.codes.to_numpy()
        bad_row = np.zeros(len(rows), bool)
        bad_row[codes >= 0] = bad_cat[codes[codes >= 0]]
        mask = np.zeros(rejects.n, dtype=bool)
        mask[rows["line"].to_numpy()[bad_row] - 1] = True
        what = "track id" if col == "source_id" else "class"
        rejects.add(mask, f"{what} holds a NUL character (\\x00): not storable")


def _reject_conflicts(obs, out, rejects) -> int:
    """Reject the rows whose track and time the store holds at another place (`out.moved`): the
    file is not the stored one sent again (most likely another sequence whose ids restart, given
    this sensor). Python work only per such row."""
    if not len(out.moved):
        return 0
    bad = np.zeros(rejects.n, dtype=bool)
    reason = np.full(rejects.n, None, dtype=object)
    for r, d in zip(out.moved, out.moved_m):
        ln = obs.line[r]
        bad[ln - 1] = True
        reason[ln - 1] = (f"track {obs.names[obs.track[r]]} at {iso_ns(int(obs.cols['t_ns'][r]))}: the store holds "
                          f"this track at this time {d:.2f} m away; not written (another sequence whose ids "
                          f"restart? give it a sensor of its own)")
    rejects.add(bad, reason)
    return int(bad.sum())


def _reject_duplicates(rows: pd.DataFrame, rejects) -> np.ndarray:
    """Two rows for one (track, time): a repeated identical row is rejected as a duplicate of
    the first; rows that disagree are all rejected, since which one is right cannot be known.
    Returns the rows' (track, time) order, which the smoother needs too."""
    code = rows["source_id"].cat.codes.to_numpy() if len(rows) else np.zeros(0, np.int32)
    t = rows["t_ns"].to_numpy()
    order = _track_time_order(code, t)
    cs, ts = code[order], t[order]
    same = (cs[1:] == cs[:-1]) & (ts[1:] == ts[:-1])
    if not same.any():
        return order
    dup_pos = np.zeros(len(rows), dtype=bool)
    dup_pos[1:] |= same
    dup_pos[:-1] |= same
    d = rows.iloc[np.sort(order[dup_pos])]  # only the duplicated rows: rare
    key = ["source_id", "t_ns"]
    value_cols = [c for c in rows.columns if c != "line"]
    g = d.groupby(key, sort=False, observed=True)
    first_line = g["line"].transform("min").to_numpy()
    all_lines = g["line"].transform(lambda s: ", ".join(map(str, sorted(s)))).to_numpy()
    n_variants = g[value_cols].transform("nunique").max(axis=1).to_numpy()
    when = d["frame"].map(lambda f: f"frame {f}") if "frame" in d else d["t_ns"].map(iso_ns)
    bad = np.zeros(rejects.n, dtype=bool)
    reason = np.full(rejects.n, None, dtype=object)
    for ln, first, lines, variants, sid, at in zip(d["line"], first_line, all_lines, n_variants, d["source_id"], when):
        # only the duplicated rows, each with its own message
        if variants > 1:
            bad[ln - 1] = True
            reason[ln - 1] = f"track {sid} has more than one differing row for {at} (lines {lines}); none is kept"
        elif ln != first:
            bad[ln - 1] = True
            reason[ln - 1] = f"duplicate of line {first} (track {sid}, {at})"
    rejects.add(bad, reason)
    return order






def check_sensor_name(name: str) -> str:
    if not name or ":" in name or "/" in name or "+" in name or name.strip() != name:
        raise InputError(f"sensor name {name!r}: expected a non-empty name without ':', '/', '+' or surrounding spaces")
    return name

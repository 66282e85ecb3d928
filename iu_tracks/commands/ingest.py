"""iu-tracks ingest STORE FILE --sensor NAME --format mot --fps FPS --start ISO8601"""

from __future__ import annotations

import logging
import re
import sys
from pathlib import Path

from ..cli import EXIT_FAILED, EXIT_OK, EXIT_REJECTED
from ..errors import InputError, UsageError
from ..progress import for_command
from ._util import LazyHelp, command_parser, parse_time_ns

log = logging.getLogger("iu_tracks")
MAX_REJECTS_SHOWN = 100
FIRST_REASONS = 3  # of a file in the wrong format: its first rejects, in the error


def _formats() -> list[str]:
    """The shipped profiles (each built-in reader has one) and the plug-in readers, listed without
    importing the built-in readers (and pandas with them): run only when help is printed."""
    from ..ingest.formats import READERS
    from ..resources import shipped

    return sorted(set(shipped("ingest")) | set(READERS.plugin_names()))


def register(sub):
    p = command_parser(
        sub, "ingest", "ingest a tracker's output file into the store (one transaction)",
        "iu-tracks ingest /data/site1 cam1.txt --sensor cam1 --format mot --fps 10 --start 2026-06-01T14:00:00Z\n"
        "  iu-tracks ingest /data/site1 cam1.txt --sensor cam1 --format mot --fps 10 --start 2026-06-01T14:00:00Z "
        "--video cam1.mp4\n"
        "  iu-tracks ingest /data/port ais.csv --sensor ais --format ais-suez\n"
        "  iu-tracks ingest /data/site1 tracks.parquet --sensor gps --profile my_tracker.toml",
        description="Read, validate, georegister, smooth and store a file of tracks, link the sensor's "
        "fragments in the ingested time range, and (with --video or --frames) cut appearance chips. "
        "Malformed rows are rejected with file:line: reason (exit status 3), the valid rows land. "
        "Re-ingesting a file adds nothing; a file whose rows were all rejected is not marked ingested; "
        "--replace ingests a file again, deleting its earlier rows in the same commit (`iu-tracks forget` "
        "undoes one ingest). The summary names the ingest id. Formats are the profiles in ingest/*.toml (docs/ingest.md).")
    p.add_argument("store", type=Path)
    p.add_argument("files", type=Path, nargs="+", metavar="FILE")
    p.add_argument("--sensor", required=True, help="sensor the file comes from")
    p.add_argument("--format", metavar="NAME", action=LazyHelp, help=lambda: f"input format: {', '.join(_formats())}")
    p.add_argument("--profile", type=Path, metavar="FILE.toml", help="an ingest profile file (or a shipped profile's name) instead of --format")
    p.add_argument("--fps", type=float, help="frame rate, frames per second (formats timed by frame number)")
    p.add_argument("--start", help="UTC time of the first frame (MOT frame 1, VIRAT frame 0), ISO 8601")
    p.add_argument("--class", dest="default_class", default="unknown",
                   help="class of tracks whose format has none (default: the profile's, else unknown)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--video", type=Path, metavar="FILE", help="cut appearance chips from this video")
    src.add_argument("--frames", type=Path, metavar="DIR", help="cut appearance chips from these frame images (sorted by name)")
    p.add_argument("--video-every", type=int, default=1, metavar="N",
                   help="the video (or --frames) holds every N-th frame of the boxes' clock: its frame k is the "
                   "format's frame index k * N (a 1 fps video of 10 fps tracks: 10); chips are cut on those "
                   "frames only (default 1)")
    p.add_argument("--chip-format", choices=("jpeg", "webp"), help="chip encoding (default: the profile's, jpeg)")
    p.add_argument("--chip-quality", type=int, metavar="Q", help="chip encoder quality 1..100 (default: the profile's, 90)")
    p.add_argument("--replace", action="store_true",
                   help="ingest the file again: its earlier ingests for the sensor (same content or path) are "
                   "deleted - observations, tracks, chips, events derived from them - in the same commit")
    link = p.add_mutually_exclusive_group()
    link.add_argument("--link", dest="link", action="store_true", default=None,
                      help="link the sensor's fragments after the write (the default unless the profile says no "
                      "or the input is annotated: MOT ground truth, VIRAT objects)")
    link.add_argument("--no-link", dest="link", action="store_false", help="do not link fragments")
    return p


def run(args) -> int:
    if not args.format and not args.profile:
        raise UsageError("give the input format: --format NAME or --profile FILE.toml")
    if (args.video or args.frames) and len(args.files) != 1:
        raise UsageError("--video/--frames go with one input file")
    if args.chip_quality is not None and not 1 <= args.chip_quality <= 100:
        raise UsageError(f"--chip-quality {args.chip_quality}: expected an integer in 1..100")
    start_ns = parse_time_ns(args.start) if args.start else None
    if args.video_every < 1:
        raise UsageError(f"--video-every {args.video_every}: expected a whole number of frames >= 1")
    if args.video_every > 1 and not (args.video or args.frames):
        raise UsageError("--video-every goes with --video or --frames")
    # the first file's hash and parse begin now, while the pipeline (pandas, DuckDB) is imported
    from ..ingest.prefetch import begin

    early = begin(args.files[0], args.format, args.profile)
    try:
        return _ingest_files(args, start_ns, early)
    finally:
        if early is not None:
            early.cancel()  # (what ingest_file did not take)


def _ingest_files(args, start_ns, early) -> int:
    from ..ingest.pipeline import ChipOptions, NothingLanded, ingest_file
    from ..ingest.readers import ReadOptions

    opts = ReadOptions(fps=args.fps, start_ns=start_ns, default_class=args.default_class)
    chips = ChipOptions(args.video, args.frames, args.chip_format, args.chip_quality, args.video_every)
    status, failed = EXIT_OK, False
    for f in args.files:
        try:
            with for_command(args, f"ingest {f.name}", "steps") as bar:
                r = ingest_file(args.store, f, args.sensor, args.format, opts, progress=bar, profile=args.profile,
                                chips=chips, link=args.link, replace=args.replace, prefetch=early)
                bar.close(r.n_rows, "rows")
        except NothingLanded as exc:
            if exc.result.every_row_rejected:
                raise InputError(f"{exc}\n{not_this_format(f, args, exc.result.rejects, 'its earlier ingest is kept')}") from None
            show_rejects(exc.result.rejects)
            raise
        if r.already and not chips.wanted:
            log.info("%s: already ingested for sensor %s (ingest %s, as format %s); nothing added "
                     "(ingest --replace reads it again with these options)", f, args.sensor, *r.earlier)
            continue
        if r.already:
            log.info("%s: already ingested for sensor %s; %d chips added", f, args.sensor, r.n_chips)
            continue
        if r.every_row_rejected:
            print(f"iu-tracks ingest: error: {not_this_format(f, args, r.rejects)}", file=sys.stderr)
            failed = True
            continue
        show_rejects(r.rejects)
        for old in r.replaced:
            log.info("%s: replaced ingest %s (%d observations, %d events, %d chips deleted)", f, old["ingest_id"],
                     old["observations"], old["events"] + old["events_invalidated"], old.get("chips", 0))
        if not r.n_written:
            log.info("%s: ingest %s: %d rows, nothing landed, %d rejected%s: the file is not marked as ingested%s", f,
                     r.ingest_id, r.n_rows, r.n_rejected,
                     f", {r.n_already} already in the store (the same track and time)" if r.n_already else "",
                     f"; rejected rows listed in {r.reject_file}" if r.reject_file else "")
            if r.rejects:
                status = EXIT_REJECTED
            continue
        what = f"{r.n_events} events" if r.n_events or not r.n_tracks else f"{r.n_written} written ({r.n_tracks} tracks)"
        extra = []
        if r.n_already:
            extra.append(f"{r.n_already} already in the store (the same track and time: not written again)")
        if r.n_skipped:
            extra.append(f"{r.n_skipped} skipped by the profile (" + ", ".join(f"{k}: {v}" for k, v in r.skip_reasons.items()) + ")")
        if r.linking == "on" and r.n_tracks:  # (an events file has no tracks to link)
            extra.append(f"linking on: {r.n_linked} fragments in linked tracks")
        elif r.linking and r.n_tracks:
            extra.append("linking " + (r.linking + " (--link links them)" if "annotated" in r.linking else r.linking))
        if r.n_chips:
            extra.append(f"{r.n_chips} chips")
        log.info("%s: ingest %s: %d rows, %s, %d rejected%s%s", f, r.ingest_id, r.n_rows, what, r.n_rejected,
                 "".join(f", {e}" for e in extra),
                 f"; rejected rows listed in {r.reject_file}" if r.reject_file else "")
        log.debug("%s: timings %s", f, ", ".join(f"{k} {v:.2f} s" for k, v in r.timings.items()))
        if r.rejects:
            status = EXIT_REJECTED
    return EXIT_FAILED if failed else status


def fast_exit(args) -> bool:
    """The process may end without the interpreter's teardown (cli.entry): every file's ingest
    committed in `transact` and closed its connection, its reject list written, before `run`
    returned; nothing of it runs at exit."""
    return True


def not_this_format(path, args, rejects: list[str], then: str = "the file is not marked as ingested") -> str:
    """The error for a file of which no row could be read: it is not in the format asked for. Its
    first few reasons, not all of them (the whole file again, one line each)."""
    what = f"--format {args.format}" if args.format else f"--profile {args.profile}"
    reasons = []
    for r in rejects[:FIRST_REASONS]:
        m = re.match(r"^.*?:(\d+): (.*)$", r, re.S)
        reasons.append(f"line {m[1]}: {m[2]}" if m else r)
    first = "\n".join(f"  {r}" for r in reasons) or "  no row"
    others = [n for n in _formats() if n != args.format]
    return (f"{path} does not look like {what}: none of its {len(rejects)} rows could be read; the first:\n{first}\n"
            f"is it another format? --format {' | '.join(others)} (docs/ingest.md), or a --profile FILE.toml; {then}")


def show_rejects(rejects: list[str]) -> None:
    for msg in rejects[:MAX_REJECTS_SHOWN]:
        print(msg, file=sys.stderr)
    if len(rejects) > MAX_REJECTS_SHOWN:
        print(f"... and {len(rejects) - MAX_REJECTS_SHOWN} more", file=sys.stderr)

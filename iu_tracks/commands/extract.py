"""iu-tracks extract STORE [--rules FILE] [--since ISO] [--until ISO] [--per-sensor]"""

from __future__ import annotations

import importlib
import logging
from pathlib import Path

from ..errors import UsageError
from ..progress import for_command
from ._util import command_parser, parse_time_ns

log = logging.getLogger("iu_tracks")


def register(sub):
    p = command_parser(
        sub, "extract", "derive events from the stored tracks (incremental and idempotent)",
        "iu-tracks extract /data/site1 --since 2026-01-02T00:00:00Z --until 2026-01-02T01:00:00Z",
        description="Derive the primitive events (START, END, STOP, TURN, SPEED_CHANGE, ENTER, EXIT, DWELL, "
        "APPROACH, DEPART, MEET, FOLLOW) of the stored tracks and store them in one transaction. Without "
        "--since/--until each sensor resumes where the last run's events became final; with them, the "
        "events starting in [since, until) are replaced. Re-running a window gives the same events. On a store with more "
        "than one sensor the tracks are first associated across sensors into site_tracks (docs/worldlines.md), "
        "from the same read of the observations, and the events are made on the site tracks: a mover seen by two "
        "cameras makes one ENTER, and MEET / FOLLOW pair movers of different cameras; --per-sensor makes them "
        "per sensor track instead.")
    p.add_argument("store", type=Path, help="the store directory")
    p.add_argument("--rules", type=Path, default=None, metavar="FILE|NAME",
                   help="a rule set TOML, or a shipped rule set's name, e.g. sim or gps-vehicles (default: the one the "
                   "store's ingest profiles name, e.g. gps-vehicles for bods; else events/default.toml)")
    p.add_argument("--since", default=None, help="window start, ISO 8601 UTC (e.g. 2026-01-02T00:00:00Z)")
    p.add_argument("--until", default=None, help="window end (exclusive), ISO 8601 UTC")
    p.add_argument("--per-sensor", action="store_true",
                   help="make events per sensor track (each camera's own), not per site track; site_tracks are "
                   "still computed, afterwards")
    p.add_argument("--executor", choices=["local", "dask"], default="local",
                   help="compute in this process (default) or on a Dask cluster (the dask extra: pip install '.[dask]'; "
                   "with --per-sensor on a store of several sensors)")
    p.add_argument("--scheduler", metavar="tcp://HOST:8786", help="with --executor dask: a running scheduler")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="with --executor dask and no --scheduler: a local cluster of N worker processes (default 2)")
    p.add_argument("--partition-s", type=float, default=None, metavar="S",
                   help="length of a time partition, seconds: the local executor runs two at a time where two "
                   "cores are free (default 3600, and at least 8 of the rules' margins), dask one per task "
                   "(default 3600)")
    return p


def run(args) -> int:
    from ..parallel import background

    # pandas (0.3 s of imports) on a thread of its own, while this one opens the store and reads
    # the run's bookkeeping: DuckDB works without the GIL (events/reads.py, runner.py: they
    # import pandas where they use it, first to hand over the tracks); then pyarrow.dataset, which
    # DuckDB imports at the events' insert (0.03 s), while this one reads the observations
    background(_import, "pandas", "pyarrow.dataset")
    from ..events.runner import run_extract

    since = parse_time_ns(args.since) if args.since else None
    until = parse_time_ns(args.until) if args.until else None
    if since is not None and until is not None and until <= since:
        raise UsageError(f"--until {args.until} must be after --since {args.since}")
    executor = None
    if args.executor == "dask":
        from ..events.distributed import DaskExecutor

        executor = DaskExecutor(scheduler=args.scheduler, workers=args.workers,
                                partition_s=3600.0 if args.partition_s is None else args.partition_s)
    elif args.scheduler:
        raise UsageError("--scheduler needs --executor dask")
    if args.partition_s is not None and not args.partition_s > 0:
        raise UsageError(f"--partition-s {args.partition_s}: expected > 0")
    with for_command(args, "extract", "observations") as bar:
        summary = run_extract(args.store, rules_path=args.rules, since_ns=since, until_ns=until,
                              progress=lambda stage, done, total: bar.phase(stage), executor=executor,
                              per_sensor=args.per_sensor, partition_s=None if executor else args.partition_s)
        bar.close(summary["n_obs"])
    if summary["per_sensor"]:  # a store of one sensor has no site tracks to make
        site = _site_tracks(args.store) if summary["n_sensors"] > 1 else None
    else:
        site = summary["site"]
    if not args.quiet:
        lo, hi = summary["window"]
        print(f"run {summary['run_id']}: {summary['n_events']} events from {summary['n_obs']} observations "
              f"(window {lo or 'start'} .. {hi or 'end'}; {summary['deleted']} earlier events replaced; "
              f"rules {summary['rules_file']})")
        for typ, n in summary["counts"].items():
            print(f"  {typ:<13} {n}")
        if site and not site.get("skipped"):
            on = "" if summary["per_sensor"] else "; events are on site tracks"
            print(f"site tracks: {site['site_tracks']} ({site['multi_member']} seen by more than one sensor track; "
                  f"{site['overlaps']} overlap links, {site['handoffs']} hand-offs{on})")
    return 0


def _import(*names: str) -> None:
    for name in names:
        importlib.import_module(name)


def fast_exit(args) -> bool:
    """The process may end without the interpreter's teardown (cli.entry): the run committed in
    `transact` and closed its connections; a Dask executor's client and cluster end at exit."""
    return args.executor == "local"


def _site_tracks(store):
    """Cross-sensor association into site_tracks (a store with more than one sensor; imported
    only then: it loads scipy's statistics)."""
    from ..site.site_tracks import compute_site_tracks

    return compute_site_tracks(store, if_changed=True)

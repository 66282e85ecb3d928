"""The `iu-tracks` command line: one module per command under `iu_tracks.commands`.

Exit codes: 0 done, 1 failed (nothing written), 2 usage, 3 done with rejected input rows.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib
import logging
import os
import re
import sys
import threading

from . import __version__
from .errors import IuTracksError, UsageError, environment_fault

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_REJECTED = 0, 1, 2, 3

# order is the order of `iu-tracks --help`
COMMANDS = [
    "init", "sensor", "objects", "ingest", "forget", "chips", "extract", "events", "evaluate", "explain",
    "replay", "sql", "query", "status", "compact", "demo",
]

log = logging.getLogger("iu_tracks")


class _Parser(argparse.ArgumentParser):
    """argparse, with usage errors as exit status 2 and the message on stderr."""

    def error(self, message):  # noqa: D102
        self.print_usage(sys.stderr)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def add_common(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    g.add_argument("-v", "--verbose", action="store_true", help="log details to stderr")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole parser, or (`only`) just that command's: each command module imports what it
    needs (pandas, rerun, ...), and a single command need not pay for all of them."""
    parser = _Parser(
        prog="iu-tracks",
        description="Analytics backend for tracks of people and vehicles: ingest, georegister, "
        "store, derive events, query in SQL, replay in rerun.",
        epilog="Example: iu-tracks demo /tmp/iu-demo",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"iu-tracks {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        if only is not None and name != only:
            continue
        try:
            mod = importlib.import_module(f".commands.{name}", __package__)
        except ModuleNotFoundError as exc:
            if exc.name == f"{__package__}.commands.{name}":
                continue  # a command not built yet
            raise
        p = mod.register(sub)
        add_common(p)
        p.set_defaults(_run=mod.run, _parser=p, _fast_exit=getattr(mod, "fast_exit", None))
    return parser


def setup_logging(args) -> None:
    # -q: "print nothing but errors": a note or warning (log.warning) is not an error
    level = logging.ERROR if getattr(args, "quiet", False) else (
        logging.DEBUG if getattr(args, "verbose", False) else logging.INFO)
    logging.basicConfig(level=level, format="%(message)s", stream=sys.stderr, force=True)


_NEGATIVE_VALUE = re.compile(r"-\d[\d.eE]*(,[-+]?[\d.eE]+)+")


def _negative_values(argv: list[str]) -> list[str]:
    """`--origin -33.86,151.21,10`: argparse takes a value that starts with '-' and is not a plain
    negative number for an option, so a southern latitude or western longitude list is joined to
    its option as `--origin=-33.86,...` (the form argparse reads)."""
    out: list[str] = []
    for a in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE_VALUE.fullmatch(a):
            out[-1] = f"{out[-1]}={a}"
        else:
            out.append(a)
    return out


_done: dict = {}  # what `main` ran: `entry` decides from it how the process ends


def main(argv=None) -> int:
    _done.clear()
    argv = _negative_values(sys.argv[1:] if argv is None else [str(a) for a in argv])
    parser = build_parser(argv[0] if argv and argv[0] in COMMANDS else None)
    args, extra = parser.parse_known_args(argv)
    if extra:  # named by the command's own parser: its usage, `iu-tracks status: error: ...`
        (getattr(args, "_parser", None) or parser).error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "_run", None):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    setup_logging(args)
    with _collector_paused(getattr(args, "_fast_exit", None) is not None and args._fast_exit(args)):
        return _run(args)


_entry = {"paused_gc": False}  # `entry` started the process with the collector off


@contextlib.contextmanager
def _collector_paused(pause: bool):
    """A command that ends its process fast (`fast_exit`) runs without the cyclic garbage
    collector, as `entry` starts (the imports, pandas' most, make some hundred thousand objects
    and few cycles, and the collector's walks over them cost 0.05-0.1 s of an extract; the
    engine pauses it anyway); any other command with it, as usual."""
    if _entry["paused_gc"] and not pause:
        _entry["paused_gc"] = False
        gc.enable()
    was = gc.isenabled()
    if pause:
        gc.disable()
    try:
        yield
    finally:
        if pause and was:
            gc.enable()


def _run(args) -> int:
    try:
        rc = int(args._run(args) or EXIT_OK)
        _done["args"] = args  # (returned normally: the command's output and commit are complete)
        return rc
    except UsageError as exc:
        print(f"iu-tracks {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except IuTracksError as exc:
        print(f"iu-tracks {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"iu-tracks {args.command}: interrupted; nothing was committed", file=sys.stderr)
        return EXIT_FAILED
    except BrokenPipeError:
        # the reader of our output went away (`iu-tracks sql ... | head`): stop quietly, and
        # keep Python from failing again when it flushes stdout at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILED
    except Exception as exc:
        # the one place a fault of the machine (disk full, a path that cannot be written or has
        # gone) becomes an error message; every other exception is a bug and keeps its traceback
        fault = environment_fault(exc)
        if fault is None:
            raise
        log.debug("the fault", exc_info=exc)
        print(f"iu-tracks {args.command}: error: {fault}; what the command had not committed was not kept",
              file=sys.stderr)
        return EXIT_FAILED


def entry() -> None:
    """The `iu-tracks` program (and `python -m iu_tracks`): `main`, then the process' exit. A
    command that says it may (`fast_exit(args)` in its module: everything it wrote is committed
    and closed, and nothing of it runs at exit) ends the process without the interpreter's
    teardown of its modules and arrays (0.2-0.3 s after an extract of 3 M observations), once
    its output is flushed; any other command, or one that failed, exits as usual.

    OpenBLAS gets one thread (unless OPENBLAS_NUM_THREADS says otherwise), set before numpy loads
    it: the package multiplies no matrix large enough for BLAS threads (iu_tracks.geo uses einsum),
    and OpenBLAS's second thread spins a core for ~0.08 CPU s after numpy's import, the core the
    command's own second thread needs then (an ingest's parse, an extract's import of pandas)."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    if gc.isenabled():  # (until `main` knows the command: `_collector_paused`)
        gc.disable()
        _entry["paused_gc"] = True
    rc = main()
    args = _done.get("args")
    fast = getattr(args, "_fast_exit", None)
    if fast is not None and fast(args) and _alone():
        try:
            logging.shutdown()  # (flushes the log handlers: stderr)
            sys.stdout.flush()
            sys.stderr.flush()
        except (OSError, ValueError):  # a reader gone, a stream closed: the usual exit reports it
            sys.exit(rc)
        os._exit(rc)
    sys.exit(rc)


def _alone() -> bool:
    """No other thread that the usual exit would wait for (a daemon thread, e.g. tqdm's monitor,
    it would not), and no child process of multiprocessing's (a local Dask cluster's workers)
    that it would end, is left (the idle helper thread of `parallel.both` only waits for work)."""
    par = sys.modules.get(f"{__package__}.parallel")
    idle = par.helper_idle if par is not None else (lambda t: False)
    if any(not t.daemon and not idle(t) for t in threading.enumerate() if t is not threading.main_thread()):
        return False
    mp = sys.modules.get("multiprocessing")
    return mp is None or not mp.active_children()


if __name__ == "__main__":
    entry()

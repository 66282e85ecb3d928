"""The interactive prompt of `iu-tracks sql STORE` (no query given): statements read until EOF,
dot commands (.tables, .schema, .format, .snapshots, .refresh, .help), readline history on a
terminal. Each statement runs through the session of commands/sql.py, checked as there."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from ..errors import IuTracksError, UsageError
from .sql import Session, run_text

log = logging.getLogger("iu_tracks")

HISTORY = Path("~/.iu_tracks_sql_history")
_HELP = """Statements end with ';' and may span lines. Commands:
  .tables             the store's tables
  .schema [TABLE]     columns, types and meanings
  .format [FORMAT]    show or set the output format (table, csv, json)
  .snapshots          the store's snapshots (for --as-of)
  .refresh            reopen the store at its latest snapshot
  .help               this text
  .quit               leave (or Ctrl-D)
"""


def prompt(session: Session, fmt: str, max_rows: int, reopen, stdin=None, stdout=None) -> int:
    """Read statements until EOF. On a terminal: readline editing and history, errors reported and
    the prompt goes on. From a pipe: no prompts, and the first error stops with its exit status."""
    stdin = stdin or sys.stdin
    stdout = stdout or sys.stdout
    interactive = stdin.isatty()
    if fmt == "parquet":
        raise UsageError("the prompt prints results: use --format table, csv or json")
    state = {"session": session, "fmt": fmt, "reopen": reopen, "first": session}
    history = _setup_readline() if interactive else None
    if interactive:
        stdout.write(f"iu-tracks sql: {session.store} at snapshot {session.snapshot} (read-only); .help for help\n")
    buf: list[str] = []
    status = 0
    try:
        while True:
            ps = f"lake@{state['session'].snapshot}> " if not buf else "   ...> "
            try:
                if interactive:
                    line = input(ps)
                else:
                    line = stdin.readline()
                    if not line:
                        raise EOFError
                    line = line.rstrip("\n")
            except EOFError:
                break
            except KeyboardInterrupt:
                stdout.write("\n")
                buf.clear()
                continue
            if not buf and line.strip().startswith("."):
                try:
                    if _dot(line.strip(), state, stdout) == "quit":
                        break
                except IuTracksError as exc:
                    status = _report(exc)
                    if not interactive:
                        return status
                continue
            buf.append(line)
            text = "\n".join(buf).strip()
            if not text:
                buf.clear()
                continue
            if not text.endswith(";"):
                continue
            if history is not None and len(buf) > 1:
                _join_history(len(buf))
            buf.clear()
            try:
                run_text(state["session"], text, state["fmt"], None, max_rows, stream=stdout)
            except IuTracksError as exc:
                status = _report(exc)
                if not interactive:
                    return status
        if buf and "\n".join(buf).strip():
            try:
                run_text(state["session"], "\n".join(buf), state["fmt"], None, max_rows, stream=stdout)
            except IuTracksError as exc:
                return _report(exc)
    finally:
        if history is not None:
            _save_history(history)
        if state["session"] is not session:
            state["session"].close()
    return status if not interactive else 0


def _report(exc: IuTracksError) -> int:
    print(f"iu-tracks sql: error: {exc}", file=sys.stderr)
    return 2 if isinstance(exc, UsageError) else 1


def _dot(line: str, state: dict, out) -> str | None:
    from ..store.schema import TABLES

    cmd, _, arg = line.partition(" ")
    arg = arg.strip()
    session = state["session"]
    if cmd in (".quit", ".exit", ".q"):
        return "quit"
    if cmd == ".help":
        out.write(_HELP)
    elif cmd == ".tables":
        run_text(session, "SELECT table_name FROM duckdb_tables() WHERE database_name = 'lake' ORDER BY 1;",
                 "table", None, 10_000, stream=out)
    elif cmd == ".schema":
        names = [arg] if arg else list(TABLES)
        for t in names:
            if t not in TABLES:
                raise UsageError(f".schema {t}: no such table; tables: {', '.join(TABLES)}")
            out.write(f"{t}\n")
            for col, typ, meaning in TABLES[t]:
                out.write(f"  {col:<16} {typ:<12} {meaning}\n")
    elif cmd == ".format":
        if arg:
            if arg not in ("table", "csv", "json"):
                raise UsageError(f".format {arg}: expected table, csv or json")
            state["fmt"] = arg
        out.write(f"format: {state['fmt']}\n")
    elif cmd == ".snapshots":
        run_text(session, "SELECT snapshot_id, snapshot_time, changes FROM ducklake_snapshots('lake') ORDER BY 1;",
                 "table", None, 100_000, stream=out)
    elif cmd == ".refresh":
        new = state["reopen"]()
        if state["session"] is not state["first"]:
            state["session"].close()
        state["session"] = new
        out.write(f"now at snapshot {new.snapshot}\n")
    else:
        raise UsageError(f"unknown command {cmd!r}; .help lists them")
    return None


def _setup_readline():
    try:
        import readline
    except ImportError:  # no readline on this platform: plain input() still works
        return None
    path = HISTORY.expanduser()
    try:
        readline.read_history_file(path)
    except OSError:
        pass
    readline.set_history_length(5000)
    return path


def _join_history(n: int) -> None:
    """One history entry for a statement typed over `n` lines, so Up recalls it whole."""
    import readline

    last = readline.get_current_history_length()
    lines = [readline.get_history_item(i) for i in range(last - n + 1, last + 1)]
    for i in range(n):
        readline.remove_history_item(last - 1 - i)
    readline.add_history(" ".join(x.strip() for x in lines if x))


def _save_history(path: Path) -> None:
    import readline

    try:
        readline.write_history_file(path)
    except OSError as exc:
        log.debug("could not save the history to %s: %s", path, exc)

"""Helpers shared by the commands: argument types, time parsing (progress: iu_tracks/progress.py)."""

from __future__ import annotations

import argparse
from datetime import datetime, timezone

from ..errors import UsageError
from ..timetext import iso_ns


def command_parser(sub, name: str, help: str, example: str, description: str | None = None):
    return sub.add_parser(
        name,
        help=help,
        description=description or help,
        epilog=f"Example:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


class LazyHelp(argparse._StoreAction):
    """A stored option whose help text is computed when help is printed (`help=` a callable): a
    list drawn from a registry costs `--help` only, not building the parser."""

    @property
    def help(self):
        return self._help() if callable(self._help) else self._help

    @help.setter
    def help(self, value):
        self._help = value


def lazy_module(name: str):
    """The module `name`, executed on its first attribute access (importlib.util.LazyLoader): a
    command module can name DuckDB at its top and `--help` still does not pay for loading it."""
    import importlib.util
    import sys

    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    if spec is None or spec.loader is None:
        raise ModuleNotFoundError(f"No module named {name!r}", name=name)
    spec.loader = importlib.util.LazyLoader(spec.loader)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def make_parent(out) -> None:
    """Create the folders an output file (-o) goes in, as every command's -o does; UsageError when
    a part of the path is a file, or the output itself is a folder."""
    from pathlib import Path

    if Path(out).is_dir():
        raise UsageError(f"-o {out}: that is a folder; give a file name in it, e.g. {Path(out) / 'out'}")
    parent = Path(out).parent
    if parent.is_dir():
        return
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise UsageError(f"-o {out}: cannot make the folder {parent}: a part of that path is a file") from None


def program(name: str) -> str:
    """How to run the installed program `name` (rerun, iu-tracks) from a shell: its name when it is
    on the PATH, else its path in this Python's bin folder (a venv not activated), else its name."""
    import shlex
    import shutil
    import sys
    from pathlib import Path

    if shutil.which(name):
        return name
    beside = Path(sys.executable).parent / name
    return shlex.quote(str(beside)) if beside.is_file() else name


def parse_time_ns(text: str) -> int:
    """ISO 8601 (with 'Z' or an offset; a naive time is taken as UTC) -> int64 UTC nanoseconds."""
    try:
        ts = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise UsageError(f"{text!r} is not an ISO 8601 time (expected e.g. 2026-01-02T03:04:05Z)") from None
    if ts.tzinfo is None:
        ts = ts.replace(tzinfo=timezone.utc)
    import numpy as np  # here, not at the top: --help never needs it

    return int(np.datetime64(ts.astimezone(timezone.utc).replace(tzinfo=None), "ns").astype(np.int64))


def iso_from_ns(t_ns: int) -> str:
    return iso_ns(t_ns)

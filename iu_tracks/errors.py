"""The exception hierarchy of iu-tracks: every failure a user can cause is one of these."""

from __future__ import annotations

import re


class IuTracksError(Exception):
    """Base of every error iu-tracks raises on purpose (exit status 1 on the command line)."""


class UsageError(IuTracksError):
    """A command was called with arguments that cannot work (exit status 2)."""


class InputError(IuTracksError):
    """An input file or value is malformed: names the value, where it came from and what was expected."""


class ConfigError(InputError):
    """A profile, rule set or layout file is invalid: names the file and the key."""


class GeometryError(IuTracksError):
    """A transform or sensor model cannot be built or applied (singular matrix, ray misses ground...)."""


class StoreError(IuTracksError):
    """The store is missing, of the wrong version, or cannot be opened."""


class LockedError(StoreError):
    """Another writer holds the store's writer lock; the message names the holder."""


class MissingDependencyError(IuTracksError):
    """An optional package or a DuckDB extension wheel is not installed; names what to install."""


class EnvironmentFault(IuTracksError):
    """The machine failed the command, not the input or the code: a full disk, a path that cannot
    be written or has gone, no permission, no memory. Names the path and the system's reason."""


# DuckDB's errors that are the machine's (a file it cannot read or write, no memory); any other
# DuckDB error (a binder, parser or internal error) is a bug and keeps its traceback
_DUCKDB_FAULTS = ("IOException", "PermissionException", "OutOfMemoryException")
_FULL = re.compile(r"disk is full|no space left", re.IGNORECASE)
# SQLite's own (Python's sqlite3, on the store's catalog) that are the machine's: SQLITE_IOERR, SQLITE_FULL
_SQLITE_FAULT = re.compile(r"disk I/O error|database or disk is full", re.IGNORECASE)


def environment_fault(exc: BaseException) -> EnvironmentFault | None:
    """`exc` as an EnvironmentFault when it is one (an OSError, a MemoryError, or a DuckDB I/O,
    permission or memory error), else None. DuckDB is not imported for this: if it is not loaded, none of its
    errors can have been raised."""
    import errno
    import sys

    duckdb = sys.modules.get("duckdb")
    sqlite3 = sys.modules.get("sqlite3")
    if isinstance(exc, OSError):
        where = [str(f) for f in (exc.filename, exc.filename2) if f is not None]
        text = exc.strerror or str(exc)  # pyarrow's OSErrors carry only a message
        if where:
            text += ": " + " -> ".join(where)
    elif duckdb is not None and isinstance(exc, tuple(getattr(duckdb, n) for n in _DUCKDB_FAULTS)):
        text = str(exc)
    elif duckdb is not None and isinstance(exc, duckdb.Error) and _FULL.search(str(exc)):
        text = str(exc)  # SQLite's "database or disk is full" through the catalog, whatever its class
    elif sqlite3 is not None and isinstance(exc, sqlite3.OperationalError) and _SQLITE_FAULT.search(str(exc)):
        text = f"the store's SQLite catalog: {exc}"
    elif isinstance(exc, MemoryError):
        text = f"not enough memory{f' ({exc})' if str(exc) else ''}"
    else:
        return None
    if getattr(exc, "errno", None) == errno.ENOSPC or _FULL.search(text):
        text = f"the disk is full ({text})"
    return EnvironmentFault(text)

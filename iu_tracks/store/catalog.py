"""The store's SQLite DuckLake catalog read directly with sqlite3: where a table's rows are.

The DuckLake specification describes its catalog for clients ("all metadata is stored as SQL
tables ... they can be queried in whichever way is best for a client"): a table's rows at a
snapshot are those of its data files (ducklake_data_file), minus the positions its delete files
list (ducklake_delete_file), plus the rows DuckLake keeps inlined in the catalog for small inserts
(ducklake_inlined_data_<table id>_<schema version>); a catalog row is visible at snapshot s when
begin_snapshot <= s and (end_snapshot is null or end_snapshot > s). Reading that here costs ~1 ms,
against ~25 ms for the same answer through DuckLake's functions, and needs no DuckDB connection
(~70 ms to open). Only the catalog version the pinned extension writes is read so; any other, a
PostgreSQL catalog or remote data, and anything this reader does not know (an encrypted or
partial file, a type it does not convert) is None for the caller, who then asks DuckDB.
"""

from __future__ import annotations

import logging
import os
import sqlite3
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from ..errors import StoreError
from .core import Location, check_store

log = logging.getLogger("iu_tracks")

# the DuckLake catalog format read here (ducklake_metadata 'version'): what the pinned ducklake
# extension writes; another version is read through DuckDB instead
CATALOG_VERSIONS = ("1.0",)


class CannotTell(Exception):
    """The catalog is not one this reader knows (another version, no such table): ask DuckDB."""


def visible(alias: str = "") -> str:
    """A catalog row alive at snapshot :s (DuckLake's begin_snapshot / end_snapshot rule)."""
    a = f"{alias}." if alias else ""
    return f"{a}begin_snapshot <= :s AND ({a}end_snapshot IS NULL OR {a}end_snapshot > :s)"


@dataclass(frozen=True)
class Pinned:
    """A store's directory with the catalog snapshot its direct reads are pinned at (pin): passed
    where a reader takes the store's directory, every read through it sees that snapshot."""

    path: Path
    snapshot: int

    def __fspath__(self) -> str:
        return str(self.path)


def pin(store) -> "Pinned | Path":
    """The store pinned at its newest snapshot (Pinned), or its directory where the catalog
    cannot tell (then each read sees the newest snapshot at its own time)."""
    s = current_snapshot(store)
    return Path(store) if s is None else Pinned(Path(store), s)


def read_catalog(store, read, snapshot: int | None = None):
    """read(db, s) on the store's SQLite catalog (sqlite3, read-only), in one read transaction (WAL:
    it never blocks a writer), after checking the catalog version is one this reader knows; `s` is
    `snapshot`, else the store's own if it is Pinned, else the newest. None where it cannot tell - not a local store, a PostgreSQL
    catalog, remote data, a catalog it cannot open or read, another catalog version, a snapshot it
    does not have, a table it does not have (`read` raises CannotTell) - and the caller asks
    DuckDB, which reports any real fault itself."""
    if snapshot is None and isinstance(store, Pinned):
        snapshot = store.snapshot
    store = Path(store)
    try:
        loc = Location.from_meta(check_store(store))
    except StoreError:
        return None
    catalog = store / "catalog.sqlite"
    if loc.catalog_dsn or loc.data_path or not catalog.is_file():
        return None
    try:
        db = sqlite3.connect(f"file:{catalog}?mode=ro", uri=True, isolation_level=None, timeout=1.0)
    except sqlite3.Error as exc:
        log.debug("catalog %s not read directly: %s", catalog, exc)
        return None
    try:
        db.execute("BEGIN")  # one snapshot of the catalog for everything read
        version = db.execute("SELECT value FROM ducklake_metadata WHERE key = 'version' AND scope IS NULL").fetchone()
        if version is None or version[0] not in CATALOG_VERSIONS:
            raise CannotTell(f"catalog version {version and version[0]!r}")
        if snapshot is None:
            s = db.execute("SELECT max(snapshot_id) FROM ducklake_snapshot").fetchone()[0]
        elif db.execute("SELECT count(*) FROM ducklake_snapshot WHERE snapshot_id = ?", [int(snapshot)]).fetchone()[0]:
            s = int(snapshot)
        else:
            raise CannotTell(f"no snapshot {snapshot}")
        return read(db, s)
    except (sqlite3.Error, CannotTell) as exc:
        log.debug("catalog %s not read directly: %s", catalog, str(exc) or type(exc).__name__)
        return None
    finally:
        db.close()


@dataclass(frozen=True)
class TableParts:
    """Where a table's rows are at `snapshot`: its data files (path, record count, the paths of
    their delete files, the positions deleted inline in the catalog) in file order, and the
    inlined tables holding visible rows. A data file's deleted rows are the union of its delete
    files' `pos` and its inline deletions (both positions in the file, from 0: checked against
    DuckDB in the tests, for a file whose row ids do not start at 0 too)."""

    snapshot: int
    table_id: int
    files: tuple[tuple[str, int, tuple[str, ...], tuple[int, ...]], ...]
    inlined: tuple[str, ...]

    @property
    def files_only(self) -> bool:
        """Every row is in the data files, none deleted."""
        return not self.inlined and not any(d or k for _, _, d, k in self.files)


def current_snapshot(store) -> int | None:
    """The store's newest snapshot id, from its SQLite catalog; None where read_catalog cannot tell.
    A reader that pins it (passes it to every read, attaches DuckDB at it) sees one committed
    state of the store however many reads it makes while a writer commits."""
    return read_catalog(store, lambda db, s: int(s))


def table_parts(db: sqlite3.Connection, data: Path, table: str, s: int) -> TableParts | None:
    """`table` (schema main) at snapshot `s`; None where this reader does not
    know how to read its rows (a file not Parquet, encrypted, partial or remote; a column renamed,
    or a name given to another column: _names_are_columns). `data` is the
    store's data/ folder (where relative paths start: attach_statement's OVERRIDE_DATA_PATH)."""
    row = db.execute(
        "SELECT t.table_id, s.path, s.path_is_relative, t.path, t.path_is_relative FROM ducklake_table t "
        "JOIN ducklake_schema s ON s.schema_id = t.schema_id "
        f"WHERE s.schema_name = 'main' AND t.table_name = :t AND {visible('t')} AND {visible('s')}",
        {"t": table, "s": s}).fetchone()
    if row is None:
        raise CannotTell(f"no table {table}")
    tid, schema_path, schema_rel, table_path, table_rel = row
    args = {"tid": tid, "s": s}
    if not _names_are_columns(db, tid):
        return None
    inline_deleted: dict[int, list[int]] = {}  # file rows deleted in the catalog, not by a delete file
    deletes = f"ducklake_inlined_delete_{int(tid)}"
    if db.execute("SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = ?", [deletes]).fetchone()[0]:
        for fid, pos in db.execute(f'SELECT file_id, row_id FROM "{deletes}" WHERE begin_snapshot <= :s', args).fetchall():
            inline_deleted.setdefault(int(fid), []).append(int(pos))  # (of a file no longer in the snapshot: unused)
    base = str(data) + os.sep
    base = (base if schema_rel else "") + (schema_path or "")
    base = (base if table_rel else "") + (table_path or "")

    def local(path: str, rel, fmt: str, key, partial) -> str | None:
        full = base + path if rel else path
        return None if fmt != "parquet" or key is not None or partial is not None or "://" in full else full

    by_file: dict[int, list[str]] = {}
    for fid, path, rel, fmt, key, partial in db.execute(
            "SELECT data_file_id, path, path_is_relative, format, encryption_key, partial_max FROM ducklake_delete_file "
            f"WHERE table_id = :tid AND {visible()} ORDER BY delete_file_id", args).fetchall():
        full = local(path, rel, fmt, key, partial)
        if full is None:
            return None
        by_file.setdefault(int(fid), []).append(full)
    files = []
    for fid, path, rel, fmt, key, partial, n in db.execute(
            "SELECT data_file_id, path, path_is_relative, file_format, encryption_key, partial_max, record_count "
            f"FROM ducklake_data_file WHERE table_id = :tid AND {visible()} ORDER BY file_order, data_file_id", args).fetchall():
        full = local(path, rel, fmt, key, partial)
        if full is None:
            return None
        files.append((full, int(n), tuple(by_file.pop(int(fid), ())), tuple(inline_deleted.get(int(fid), ()))))
    if by_file:  # a delete file of a data file that is not visible: not a catalog this reader knows
        raise CannotTell(f"{table}: delete files of data files {sorted(by_file)} that are not in the snapshot")
    inlined = tuple(name for (name,) in db.execute(
        "SELECT table_name FROM ducklake_inlined_data_tables WHERE table_id = :tid ORDER BY schema_version", args).fetchall()
        if db.execute(f'SELECT count(*) FROM "{name}" WHERE {visible()}', args).fetchone()[0])
    return TableParts(s, int(tid), tuple(files), inlined)


def _names_are_columns(db: sqlite3.Connection, tid: int) -> bool:
    """Whether every top-level column of the table has had one name in all its history and every
    name one column: then a file's column of that name is that column, whenever the file was
    written (readers here match columns by name; DuckLake matches them by field id, which a rename
    or a dropped and re-added name tells apart)."""
    names_of: dict[int, set] = {}
    ids_of: dict[str, set] = {}
    for cid, name in db.execute("SELECT column_id, column_name FROM ducklake_column WHERE table_id = :tid "
                                "AND parent_column IS NULL", {"tid": tid}):
        names_of.setdefault(cid, set()).add(name)
        ids_of.setdefault(name, set()).add(cid)
    return all(len(v) == 1 for v in names_of.values()) and all(len(v) == 1 for v in ids_of.values())


def _timestamptz_us(text: str) -> int:
    """A TIMESTAMPTZ as the catalog stores it inline ('2026-12-18 10:51:58.016012+00') -> UTC
    microseconds since 1970; CannotTell for anything else (infinity, another form)."""
    try:
        t = datetime.fromisoformat(text)
    except ValueError:
        raise CannotTell(f"an inlined timestamp {text!r}") from None
    if t.tzinfo is None:
        raise CannotTell(f"an inlined timestamp without a time zone {text!r}")
    d = t - datetime(1970, 1, 1, tzinfo=timezone.utc)
    return (d.days * 86_400 + d.seconds) * 1_000_000 + d.microseconds


# DuckLake column types -> the Python value of the catalog's stored one (None stays None);
# timestamptz as UTC microseconds (int)
CONVERT = {"varchar": str, "json": str, "int8": int, "int16": int, "int32": int, "int64": int,
           "uint8": int, "uint16": int, "uint32": int, "float32": float, "float64": float,
           "timestamptz": _timestamptz_us}


def inlined_rows(db: sqlite3.Connection, parts: TableParts, columns: list[str]) -> tuple[list[tuple], list[str]] | None:
    """The visible inlined rows of the table as tuples of `columns` (CONVERT's values), in row-id
    order, with each column's DuckLake type; None where the rows are in several inlined tables
    (schema versions: DuckDB maps their columns) or one lacks a column."""
    args = {"tid": parts.table_id, "s": parts.snapshot}
    types = dict(db.execute(f"SELECT column_name, column_type FROM ducklake_column WHERE table_id = :tid "
                            f"AND parent_column IS NULL AND {visible()}", args).fetchall())
    if any(types.get(c) not in CONVERT for c in columns):
        raise CannotTell(f"a column of {columns} is missing or of a type not read here ({types})")
    kinds = [types[c] for c in columns]
    if not parts.inlined:
        return [], kinds
    if len(parts.inlined) > 1:
        return None
    name = parts.inlined[0]
    present = {r[1] for r in db.execute(f'PRAGMA table_info("{name}")')}
    if any(c not in present for c in columns):
        return None
    cols = ", ".join(f'"{c}"' for c in columns)
    rows = db.execute(f'SELECT {cols} FROM "{name}" WHERE {visible()} ORDER BY row_id', args).fetchall()
    cast = [CONVERT[k] for k in kinds]
    return [tuple(None if v is None else f(v) for f, v in zip(cast, row)) for row in rows], kinds  # a few rows

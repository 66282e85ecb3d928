"""Stores move: after `mv` or `cp -a`, every writer (ingest, extract, compact) writes into the
folder of the store it opened, and each copy reads only its own files."""

from __future__ import annotations

import shutil
import sqlite3
import subprocess

import duckdb
from test_store_safety import START, write_mot

from iu_tracks.commands._util import parse_time_ns
from iu_tracks.commands.compact import compact
from iu_tracks.events.runner import run_extract
from iu_tracks.ingest.pipeline import ingest_file
from iu_tracks.ingest.readers import ReadOptions
from iu_tracks.store import attach_statement, connect, transact
from iu_tracks.store.core import RELATIVE_DATA_PATH

OPTS = ReadOptions(fps=10.0, start_ns=parse_time_ns(START))


def _files(folder):
    """Every file under `folder` with its size and modification time."""
    return {p.relative_to(folder): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*") if p.is_file()}


def _referenced(store):
    """The absolute paths of every data and delete file the store's newest snapshot uses."""
    con = connect(store)
    out = set()
    for (t,) in con.execute("SHOW TABLES").fetchall():
        for d, x in con.execute(f"SELECT data_file, delete_file FROM ducklake_list_files('lake', '{t}')").fetchall():
            out |= {f for f in (d, x) if f}
    con.close()
    return out


def _counts(store):
    con = connect(store)
    out = {t: con.execute(f'SELECT count(*) FROM "{t}"').fetchone()[0]
           for t in ("observations", "tracks", "events", "runs", "ingests")}
    # every row read from the files, not only the catalog's counts
    out["obs_sum"] = con.execute("SELECT round(sum(x_m), 3) FROM observations").fetchone()[0]
    con.close()
    plain = duckdb.connect()  # a plain DuckDB client with the store's own ATTACH
    for ext in ("ducklake", "sqlite"):
        plain.execute(f"LOAD {ext}")
    plain.execute(attach_statement(store))
    assert plain.execute("SELECT count(*), round(sum(x_m), 3) FROM lake.observations").fetchone() == (
        out["observations"], out["obs_sum"])
    plain.close()
    return out


def _write_all(store, path):
    """An ingest, an extract and a compact that rewrites files."""
    ingest_file(store, path, "cam", "mot", OPTS, link=False)
    run_extract(store)
    compact(store, keep_days=0.0, grace_hours=0.0)


def test_a_moved_and_a_copied_store_write_only_into_their_own_folders(store, tmp_path):
    inputs = [tmp_path / f"f{i}.txt" for i in range(4)]
    for i, p in enumerate(inputs):
        write_mot(p, 6, 120, first_id=100 * (i + 1), seed=i)
    _write_all(store, inputs[0])
    moved = tmp_path / "moved"
    shutil.move(store, moved)
    _write_all(moved, inputs[1])
    assert not store.exists(), "a writer of the moved store recreated the old folder"
    assert all(f.startswith(str(moved) + "/") for f in _referenced(moved))
    with sqlite3.connect(moved / "catalog.sqlite") as db:
        assert db.execute("SELECT value FROM ducklake_metadata WHERE key = 'data_path'").fetchone()[0] == RELATIVE_DATA_PATH

    copy = tmp_path / "copy"
    subprocess.run(["cp", "-a", str(moved), str(copy)], check=True)
    original = _files(moved / "data")
    before = _counts(moved)
    _write_all(copy, inputs[2])
    assert _files(moved / "data") == original, "a writer of the copy touched the original's files"
    assert _counts(moved) == before
    after_copy = _counts(copy)
    assert after_copy["observations"] == before["observations"] + 6 * 120
    assert all(f.startswith(str(copy) + "/") for f in _referenced(copy))

    # the original's next writer deletes nothing of the copy's, and each reads its own rows
    copy_files = _files(copy / "data")
    ingest_file(moved, inputs[3], "cam", "mot", OPTS, link=False)
    assert _files(copy / "data") == copy_files
    assert _counts(copy) == after_copy
    assert _counts(moved)["observations"] == after_copy["observations"]
    assert all(f.startswith(str(moved) + "/") for f in _referenced(moved))


def test_a_store_made_with_an_absolute_data_path_is_rewritten_by_its_next_writer(store, tmp_path):
    """Stores made by earlier versions recorded the absolute path they were made at."""
    with sqlite3.connect(store / "catalog.sqlite") as db:
        db.execute("UPDATE ducklake_metadata SET value = ? WHERE key = 'data_path'", [str(store / "data") + "/"])
    p = tmp_path / "f.txt"
    write_mot(p, 3, 50, first_id=1)
    moved = tmp_path / "moved"
    shutil.move(store, moved)
    ingest_file(moved, p, "cam", "mot", OPTS, link=False)
    assert not store.exists()
    assert _counts(moved)["observations"] == 150
    with sqlite3.connect(moved / "catalog.sqlite") as db:
        assert db.execute("SELECT value FROM ducklake_metadata WHERE key = 'data_path'").fetchone()[0] == RELATIVE_DATA_PATH
    transact(moved, lambda con: None)  # an empty write changes nothing
    assert _counts(moved)["observations"] == 150


def test_a_scheduled_extract_with_nothing_new_changes_no_events(store, tmp_path):
    """docs/scheduling.md: with no new input an extract writes only its runs row (a compaction
    between is no new input); the next ingest's extract redoes the provisional end as before."""
    inputs = [tmp_path / f"f{i}.txt" for i in range(2)]
    for i, p in enumerate(inputs):
        write_mot(p, 6, 400, first_id=100 * (i + 1), seed=i)
    ingest_file(store, inputs[0], "cam", "mot", OPTS, link=False)
    first = run_extract(store)
    q = "SELECT event_id, run_id FROM events ORDER BY 1"

    def events():
        con = connect(store)
        try:
            return con.execute(q).fetchall(), con.execute("SELECT count(*) FROM runs").fetchone()[0]
        finally:
            con.close()

    ev0, runs0 = events()
    assert first["n_events"] == len(ev0) > 0
    compact(store, keep_days=7.0, grace_hours=1.0)
    again = run_extract(store)
    assert again["deleted"] == 0 and again["n_events"] == 0 and again["sensors"] == {}
    assert events() == (ev0, runs0 + 1)  # the same events, made by the first run; one runs row more
    # new input: the provisional end is redone, and the events are those of one run over both files
    ingest_file(store, inputs[1], "cam", "mot", OPTS, link=False)
    assert run_extract(store)["deleted"] > 0
    whole = tmp_path / "whole"
    shutil.copytree(store, whole)
    run_extract(whole, since_ns=-2**62, until_ns=2**62)
    con = connect(whole)
    assert sorted(r[0] for r in events()[0]) == [r[0] for r in con.execute(q).fetchall()]
    con.close()

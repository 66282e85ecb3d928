"""Faults of the machine, not of the input: a full disk (a small tmpfs), an output path that
cannot be written, a missing file. Each is a clear error and exit status 1 (2 for a usage
error), never a traceback, and the store stays as it was; a bug still shows its traceback."""

from __future__ import annotations

import errno
import os
import sqlite3
import subprocess
import uuid

import duckdb
import pytest
from helpers import IDENTITY_H, run_main

from iu_tracks.errors import EnvironmentFault, environment_fault
from iu_tracks.store import connect

START = "2026-06-01T14:00:00Z"


def mot(n_frames: int, n_tracks: int) -> str:
    return "".join(f"{f},{i},{100 + f * 0.5 + i},{200 + i * 3},30,60,1,-1,-1,-1\n"
                   for f in range(1, n_frames + 1) for i in range(1, n_tracks + 1))


def content(store) -> tuple:
    con = connect(store)
    try:
        return tuple(con.execute(f"SELECT count(*) FROM {t}").fetchone()[0]
                     for t in ("observations", "tracks", "ingests", "events", "runs"))
    finally:
        con.close()


@pytest.fixture
def small_disk(tmp_path):
    """A 3 MB tmpfs (root only); skipped where it cannot be mounted."""
    d = tmp_path / f"tmpfs-{uuid.uuid4().hex[:6]}"
    d.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3M", "tmpfs", str(d)], capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {p.stderr.strip() or p.returncode}")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], check=False)


def fill(disk, leave_bytes: int):
    """Fill `disk` up to `leave_bytes` free; returns the filler file."""
    filler = disk / "filler"
    st = os.statvfs(disk)
    free = st.f_bavail * st.f_frsize
    with open(filler, "wb") as f:
        f.write(b"\0" * max(free - leave_bytes, 0))
    return filler


def make_store(capsys, path):
    run_main(capsys, "init", path, "--origin", "49.8728,8.6512,150", check=0)
    h = path.parent / "H.txt"
    h.write_text(IDENTITY_H)
    run_main(capsys, "sensor", "add", path, "cam", "--homography", h, check=0)
    return path


def test_disk_full_during_ingest_is_an_error_and_the_store_stays(small_disk, tmp_path, capsys):
    store = make_store(capsys, small_disk / "store")
    f = tmp_path / "big.txt"
    f.write_text(mot(3000, 20))  # 60,000 rows: several MB of Parquet
    before = content(store)
    p = run_main(capsys, "ingest", store, f, "--sensor", "cam", "--format", "mot", "--fps", "10", "--start", START)
    assert p.returncode == 1, p.stderr
    assert "the disk is full" in p.stderr and "nothing was changed" in p.stderr and "Traceback" not in p.stderr
    assert content(store) == before
    # room again: the same command lands the file (it was not marked as ingested)
    small = tmp_path / "small.txt"
    small.write_text(mot(200, 5))
    run_main(capsys, "ingest", store, small, "--sensor", "cam", "--format", "mot", "--fps", "10", "--start", START, check=0)
    assert content(store)[0] == 1000


def test_disk_full_during_extract_is_an_error_and_the_store_stays(small_disk, tmp_path, capsys):
    store = make_store(capsys, small_disk / "store")
    f = tmp_path / "m.txt"
    f.write_text(mot(100, 50))
    run_main(capsys, "ingest", store, f, "--sensor", "cam", "--format", "mot", "--fps", "10", "--start", START, check=0)
    before = content(store)
    # no room for the lock file; for the catalog's commit; for the event files
    seen = []
    for leave in (0, 8 << 10, 16 << 10, 32 << 10, 64 << 10):
        filler = fill(small_disk, leave)
        p = run_main(capsys, "extract", store)
        # where the space runs out decides the words (the disk is full, SQLite's "database or
        # disk is full" or "disk I/O error"); never a traceback
        assert p.returncode == 1 and "disk" in p.stderr and "Traceback" not in p.stderr, p.stderr
        seen.append(p.stderr)
        filler.unlink()
    print("\n".join(seen))
    assert content(store) == before
    run_main(capsys, "extract", store, check=0)
    assert content(store)[3] > 0


def test_unwritable_outputs_are_errors(tmp_path, capsys, small_disk):
    store = make_store(capsys, tmp_path / "store")
    f = tmp_path / "m.txt"
    f.write_text(mot(20, 2))
    run_main(capsys, "ingest", store, f, "--sensor", "cam", "--format", "mot", "--fps", "10", "--start", START, check=0)
    # (not -o /dev/full: the output is written beside its path and renamed onto it)
    fill(small_disk, 0)
    p = run_main(capsys, "query", store, "first_last_sighting", "-o", small_disk / "out.csv")
    assert p.returncode == 1 and "the disk is full" in p.stderr and "Traceback" not in p.stderr, p.stderr
    p = run_main(capsys, "chips", store, "cam:1", "-o", small_disk / "chips")
    assert p.returncode == 1 and "the disk is full" in p.stderr and "Traceback" not in p.stderr, p.stderr
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    p = run_main(capsys, "chips", store, "cam:1", "-o", blocker / "sub")
    assert p.returncode == 1 and "Not a directory" in p.stderr and str(blocker) in p.stderr, p.stderr
    p = run_main(capsys, "ingest", store, tmp_path / "missing.txt", "--sensor", "cam", "--format", "mot",
                 "--fps", "10", "--start", START)
    assert p.returncode == 2 and "does not exist" in p.stderr
    p = run_main(capsys, "status", tmp_path / "nowhere")
    assert p.returncode == 1 and "Traceback" not in p.stderr
    # the store's data folder gone and a file in its place: the data files cannot be written
    import shutil

    shutil.rmtree(store / "data")
    (store / "data").write_text("not a folder")
    f.write_text(mot(30, 2))
    p = run_main(capsys, "ingest", store, f, "--sensor", "cam", "--format", "mot", "--fps", "10", "--start", START)
    assert p.returncode == 1 and "Not a directory" in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_which_exceptions_are_faults_of_the_machine():
    full = environment_fault(OSError(errno.ENOSPC, "No space left on device", "/x/y.parquet"))
    assert isinstance(full, EnvironmentFault) and str(full) == "the disk is full (No space left on device: /x/y.parquet)"
    assert "Permission denied: /etc/z" in str(environment_fault(PermissionError(errno.EACCES, "Permission denied", "/etc/z")))
    assert "the disk is full" in str(environment_fault(duckdb.IOException("IO Error: No space left on device")))
    assert environment_fault(duckdb.IOException("IO Error: Cannot open file")) is not None
    assert str(environment_fault(MemoryError())) == "not enough memory"
    assert "disk I/O error" in str(environment_fault(sqlite3.OperationalError("disk I/O error")))
    assert "the disk is full" in str(environment_fault(sqlite3.OperationalError("database or disk is full")))
    assert environment_fault(sqlite3.OperationalError("no such table: x")) is None  # a bug
    # bugs are not faults of the machine: they keep their tracebacks
    for bug in (ValueError("x"), KeyError("k"), duckdb.BinderException("b"), duckdb.ParserException("p"),
                duckdb.InternalException("i")):
        assert environment_fault(bug) is None


def test_a_bug_keeps_its_traceback(tmp_path, capsys, monkeypatch):
    from iu_tracks.commands import status

    def broken(args):
        raise KeyError("a bug")

    monkeypatch.setattr(status, "run", broken)
    with pytest.raises(KeyError):
        run_main(capsys, "status", tmp_path)


def test_a_reader_that_goes_away_is_no_traceback(tmp_path, capsys):
    """`iu-tracks sql ... | head -1`: the pipe closes under the command, which stops quietly."""
    import sys

    store = make_store(capsys, tmp_path / "store")
    proc = subprocess.Popen([sys.executable, "-m", "iu_tracks", "sql", str(store), "SELECT * FROM range(2000000)",
                             "--format", "csv"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            cwd=os.path.dirname(os.path.dirname(__file__)))
    proc.stdout.readline()
    proc.stdout.close()  # as `head -1` does
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 1
    assert err == "", err  # not even "error: Broken pipe"


def test_a_store_on_a_read_only_file_system(small_disk, tmp_path, capsys):
    """No permission to write (root passes file modes, not a read-only mount): each writer is
    a clear error, exit 1, and the store is untouched."""
    store = make_store(capsys, small_disk / "store")
    f = tmp_path / "m.txt"
    f.write_text(mot(20, 2))
    p = subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot remount the tmpfs read-only: {p.stderr.strip()}")
    try:
        for argv in (["ingest", store, f, "--sensor", "cam", "--format", "mot", "--fps", "10", "--start", START],
                     ["forget", store, "--ingest", "ingest-x"], ["extract", store]):
            r = run_main(capsys, *argv)
            assert r.returncode == 1 and "read-only file system" in r.stderr.lower() and "Traceback" not in r.stderr, r.stderr
    finally:
        subprocess.run(["mount", "-o", "remount,rw", str(small_disk)], check=False)
    assert content(store)[:3] == (0, 0, 0)


def test_every_command_runs_without_HOME(tmp_path):
    """A service's environment may have no HOME: DuckDB, which keeps its installed extensions
    under it, then failed every command ("Can't find the home directory at ''")."""
    import sys

    env = {k: v for k, v in os.environ.items() if k != "HOME"}
    repo = os.path.dirname(os.path.dirname(__file__))
    env["PYTHONPATH"] = repo
    store, f, h = tmp_path / "store", tmp_path / "m.txt", tmp_path / "H.txt"
    f.write_text(mot(20, 2))
    h.write_text(IDENTITY_H)
    for argv in (["init", store, "--origin", "49.8728,8.6512,150"], ["sensor", "add", store, "cam", "--homography", h],
                 ["ingest", store, f, "--sensor", "cam", "--format", "mot", "--fps", "10", "--start", START],
                 ["sql", store, "SELECT count(*) AS n FROM observations", "--format", "csv"]):
        p = subprocess.run([sys.executable, "-m", "iu_tracks", *map(str, argv)], capture_output=True, text=True,
                           env=env, cwd=repo, timeout=300)
        assert p.returncode == 0 and "home directory" not in p.stderr, (argv, p.stderr)
    assert p.stdout.split() == ['"n"', "40"]

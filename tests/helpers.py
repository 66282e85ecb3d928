"""Helpers for tests: run the real command line in a process; paths of the shared data."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# The corpus beside the project root, read in place; IU_TRACKS_SHARED_DATA points elsewhere (or at
# nothing, to check that every test reading it skips when it is absent).
SHARED_DATA = Path(os.environ.get("IU_TRACKS_SHARED_DATA") or REPO.parent / "shared" / "data")
IDENTITY_H = "1 0 0\n0 1 0\n0 0 1\n"


def need_shared(*parts: str) -> Path:
    """The shared data path `SHARED_DATA/parts...`; skips the calling test with a reason when absent."""
    import pytest

    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"the shared data {path} is not beside the repo")
    return path


def run_cli(*args, check=None, env=None, timeout=600) -> subprocess.CompletedProcess:
    """Run `python -m iu_tracks ARGS` in a real process; `check` is the expected exit status."""
    proc = subprocess.run([sys.executable, "-m", "iu_tracks", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, **(env or {})}, cwd=REPO)
    if check is not None and proc.returncode != check:
        raise AssertionError(f"exit {proc.returncode} (expected {check}) for {args}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}")
    return proc


class Ran:
    """What `run_main` saw: the exit status and the captured output."""

    def __init__(self, returncode: int, stdout: str, stderr: str):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def run_main(capsys, *args, check=None) -> Ran:
    """The command line in this process (`iu_tracks.cli.main`, output through pytest's capsys):
    a process each costs seconds of imports on a busy machine. `check`: the expected exit status."""
    from iu_tracks.cli import main

    capsys.readouterr()
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    if check is not None and rc != check:
        raise AssertionError(f"exit {rc} (expected {check}) for {args}\nstdout:\n{out.out}\nstderr:\n{out.err}")
    return Ran(rc, out.out, out.err)

"""The wheel carries the user-editable folders, and an installed iu-tracks finds them."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile

import duckdb
from helpers import REPO

import iu_tracks
from iu_tracks.store import extensions


def test_wheel_ships_the_folders_and_installed_code_finds_them(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w",
                    str(tmp_path), str(REPO)], check=True, capture_output=True)
    wheel = next(tmp_path.glob("iu_tracks-*.whl"))
    assert wheel.name.startswith(f"iu_tracks-{iu_tracks.__version__}-")
    names = zipfile.ZipFile(wheel).namelist()
    for folder, pattern in [("events", ".toml"), ("queries", ".sql"), ("replay", ".toml")]:
        shipped = [n for n in names if n.startswith(f"iu_tracks/_shipped/{folder}/") and n.endswith(pattern)]
        in_repo = sorted(p.name for p in (REPO / folder).glob(f"*{pattern}"))
        assert sorted(n.rsplit("/", 1)[1] for n in shipped) == in_repo and in_repo
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
                   check=True, capture_output=True)
    code = "from iu_tracks.resources import folder; print(folder('events'))"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(target)}).stdout.strip()
    assert out == str(target / "iu_tracks" / "_shipped" / "events")
    assert (target / "iu_tracks" / "_shipped" / "events" / "default.toml").is_file()


def test_extensions_come_from_the_pinned_wheels():
    con = duckdb.connect(config={"autoinstall_known_extensions": False, "autoload_known_extensions": False})
    extensions.load(con)
    rows = dict(con.execute("SELECT extension_name, install_path FROM duckdb_extensions() WHERE loaded").fetchall())
    for name, (_, load_name) in extensions.EXTENSIONS.items():
        if name in extensions.REQUIRED:
            assert load_name in rows
    assert duckdb.__version__ == "1.5.5"


def test_a_missing_extension_names_the_package(monkeypatch):
    import pytest

    from iu_tracks.errors import MissingDependencyError

    monkeypatch.setitem(extensions.EXTENSIONS, "nosuch", ("duckdb-extension-nosuch", "nosuch"))
    with pytest.raises(MissingDependencyError, match="pip install 'duckdb-extension-nosuch==1.5.5'"):
        extensions.extension_file("nosuch")

"""Where the user-editable folders (`ingest/`, `events/`, `replay/`, `queries/`) are.

In a source checkout they are the top-level folders beside `iu_tracks/`; in an installed wheel
they ship as `iu_tracks/_shipped/<folder>`.
"""

from __future__ import annotations

from pathlib import Path

FOLDERS = ("ingest", "events", "replay", "queries")


def folder(name: str) -> Path:
    """The directory of the shipped folder `name` (one of FOLDERS)."""
    if name not in FOLDERS:
        raise ValueError(f"unknown folder {name!r}; expected one of {FOLDERS}")
    here = Path(__file__).resolve().parent
    shipped = here / "_shipped" / name
    if shipped.is_dir():
        return shipped
    checkout = here.parent / name
    if checkout.is_dir():
        return checkout
    raise FileNotFoundError(f"the {name}/ folder is missing from this installation ({shipped} or {checkout})")


def default_file(name: str, filename: str) -> Path:
    return folder(name) / filename

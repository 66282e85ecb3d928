"""iu-tracks: an analytics backend for tracks of people and vehicles seen by video and ground sensors."""

__version__ = "0.1.0"


def connect(store, read_only: bool = True, as_of: str | None = None):
    """A DuckDB connection to `store` (a store directory), attached as catalog `lake`, spatial loaded.

    `as_of` is a DuckLake snapshot option: "SNAPSHOT_VERSION 3" or "SNAPSHOT_TIME '2026-03-02T08:00:00Z'".
    """
    from .store import connect as _connect  # lazy: importing iu_tracks loads no DuckDB

    return _connect(store, read_only=read_only, as_of=as_of)

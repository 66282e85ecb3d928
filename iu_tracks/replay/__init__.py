"""Visual replay of a store's time window in the rerun viewer (docs/replay.md).

    from iu_tracks.replay import write_replay
    summary = write_replay("/data/site1", out="replay.rrd", event_id="...")

Importing this package loads nothing heavy; rerun is imported when a replay is written.
"""

from __future__ import annotations


def write_replay(store, out=None, start_ns=None, end_ns=None, sensors=None, tracks=None, event_id=None,
                 spawn=False, web=False, port=None, layout=None, progress=None) -> dict:
    from .writer import write_replay as _write

    return _write(store, out=out, start_ns=start_ns, end_ns=end_ns, sensors=sensors, tracks=tracks,
                  event_id=event_id, spawn=spawn, web=web, port=port, layout=layout, progress=progress)


write_replay.__doc__ = """Replay the store's window to an .rrd file (`out`), a spawned viewer or a web viewer;
returns a summary dict. See iu_tracks.replay.writer.write_replay for the arguments."""


def stop_serving() -> None:
    """Shut down the web viewers that write_replay(web=True) left serving."""
    from .writer import stop_serving as _stop

    _stop()


__all__ = ["stop_serving", "write_replay"]

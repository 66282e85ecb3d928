"""The entity tree of a replay recording (docs/replay.md has the table).

Movers are batched: one entity per sensor and class, with one instance per track present at
each instant, so a day of tracks is tens of entities, not one per track. The exceptions are
bounded: the few selected tracks (highlights), and chip slots (rerun cannot instance images, so
a camera has at most `chip_slots` of them, shared by tracks that never overlap in time). Names that come from
the data (sensors, classes, track ids, event types) are escaped into single path parts.
"""

from __future__ import annotations

import rerun as rr

MAP = "/map"
GROUND = "/ground"
LVCS = "/ground/lvcs"  # carries the y-flip: LVCS y is north (up), a 2D view's y is down
CAMERAS = "/cameras"
TIMELINE = "/timeline"
TIMELINE_SELECTION = "/timeline/selection"  # the selected event's bar and its actors' (the timeline's top)
EVENTS = "/events"
SELECTION = "/selection"
INFO = "/info"


def part(name: str) -> str:
    return rr.escape_entity_path_part(str(name))


def map_positions(sensor: str, cls: str) -> str:
    return f"{MAP}/tracks/{part(sensor)}/{part(cls)}/positions"


def map_trails(sensor: str, cls: str) -> str:
    return f"{MAP}/tracks/{part(sensor)}/{part(cls)}/trails"


def ground_positions(sensor: str, cls: str) -> str:
    return f"{LVCS}/tracks/{part(sensor)}/{part(cls)}/positions"


def ground_trails(sensor: str, cls: str) -> str:
    return f"{LVCS}/tracks/{part(sensor)}/{part(cls)}/trails"


def camera(sensor: str) -> str:
    return f"{CAMERAS}/{part(sensor)}"


def camera_background(sensor: str) -> str:
    return f"{camera(sensor)}/background"


def camera_boxes(sensor: str, cls: str) -> str:
    return f"{camera(sensor)}/boxes/{part(cls)}"


def camera_chip_slot(sensor: str, slot: int) -> str:
    return f"{camera(sensor)}/chips/{slot:03d}"


def camera_selection(sensor: str, track_id: str) -> str:
    return f"{camera(sensor)}/selection/{part(track_id)}"


def map_objects() -> str:
    return f"{MAP}/objects"


def ground_objects() -> str:
    return f"{LVCS}/objects"


def map_footprint(sensor: str) -> str:
    return f"{MAP}/sensors/{part(sensor)}/footprint"


def ground_footprint(sensor: str) -> str:
    return f"{LVCS}/sensors/{part(sensor)}/footprint"


def ground_sensor_trajectory(sensor: str) -> str:
    return f"{LVCS}/sensors/{part(sensor)}/trajectory"


def ground_sensor_position(sensor: str) -> str:
    return f"{LVCS}/sensors/{part(sensor)}/position"


def map_sensor_trajectory(sensor: str) -> str:
    return f"{MAP}/sensors/{part(sensor)}/trajectory"


def track_lane(sensor: str, lane: int) -> str:
    return f"{TIMELINE}/tracks/{part(sensor)}/{lane:03d}"


def event_lane(kind: str, lane: int) -> str:
    return f"{TIMELINE}/events/{part(kind)}/{lane:03d}"


def map_selection(track_id: str) -> str:
    return f"{MAP}/selection/{part(track_id)}"


def ground_selection(track_id: str) -> str:
    return f"{LVCS}/selection/{part(track_id)}"


def selection_chip(track_id: str) -> str:
    return f"{SELECTION}/chips/{part(track_id)}"

"""A rule set for a store whose tracks are in an image-only camera's pixels (geo/sensors_image_only.py).

Every rule parameter is declared with its unit (events/rules.py). In a pixel store the tracks'
positions are px and their speeds px/s, so each length, speed and acceleration parameter (names
ending `_m`, `_mps`, `_mps2`) is multiplied by the camera's nominal scale `px_per_m`; times (`_s`),
angles (`_deg`, `_degps`), counts and flags are unchanged. Overrides are scaled the same way.
The scaled set has its own hash (the rule hash plus the scale), so a change of scale re-derives
the events. What runs, rule by rule, is in docs/events.md ("Uncalibrated cameras").
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging

from ..errors import UsageError

log = logging.getLogger("iu_tracks")
# geo.sensors_image_only.KIND (tests/geo/test_geo_image_only.py: the same), named here: importing
# iu_tracks.geo loads every sensor model (0.1-0.2 s of the start-up of every extract)
KIND = "image_only"


def _scaled(key: str, value, s: float):
    from ..geo.sensors_image_only import scale_power

    p = scale_power(key)
    if p and isinstance(value, (int, float)) and not isinstance(value, bool):
        return value * s ** p
    return value


def rules_in_pixels(rules, model):
    """`rules` (a RuleSet) with its metre parameters in the pixels of `model` (an ImageOnlySensor)."""
    s = model.px_per_m
    sections = tuple((name, model.in_pixels(p)) for name, p in rules.sections)
    overrides = tuple(dataclasses.replace(ov, sections=tuple(
        (name, tuple((k, _scaled(k, v, s)) for k, v in changes)) for name, changes in ov.sections))
        for ov in rules.overrides)
    sha = hashlib.sha256(f"{rules.sha256} in px at {s!r} px/m".encode()).hexdigest()
    return dataclasses.replace(rules, name=f"{rules.name} (in px, {s:g} px/m)", sha256=sha, sections=sections,
                               overrides=overrides)


def for_store(store, rules, executor=None, con=None, sensors=None):
    """The rule set to run on `store`: `rules` itself, or in pixels when its sensor is an
    image-only camera (such a store has that one sensor). `con`: a connection to the store to
    read it on (default: one of its own); `sensors`: the store's (name, kind, model_json) rows
    where the caller read them already (none read here then)."""
    if sensors is None:
        from ..store import connect

        own = con is None
        con = connect(store, spatial=False) if own else con
        try:
            sensors = con.execute("SELECT name, kind, model_json FROM sensors").fetchall()
        finally:
            if own:
                con.close()
    rows = [(name, model) for name, kind, model in sensors if kind == KIND]
    if not rows:
        return rules
    if executor is not None:
        raise UsageError(f"sensor {rows[0][0]!r} is an image-only camera (tracks in pixels): extract it with the "
                         "local executor (--executor dask loads the rule set in metres on its workers)")
    from ..ingest.sensors import model_from_dict  # (only then: it loads the sensor models, pyproj's too)

    model = model_from_dict(json.loads(rows[0][1]))
    log.info("sensor %s is an image-only camera: rule parameters in pixels at %g px/m (docs/events.md)",
             rows[0][0], model.px_per_m)
    return rules_in_pixels(rules, model)

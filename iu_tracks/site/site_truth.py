"""The truth of a generated multi-camera site per site mover, for events on site tracks.

`iu_tracks.sim.truth_camera.camera_events` maps the world events onto one camera's tracks. Here the
"camera" is the whole site: the union of every camera's boxes, a mover's camera tracks joined
into one site track where they overlap in time or one camera's starts at most `max_gap_s` (the
association's hand-off reach) after another camera's ended. A site track is named as
`extract` names it: its cameras' (linked) track ids joined with '|' in order of first
appearance. So a mover seen by two cameras has one ENTER, and a MEET between a person seen only by
cam1 and one seen only by cam2 is in the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..numeric import components
from .worldlines import AssociationParams

# the association's hand-off reach without chips (the demo's sites have none): motion alone
MAX_GAP_S = AssociationParams().max_gap_motion_s


@dataclass(frozen=True)
class _Site:
    name: str = "site"


def _components(tr: pd.DataFrame, gap: int) -> np.ndarray:
    """Site track number of each camera track (rows: mover_id, cam, f0, f1; sorted by mover, f0):
    a mover's tracks join where they overlap in time, or where one camera's track starts at most
    `gap` frames after another camera's ended (a hand-off). A camera's own successive tracks stay
    apart unless another camera's track joins them (its own tracker split them)."""
    n = len(tr)
    t = tr[["mover_id", "cam", "f0", "f1"]].assign(i=np.arange(n))
    p = t.merge(t, on="mover_id", suffixes=("_a", "_b"))  # per mover: a handful of tracks
    p = p[p["i_a"] < p["i_b"]]
    join = (p["f0_b"] <= p["f1_a"]) | ((p["cam_a"] != p["cam_b"]) & (p["f0_b"] - p["f1_a"] <= gap + 1))
    ia, ib = p.loc[join, "i_a"].to_numpy(), p.loc[join, "i_b"].to_numpy()
    return components(ia, ib, n)


def site_observations(observations: dict, fps: float, max_gap_s: float = MAX_GAP_S) -> pd.DataFrame:
    """(mover_id, frame, linked_id) of the union of the cameras' boxes, one row per mover and
    frame; linked_id the site track's name (`_components`)."""
    parts = [o[["mover_id", "frame", "linked_id"]].assign(cam=name) for name, o in observations.items() if len(o)]
    if not parts:
        return pd.DataFrame(columns=["mover_id", "frame", "linked_id"])
    u = pd.concat(parts, ignore_index=True)
    tr = u.groupby(["mover_id", "linked_id", "cam"], sort=False)["frame"].agg(f0="min", f1="max").reset_index()
    tr = tr.sort_values(["mover_id", "f0", "linked_id"], kind="stable").reset_index(drop=True)
    tr["site"] = _components(tr, int(round(max_gap_s * fps)))
    names = tr.groupby("site", sort=False)["linked_id"].agg("|".join)  # in order of first appearance
    u = u.assign(linked_id=u["linked_id"].map(dict(zip(tr["linked_id"], tr["site"].map(names)))).to_numpy())
    u = u.sort_values(["mover_id", "frame", "linked_id"], kind="stable")
    return u.drop_duplicates(["mover_id", "frame"])[["mover_id", "frame", "linked_id"]].reset_index(drop=True)


def site_truth_events(scene, observations: dict, rules=None) -> pd.DataFrame:
    """Truth events per site track (the CSV columns of sim.truth, sensor 'site'): the world events
    as the union of the cameras sees them."""
    from ..sim.truth import EVENT_TYPES, TruthRules, truth_rows, world_events
    from ..sim.truth_camera import camera_events

    rules = rules or TruthRules()
    world = world_events(scene, rules)
    df = camera_events(scene, _Site(), site_observations(observations, scene.fps), world, rules)
    order = {t: i for i, t in enumerate(EVENT_TYPES)}
    df = df.assign(_o=df["type"].map(order)).sort_values(["k_start", "_o", "track_a", "k_end"], kind="stable")
    return truth_rows(scene, df.drop(columns="_o"))

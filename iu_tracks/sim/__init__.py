"""Scene simulator: synthetic sites with known ground truth (docs/sim.md).

`write_site` writes everything the pipeline ingests (homographies, MOT files, site objects) plus
the truth events; `make_scene`, `observe` and `truth_events` are the pieces, for tests.
"""

from iu_tracks.sim.camera import Camera, default_cameras
from iu_tracks.sim.observe import observe, read_mot, write_mot
from iu_tracks.sim.scene import Mover, Scene, make_scene
from iu_tracks.sim.site import SensorFiles, SiteFiles, objects_geojson, write_site
from iu_tracks.sim.truth import EVENT_TYPES, TruthRules, truth_events, world_events

__all__ = [
    "EVENT_TYPES",
    "Camera",
    "Mover",
    "Scene",
    "SensorFiles",
    "SiteFiles",
    "TruthRules",
    "default_cameras",
    "make_scene",
    "objects_geojson",
    "observe",
    "read_mot",
    "truth_events",
    "world_events",
    "write_mot",
    "write_site",
]

"""Fixtures for the georegistration tests: synthetic cameras (the shared data is tests/conftest.py's)."""

from __future__ import annotations

import numpy as np
import pytest

from iu_tracks.geo import FrameCamera

def _look_at(centre: object, target: object) -> np.ndarray:
    """World -> camera rotation of a camera at `centre` looking at `target`, image up ~ world up."""
    c = np.asarray(centre, dtype=float)
    z = np.asarray(target, dtype=float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:  # looking straight down: image right = east
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.vstack([x, y, z])


K_HD = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]])
DIST_HD = np.array([-0.25, 0.08, 0.001, -0.0005, -0.01])


@pytest.fixture
def oblique_camera() -> FrameCamera:
    """A 1280x720 camera 20 m up, 60 m south of the origin, looking at it, with distortion."""
    centre = np.array([5.0, -60.0, 20.0])
    return FrameCamera.from_centre(K_HD, _look_at(centre, [0.0, 0.0, 0.0]), centre, DIST_HD, (1280, 720))


@pytest.fixture(scope="session")
def look_at():  # noqa: ANN201 - returns the helper function
    """The `_look_at(centre, target) -> R` helper, as a fixture so test modules need no imports."""
    return _look_at

"""Moving cameras: pose interpolation, yaw/pitch/roll conventions, and a UAV orbit over movers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from iu_tracks.errors import InputError
from iu_tracks.geo import MovingCameraSensor, PoseSeries, Terrain, geodetic_to_lvcs, lvcs_to_geodetic
from iu_tracks.geo.poses import moving_project

K = np.array([[1100.0, 0.0, 960.0], [0.0, 1100.0, 540.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.12, 0.03, 0.0005, -0.0003, 0.0])
SITE = (47.37, 8.54, 410.0)
S = 1_000_000_000


def _orbit_pose(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and world->camera rotation of a UAV circling 150 m out at 100 m, looking at the site."""
    ang = 2 * np.pi * t_s / 60.0
    centres = np.column_stack([150 * np.cos(ang), 150 * np.sin(ang), np.full_like(ang, 100.0)])
    z = -centres / np.linalg.norm(centres, axis=1, keepdims=True)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return centres, np.stack([x, y, z], axis=1)


def test_interpolation_linear_position_and_slerp() -> None:
    r0 = Rotation.from_euler("z", 0.0, degrees=True)
    r1 = Rotation.from_euler("z", 90.0, degrees=True)
    poses = PoseSeries([0, 10 * S], [[0.0, 0.0, 0.0], [10.0, 20.0, 30.0]], np.stack([r0.as_quat(), r1.as_quat()]))
    c, r, ok = poses.interpolate(np.array([0, 5 * S, 10 * S, -1, 10 * S + 1], dtype=np.int64))
    assert ok.tolist() == [True, True, True, False, False]
    np.testing.assert_allclose(c[1], [5.0, 10.0, 15.0])
    np.testing.assert_allclose(r[1], Rotation.from_euler("z", 45.0, degrees=True).as_matrix(), atol=1e-12)
    assert np.isnan(c[3:]).all() and np.isnan(r[3:]).all()


def test_epoch_nanoseconds_keep_resolution() -> None:
    t0 = 1_700_000_000 * S  # 2023: beyond float64's integer range
    poses = PoseSeries([t0, t0 + 1000], [[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0]], np.tile([0, 0, 0, 1.0], (2, 1)))
    c, _, _ = poses.interpolate(np.array([t0 + 1, t0 + 999], dtype=np.int64))
    np.testing.assert_allclose(c[:, 0], [1.0, 999.0], atol=1e-9)


def test_bad_pose_series_raise() -> None:
    q = np.tile([0, 0, 0, 1.0], (2, 1))
    with pytest.raises(InputError, match="strictly increase"):
        PoseSeries([5, 5], np.zeros((2, 3)), q)
    with pytest.raises(InputError, match="integer nanoseconds"):
        PoseSeries([0.5, 1.5], np.zeros((2, 3)), q)
    with pytest.raises(Exception, match="norm"):
        PoseSeries([0, 1], np.zeros((2, 3)), q * 2)


def test_nadir_ypr_known_answer() -> None:
    # pitch -90 deg: the camera looks straight down with north up and east right in the image
    geo = np.array([[SITE[0], SITE[1], SITE[2] + 100.0]])
    poses = PoseSeries.from_geodetic_ypr([0], geo, [[0.0, -90.0, 0.0]], SITE)
    sensor = MovingCameraSensor(K, None, poses, 0.0)
    t = np.zeros(3, dtype=np.int64)
    g = sensor.image_to_ground([[960.0, 540.0], [960.0 + 110.0, 540.0], [960.0, 540.0 - 110.0]], t)
    np.testing.assert_allclose(g[0], [0.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(g[1], [10.0, 0.0, 0.0], atol=1e-6)  # right = east
    np.testing.assert_allclose(g[2], [0.0, 10.0, 0.0], atol=1e-6)  # up = north
    # heading 90 deg (east): image up points east
    poses_e = PoseSeries.from_geodetic_ypr([0], geo, [[90.0, -90.0, 0.0]], SITE)
    g_e = MovingCameraSensor(K, None, poses_e, 0.0).image_to_ground([[960.0, 430.0]], t[:1])
    np.testing.assert_allclose(g_e[0], [10.0, 0.0, 0.0], atol=1e-6)


def test_ypr_uses_local_vertical_far_from_origin() -> None:
    # 5 km east of the origin a nadir camera looks along the local vertical there, which is tilted
    # by 5 km / R (~0.045 deg) from the origin's: its footprint is directly below it on the ground.
    far = lvcs_to_geodetic(*SITE).apply([[5000.0, 0.0, 0.0]])[0]
    geo = np.array([[far[0], far[1], far[2] + 300.0]])
    poses = PoseSeries.from_geodetic_ypr([0], geo, [[0.0, -90.0, 0.0]], SITE)
    cam = MovingCameraSensor(K, None, poses, 0.0).camera_at(0)
    foot = geodetic_to_lvcs(*SITE).apply(np.array([[far[0], far[1], far[2]]]))
    np.testing.assert_allclose(cam.project(foot), [[960.0, 540.0]], atol=1e-6)


def test_uav_orbit_georegisters_movers_within_10_cm() -> None:
    rng = np.random.default_rng(42)
    # poses at 10 Hz for 60 s (one orbit); observations at 25 fps from an unsynchronised clock
    t_pose = np.arange(0, 60 * S + 1, S // 10, dtype=np.int64)
    centres, rots = _orbit_pose(t_pose / S)
    poses = PoseSeries.from_matrices(t_pose, centres, rots)
    n_movers = 40
    start = rng.uniform(-40, 40, (n_movers, 2))
    vel = rng.uniform(-1.5, 1.5, (n_movers, 2))
    t_obs = (np.arange(0, 59.9, 0.04) * S).astype(np.int64) + 13_000_000
    tt = np.repeat(t_obs, n_movers)
    who = np.tile(np.arange(n_movers), t_obs.size)
    truth = np.column_stack([start[who] + vel[who] * (tt / S)[:, None], np.zeros(tt.size)])
    # pixels through the *exact* pose of each instant (not the interpolated one)
    c_true, r_true = _orbit_pose(tt / S)
    true_poses = PoseSeries.from_matrices(np.arange(tt.size, dtype=np.int64), c_true, r_true)
    uv = moving_project(K, DIST, true_poses, truth, np.arange(tt.size, dtype=np.int64))
    assert np.isfinite(uv).all()
    sensor = MovingCameraSensor(K, DIST, poses, 0.0, (1920, 1080))
    got, ok = sensor.image_to_ground_with_mask(uv, tt)
    assert ok.all()
    err = np.linalg.norm(got - truth, axis=1)
    assert err.max() < 0.1, err.max()
    # and back to pixels through the interpolated poses
    np.testing.assert_allclose(sensor.ground_to_image(got, tt), uv, atol=1e-6)


def test_moving_camera_over_terrain_and_time_checks(look_at) -> None:  # noqa: ANN001
    t_pose = np.array([0, S], dtype=np.int64)
    centres = np.array([[0.0, -100.0, 80.0], [10.0, -100.0, 80.0]])
    rots = np.stack([look_at(c, [c[0], 0.0, 0.0]) for c in centres])
    x = np.linspace(-100, 100, 51)
    xx, yy = np.meshgrid(x, x)
    ter = Terrain(2.0 * np.sin(xx / 13.0) + 0.01 * yy, -100, -100, 4.0, 4.0)
    sensor = MovingCameraSensor(K, DIST, PoseSeries.from_matrices(t_pose, centres, rots), ter)
    uv = np.array([[960.0, 540.0], [500.0, 800.0], [960.0, 540.0]])
    t = np.array([0, S // 2, 2 * S], dtype=np.int64)  # the last is outside the pose span
    got, ok = sensor.image_to_ground_with_mask(uv, t)
    assert ok.tolist() == [True, True, False]
    np.testing.assert_allclose(ter.height_at(got[:2, :2]), got[:2, 2], atol=1e-9)
    with pytest.raises(InputError, match="t_ns"):
        sensor.image_to_ground(uv)
    with pytest.raises(InputError, match="2 times for 3"):
        sensor.image_to_ground(uv, t[:2])

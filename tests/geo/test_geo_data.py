"""Real data, read in place from ../shared/data: UCY students03, ETH EWAP, TUD-Stadtmitte."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from iu_tracks.geo import HomographySensor, fit_homography, homography, read_h_txt, swap_xy


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"{path} is not present")
    return path


def test_ucy_students03_obsmat_px_through_h_old_reproduces_obsmat(shared_data: Path) -> None:
    d = _need(shared_data / "ucy-crowds" / "students03")
    px = np.loadtxt(d / "obsmat_px.txt")
    world = np.loadtxt(d / "obsmat.txt")
    h = homography(read_h_txt(d / "H-old.txt"))
    # pair rows by (frame, id): obsmat.txt has 13 rows fewer (SOURCE.md)
    key_px = px[:, 0].astype(np.int64) * 100_000 + px[:, 1].astype(np.int64)
    key_w = world[:, 0].astype(np.int64) * 100_000 + world[:, 1].astype(np.int64)
    common, i_px, i_w = np.intersect1d(key_px, key_w, return_indices=True)
    assert common.size == 21_846
    got, ok = h.apply_with_mask(px[i_px][:, [2, 4]])
    assert ok.all()
    np.testing.assert_allclose(got, world[i_w][:, [2, 4]], rtol=0, atol=1e-6)  # SOURCE.md: 5e-7


@pytest.mark.parametrize("seq", ["seq_eth", "seq_hotel"])
def test_eth_homography_row_col_order(shared_data: Path, seq: str) -> None:
    d = _need(shared_data / "eth-ewap" / seq)
    hm = read_h_txt(d / "H.txt")
    obs = np.loadtxt(d / "obsmat.txt")
    ground = obs[:, [2, 4]]  # pos_x, pos_y (pos_z is column 3 and always 0)
    # H maps (row, col) pixels: world -> H^-1 gives integer clicks (SOURCE.md)
    rc = homography(hm, source="rowcol", target="ground").inverse().apply(ground)
    np.testing.assert_allclose(rc, np.round(rc), atol=1e-4)
    size = {"seq_eth": (640, 480), "seq_hotel": (720, 576)}[seq]
    assert rc[:, 1].min() >= 0 and rc[:, 1].max() <= size[0] + 0.5  # the second coordinate is the column
    # an (x, y) pixel pipeline: swap to (row, col), then H; reproduces obsmat to its print precision
    xy_to_ground = swap_xy(source="image", target="rowcol").then(homography(hm, source="rowcol", target="ground"))
    got = xy_to_ground.apply(np.round(rc)[:, ::-1])
    np.testing.assert_allclose(got, ground, rtol=0, atol=2e-6)
    assert xy_to_ground.matrix.shape == (3, 3)  # swap fused into one homography


def test_tud_stadtmitte_ground_plane_columns(shared_data: Path) -> None:
    path = _need(shared_data / "motchallenge-tud" / "TUD-Stadtmitte" / "gt.txt")
    gt = np.loadtxt(path, delimiter=",")
    feet = np.column_stack([gt[:, 2] + gt[:, 4] / 2, gt[:, 3] + gt[:, 5]])  # box bottom centre, px
    ground = gt[:, 7:9]
    fit = fit_homography(feet, ground)
    # SOURCE.md: a homography from bottom-centres reaches a 6 cm median and 14 cm p90 residual
    assert np.median(fit.residual_m) < 0.07 and np.percentile(fit.residual_m, 90) < 0.15
    robust = fit_homography(feet, ground, ransac_threshold_m=0.3)
    assert robust.inliers.mean() > 0.95 and np.median(robust.residual_m[robust.inliers]) < 0.07
    # and the fitted model works both ways through the sensor interface
    sensor = HomographySensor(fit.transform)
    back = sensor.ground_to_image(sensor.image_to_ground(feet))
    np.testing.assert_allclose(back, feet, atol=1e-6)

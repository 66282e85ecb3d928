"""The linker's index without scipy's import: the still-candidate grid finds what a k-d tree's
Chebyshev query finds, the components are csgraph's, the assignment is scipy's own function."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from iu_tracks.link_index import _box_pairs, _components, _lsap


@pytest.mark.parametrize("seed", range(40))
def test_box_pairs_match_a_kd_tree(seed):
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    na, nb = rng.integers(1, 200, 2)
    scale = [1.0, 5.0, 50.0, 1e4][seed % 4]
    pa, pb = rng.uniform(-scale, scale, (na, 3)), rng.uniform(-scale, scale, (nb, 3))
    if seed % 3 == 0:  # on a half grid: distances of exactly 1 and 0
        pa, pb = np.round(pa * 2) / 2, np.round(pb * 2) / 2
        pb[: min(na, nb, 5)] = pa[: min(na, nb, 5)]
    if seed % 5 == 0:
        pa[0, 1] = np.nan
    tree = cKDTree(pa[np.isfinite(pa).all(axis=1)])
    ref = tree.sparse_distance_matrix(cKDTree(pb), 1.0, p=np.inf, output_type="ndarray")
    keep = np.flatnonzero(np.isfinite(pa).all(axis=1))
    want = sorted(zip(keep[ref["i"]].tolist(), ref["j"].tolist()))
    i, j = _box_pairs(pa, pb)
    assert sorted(zip(i.tolist(), j.tolist())) == want


@pytest.mark.parametrize("seed", range(20))
def test_components_partition_like_csgraph(seed):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 60))
    k = int(rng.integers(1, 80))
    a, b = rng.integers(0, n, k), rng.integers(0, n, k)
    _, label = connected_components(coo_matrix((np.ones(k), (a, n + b)), shape=(2 * n, 2 * n)), directed=False)
    got = _components(a, b, n)
    pairs = set(zip(label[a].tolist(), got.tolist()))
    assert len(pairs) == len(set(label[a].tolist())) == len(set(got.tolist()))


def test_assignment_is_scipys_without_scipy_optimize():
    code = ("import sys; from iu_tracks.link_index import _lsap; f = _lsap(); "
            "assert 'scipy.optimize' not in sys.modules; import scipy.optimize; "
            "assert f is scipy.optimize.linear_sum_assignment; print(f([[1.0, 2.0], [0.0, 5.0]]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["(array([0,", "1]),", "array([1,", "0]))"]
    assert _lsap()(np.array([[3.0, 1.0], [1.0, 3.0]]))[1].tolist() == [1, 0]


def test_box_pairs_far_apart_points():
    """Coordinates spread over more cells than a 64-bit key holds: wider cells, the same pairs."""
    rng = np.random.default_rng(3)
    pa = np.column_stack([rng.uniform(0, 1e9, 300), rng.uniform(0, 1e9, 300), rng.uniform(0, 10, 300)])
    pb = pa[:100] + rng.uniform(-0.9, 0.9, (100, 3))
    i, j = _box_pairs(pa, pb)
    d = np.abs(pa[:, None, :] - pb[None, :, :]).max(axis=2)
    assert sorted(zip(i.tolist(), j.tolist())) == sorted(zip(*[a.tolist() for a in np.nonzero(d <= 1.0)]))

"""iu_tracks.numeric against scipy, whose package imports it avoids: the Chebyshev pairs are a
k-d tree's, the components csgraph's (labels included), the assignment scipy's own function, the
chi-square quantiles scipy.stats' (tests/test_site_incremental.py: an extract of several
sensors imports none of scipy's packages)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from iu_tracks.numeric import chebyshev_pairs, chi2_quantile, components, linear_sum_assignment


@pytest.mark.parametrize("seed", range(40))
def test_chebyshev_pairs_match_a_kd_tree(seed):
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
    i, j = chebyshev_pairs(pa, pb)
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
    assert components(a, n + b, 2 * n).tolist() == label.tolist()  # the same labels, not only the partition
    _, label = connected_components(coo_matrix((np.ones(k), (a, b)), shape=(n, n)), directed=False)
    assert components(a, b, n).tolist() == label.tolist()


@pytest.mark.parametrize("order", ["random", "sorted", "reversed"])
def test_components_of_a_long_chain(order):
    """A chain of 100,000 nodes is one component in a few rounds of hooking (not one round a link)."""
    n = 100_000
    node = {"random": np.random.default_rng(0).permutation(n), "sorted": np.arange(n),
            "reversed": np.arange(n)[::-1]}[order]
    assert (components(node[:-1], node[1:], n) == 0).all()
    assert components([], [], 3).tolist() == [0, 1, 2]


def test_assignment_is_scipys_without_scipy_optimize():
    code = ("import sys; from iu_tracks.numeric import linear_sum_assignment; f = linear_sum_assignment(); "
            "assert 'scipy.optimize' not in sys.modules; import scipy.optimize; "
            "assert f is scipy.optimize.linear_sum_assignment; print(f([[1.0, 2.0], [0.0, 5.0]]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["(array([0,", "1]),", "array([1,", "0]))"]
    assert linear_sum_assignment()(np.array([[3.0, 1.0], [1.0, 3.0]]))[1].tolist() == [1, 0]


def test_chebyshev_pairs_far_apart_points():
    """Coordinates spread over more cells than a 64-bit key holds: wider cells, the same pairs."""
    rng = np.random.default_rng(3)
    pa = np.column_stack([rng.uniform(0, 1e9, 300), rng.uniform(0, 1e9, 300), rng.uniform(0, 10, 300)])
    pb = pa[:100] + rng.uniform(-0.9, 0.9, (100, 3))
    i, j = chebyshev_pairs(pa, pb)
    d = np.abs(pa[:, None, :] - pb[None, :, :]).max(axis=2)
    assert sorted(zip(i.tolist(), j.tolist())) == sorted(zip(*[a.tolist() for a in np.nonzero(d <= 1.0)]))


@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999, 0.9999, 1 - 1e-6, 1 - 1e-12])
def test_chi2_quantile_is_scipys(p):
    from scipy.stats import chi2

    dof = np.arange(2, 202, 2)
    want = chi2.ppf(p, dof)
    assert np.allclose(chi2_quantile(p, dof), want, rtol=1e-9, atol=0)
    small = dof[:4]  # the association's gates: p_gate 0.999, 2 to 8 degrees of freedom
    assert np.allclose(chi2_quantile(p, small), want[:4], rtol=1e-13, atol=0)
    assert float(chi2_quantile(p, 2)) == pytest.approx(-2 * np.log1p(-p), rel=1e-14)  # 2 dof: the exponential's
    assert chi2_quantile(p, np.zeros(0, int)).shape == (0,)


@pytest.mark.parametrize("p, dof", [(0.1, 2), (1.0, 2), (0.5, 3), (0.5, 0), (0.5, [2, 5]), (float("nan"), 2)])
def test_chi2_quantile_refuses_what_it_cannot_give(p, dof):
    with pytest.raises(ValueError):
        chi2_quantile(p, dof)


"""Numerical kernels shared by the linker, the cross-sensor association and the composites:
pairs within a box, connected components, one-to-one assignment, chi-square quantiles.

Each is numpy alone, or one compiled scipy module loaded by itself, so that a command does not
pay for scipy's package imports at start-up: `scipy.sparse.csgraph` costs about 0.3 s,
`scipy.spatial` 0.5 s, `scipy.optimize` 0.6 s, `scipy.stats` a further 0.5 s (two cores, warm
disk cache). Results are those of scipy's functions (tests/test_numeric.py checks them).
"""

from __future__ import annotations

import functools
import math

import numpy as np


def components(u, v, n: int) -> np.ndarray:
    """Connected-component label of each of the n nodes of the undirected graph of the edges
    (u[i], v[i]), numbered 0, 1, ... in the order of each component's smallest node: the labels of
    `scipy.sparse.csgraph.connected_components(..., directed=False)`. Each node points to a
    smaller or equal one (its parent); each round hooks the root of each edge's one end onto the
    other's smaller root, then jumps every pointer to its root, until every edge has its ends
    under one root, which is then the component's smallest node. Few rounds: 12 for a chain
    of 100,000 nodes in random order (tests/test_numeric.py)."""
    parent = np.arange(n)
    u, v = np.asarray(u, dtype=np.intp), np.asarray(v, dtype=np.intp)
    while u.size:
        pu, pv = parent[u], parent[v]  # roots: every pointer jumped to its root below
        if np.array_equal(pu, pv):
            break
        np.minimum.at(parent, pu, pv)
        np.minimum.at(parent, pv, pu)
        while True:
            up = parent[parent]
            if np.array_equal(up, parent):
                break
            parent = up
    return np.unique(parent, return_inverse=True)[1].reshape(n)  # each component's smallest node -> its rank


def chebyshev_pairs(pa: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (i, j) with max |pa[i] - pb[j]| <= 1 over the 3 coordinates (what a k-d tree's
    Chebyshev query of radius 1 finds: `scipy.spatial.cKDTree.sparse_distance_matrix` with
    p=inf), in no particular order; a row with a NaN is near nothing. Cells a little over 1 wide: a
    pair within 1 lies in neighbouring cells whatever the rounding of the coordinates."""
    fa, fb = np.flatnonzero(np.isfinite(pa).all(axis=1)), np.flatnonzero(np.isfinite(pb).all(axis=1))
    if fa.size < pa.shape[0] or fb.size < pb.shape[0]:  # a NaN is near nothing
        if not fa.size or not fb.size:
            return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
        i, j = chebyshev_pairs(pa[fa], pb[fb])
        return fa[i], fb[j]
    lo = np.minimum(pa.min(axis=0), pb.min(axis=0))
    extent = np.maximum(pa.max(axis=0), pb.max(axis=0)) - lo
    # cells over 1 wide; wider (an exact test follows) where so many would overflow the keys
    cell = 1.0 + 1e-6
    while float(np.prod(np.floor(extent / cell) + 3.0)) >= 2.0 ** 62:
        cell *= 2.0
    ca = np.floor((pa - lo) / cell).astype(np.int64) + 1  # >= 1: the neighbour cell -1 stays >= 0
    cb = np.floor((pb - lo) / cell).astype(np.int64) + 1
    span = np.maximum(ca.max(axis=0), cb.max(axis=0)) + 2
    key_b = (cb[:, 0] * span[1] + cb[:, 1]) * span[2] + cb[:, 2]
    order = np.argsort(key_b, kind="stable")
    sorted_b = key_b[order]
    ii, jj = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            # the three time-neighbouring cells of (x + dx, y + dy) are consecutive keys
            k0 = ((ca[:, 0] + dx) * span[1] + ca[:, 1] + dy) * span[2] + ca[:, 2] - 1
            first = np.searchsorted(sorted_b, k0, side="left")
            count = np.searchsorted(sorted_b, k0 + 2, side="right") - first
            i = np.repeat(np.arange(pa.shape[0]), count)
            within = np.arange(i.size) - np.repeat(np.cumsum(count) - count, count)
            ii.append(i)
            jj.append(order[np.repeat(first, count) + within])
    i, j = np.concatenate(ii), np.concatenate(jj)
    near = (np.abs(pa[i] - pb[j]) <= 1.0).all(axis=1)
    return i[near], j[near]


def linear_sum_assignment():
    """`scipy.optimize.linear_sum_assignment`, without importing `scipy.optimize` where that can be
    avoided: the function is the compiled module `scipy.optimize._lsap` (it needs only numpy),
    loaded alone in about 1 ms. Any other layout of scipy: the ordinary import."""
    import sys

    done = sys.modules.get("scipy.optimize._lsap")
    if done is None and "scipy.optimize" not in sys.modules:
        try:
            import importlib.machinery
            import importlib.util
            import os

            import scipy

            folder = os.path.join(os.path.dirname(scipy.__file__), "optimize")
            for suffix in importlib.machinery.EXTENSION_SUFFIXES:
                path = os.path.join(folder, "_lsap" + suffix)
                if os.path.isfile(path):
                    spec = importlib.util.spec_from_file_location("scipy.optimize._lsap", path)
                    mod = importlib.util.module_from_spec(spec)
                    spec.loader.exec_module(mod)
                    # registered: a later `import scipy.optimize` takes this module, not a second copy
                    done = sys.modules.setdefault("scipy.optimize._lsap", mod)
                    break
        except Exception:  # noqa: BLE001 (any failure: the ordinary import below)
            done = None
    fn = getattr(done, "linear_sum_assignment", None)
    if fn is None:
        from scipy.optimize import linear_sum_assignment as fn
    return fn


def _log_sf(x: float, k: int) -> tuple[float, float]:
    """(log of the gamma(k) survival function at x > 0, log of its last term's share): for a whole
    k, Q(k, x) = e^-x sum_{i<k} x^i / i!, summed in logs."""
    lx = math.log(x)
    terms = [i * lx - math.lgamma(i + 1) for i in range(k)]
    top = max(terms)
    log_s = top + math.log(math.fsum(math.exp(t - top) for t in terms))
    return log_s - x, terms[-1] - log_s


@functools.lru_cache(maxsize=256)
def _chi2_even(p: float, k: int) -> float:
    """chi2_quantile of one p and 2k degrees of freedom (cached: a gate is asked for again and again)."""
    target = math.log1p(-p)
    lo, hi = 0.0, k + 1.0 - target  # hi: the mean plus the exponential's quantile, doubled until beyond
    while _log_sf(hi, k)[0] > target:
        lo, hi = hi, 2.0 * hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _log_sf(mid, k)[0] > target:  # survival above 1 - p: the quantile is beyond mid
            lo = mid
        else:
            hi = mid
    x = 0.5 * (lo + hi)
    for _ in range(3):  # Newton: d log Q / dx = -x^(k-1) / ((k-1)! S)
        log_q, log_share = _log_sf(x, k)
        x += (log_q - target) / math.exp(log_share)
    return 2.0 * x


def chi2_quantile(p: float, dof):
    """The quantile p (0.5 <= p < 1: a gate's) of the chi-square distribution with `dof` degrees
    of freedom, an even whole number >= 2 (scalar or array): twice the gamma(dof / 2) quantile,
    from the gamma's closed-form survival function at whole shapes (accurate in the upper tail,
    hence p >= 0.5); bracketed, bisected, then polished by Newton steps, once per distinct dof.
    Agrees with `scipy.stats.chi2.ppf` to 1e-13 relative up to 8 degrees of freedom, 1e-9 up to 200."""
    d = np.asarray(dof)
    if d.size == 0:
        return np.zeros(d.shape)
    if not (0.5 <= p < 1.0) or (d < 2).any() or (d % 2 != 0).any():
        raise ValueError(f"chi2_quantile: p in [0.5, 1) and even dof >= 2, got p={p!r}, dof={dof!r}")
    if d.ndim == 0:
        return _chi2_even(float(p), int(d) // 2)
    u, inv = np.unique(d, return_inverse=True)
    return np.array([_chi2_even(float(p), int(v) // 2) for v in u])[inv.reshape(d.shape)]

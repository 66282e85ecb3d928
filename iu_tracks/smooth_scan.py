"""The associative (parallel-prefix) scans of iu_tracks.smooth_core's tail: `_scan` and the
filtering, affine and smoothing elements of Sarkka & Garcia-Fernandez ("Temporal
parallelization of Bayesian smoothers", IEEE TAC 2021) it combines."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def _scan(elems: tuple[np.ndarray, ...], op: Callable) -> tuple[np.ndarray, ...]:
    """Inclusive prefix scan of the associative ``op`` along the last axis (odd-even recursion, ~2n ops)."""
    n = elems[0].shape[-1]
    if n == 1:
        return tuple(e.copy() for e in elems)
    pairs = op(tuple(e[..., 0 : n - 1 : 2] for e in elems), tuple(e[..., 1::2] for e in elems))
    s = _scan(pairs, op)  # s[i] = e[0] (+) ... (+) e[2i + 1]
    out = tuple(np.empty_like(e) for e in elems)
    for o, si, e in zip(out, s, elems):
        o[..., 1::2] = si
        o[..., 0] = e[..., 0]
    if n > 2:
        m = (n - 1) // 2
        rest = op(tuple(si[..., :m] for si in s), tuple(e[..., 2::2] for e in elems))
        for o, r in zip(out, rest):
            o[..., 2::2] = r
    return out


def _cov_combine(left, right):
    """(A, C, J)_i (+) (A, C, J)_j, i before j: the covariance part of the filtering elements of
    Sarkka & Garcia-Fernandez (2021, Lemma 8); C of a prefix is the filtered covariance."""
    a11, a12, a21, a22, c11, c12, c22, j11, j12, j22 = left
    A11, A12, A21, A22, C11, C12, C22, J11, J12, J22 = right
    # M = (I + C_i J_j)^-1
    g11 = 1.0 + c11 * J11 + c12 * J12
    g12 = c11 * J12 + c12 * J22
    g21 = c12 * J11 + c22 * J12
    g22 = 1.0 + c12 * J12 + c22 * J22
    idet = 1.0 / (g11 * g22 - g12 * g21)
    m11, m12, m21, m22 = g22 * idet, -g12 * idet, -g21 * idet, g11 * idet
    # T = A_j M; A = T A_i
    t11 = A11 * m11 + A12 * m21
    t12 = A11 * m12 + A12 * m22
    t21 = A21 * m11 + A22 * m21
    t22 = A21 * m12 + A22 * m22
    n11 = t11 * a11 + t12 * a21
    n12 = t11 * a12 + t12 * a22
    n21 = t21 * a11 + t22 * a21
    n22 = t21 * a12 + t22 * a22
    # C = T C_i A_j' + C_j
    x11 = t11 * c11 + t12 * c12
    x12 = t11 * c12 + t12 * c22
    x21 = t21 * c11 + t22 * c12
    x22 = t21 * c12 + t22 * c22
    nc11 = x11 * A11 + x12 * A12 + C11
    nc12 = x11 * A21 + x12 * A22 + C12
    nc22 = x21 * A21 + x22 * A22 + C22
    # Y = A_i' M' = (M A_i)'; J = Y J_j A_i + J_i
    y11 = m11 * a11 + m12 * a21
    y21 = m11 * a12 + m12 * a22
    y12 = m21 * a11 + m22 * a21
    y22 = m21 * a12 + m22 * a22
    z11 = y11 * J11 + y12 * J12
    z12 = y11 * J12 + y12 * J22
    z21 = y21 * J11 + y22 * J12
    z22 = y21 * J12 + y22 * J22
    nj11 = z11 * a11 + z12 * a21 + j11
    nj12 = z11 * a12 + z12 * a22 + j12
    nj22 = z21 * a12 + z22 * a22 + j22
    return (n11, n12, n21, n22, nc11, nc12, nc22, nj11, nj12, nj22)


def _affine_combine(left, right):
    """x -> M_i x + u_i, then x -> M_j x + u_j: (M_j M_i, M_j u_i + u_j); u per axis, (2, n)."""
    a11, a12, a21, a22, up, uv = left
    b11, b12, b21, b22, vp, vv = right
    return (
        b11 * a11 + b12 * a21,
        b11 * a12 + b12 * a22,
        b21 * a11 + b22 * a21,
        b21 * a12 + b22 * a22,
        b11 * up + b12 * uv + vp,
        b21 * up + b22 * uv + vv,
    )


def _smooth_combine_reversed(later, earlier):
    """(E, g, L)_i (+) (E, g, L)_j with i before j = (E_i E_j, E_i g_j + g_i, E_i L_j E_i' + L_i);
    arguments swapped because the scan runs from the end of each track."""
    e11, e12, e21, e22, gp, gv, l11, l12, l22 = earlier
    E11, E12, E21, E22, Gp, Gv, L11, L12, L22 = later
    n11 = e11 * E11 + e12 * E21
    n12 = e11 * E12 + e12 * E22
    n21 = e21 * E11 + e22 * E21
    n22 = e21 * E12 + e22 * E22
    ngp = e11 * Gp + e12 * Gv + gp
    ngv = e21 * Gp + e22 * Gv + gv
    y11 = e11 * L11 + e12 * L12
    y12 = e11 * L12 + e12 * L22
    y21 = e21 * L11 + e22 * L12
    y22 = e21 * L12 + e22 * L22
    nl11 = y11 * e11 + y12 * e12 + l11
    nl12 = y11 * e21 + y12 * e22 + l12
    nl22 = y21 * e21 + y22 * e22 + l22
    return (n11, n12, n21, n22, ngp, ngv, nl11, nl12, nl22)

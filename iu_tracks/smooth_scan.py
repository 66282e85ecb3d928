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


def _mul(a, b):
    """The 2 x 2 product a b of (11, 12, 21, 22) tuples (element-wise over arrays)."""
    a11, a12, a21, a22 = a
    b11, b12, b21, b22 = b
    return (a11 * b11 + a12 * b21, a11 * b12 + a12 * b22, a21 * b11 + a22 * b21, a21 * b12 + a22 * b22)


def _sym(s11, s12, s22):
    """A symmetric 2 x 2 matrix from its three entries, as _mul takes it."""
    return (s11, s12, s12, s22)


def _plus_sym(x, c11, c12, c22):
    """The three entries of a symmetric x + C (x's 11, 12 and 22)."""
    return (x[0] + c11, x[1] + c12, x[3] + c22)


def _transposed(a):
    return (a[0], a[2], a[1], a[3])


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
    t = _mul((A11, A12, A21, A22), (m11, m12, m21, m22))
    a = (a11, a12, a21, a22)
    n11, n12, n21, n22 = _mul(t, a)
    # C = T C_i A_j' + C_j
    x = _mul(t, _sym(c11, c12, c22))
    nc11, nc12, nc22 = _plus_sym(_mul(x, _transposed((A11, A12, A21, A22))), C11, C12, C22)
    # Y = A_i' M' = (M A_i)'; J = Y J_j A_i + J_i
    y = _transposed(_mul((m11, m12, m21, m22), a))
    nj11, nj12, nj22 = _plus_sym(_mul(_mul(y, _sym(J11, J12, J22)), a), j11, j12, j22)
    return (n11, n12, n21, n22, nc11, nc12, nc22, nj11, nj12, nj22)


def _affine_combine(left, right):
    """x -> M_i x + u_i, then x -> M_j x + u_j: (M_j M_i, M_j u_i + u_j); u per axis, (2, n)."""
    a11, a12, a21, a22, up, uv = left
    b11, b12, b21, b22, vp, vv = right
    return (*_mul((b11, b12, b21, b22), (a11, a12, a21, a22)), b11 * up + b12 * uv + vp, b21 * up + b22 * uv + vv)


def _smooth_combine_reversed(later, earlier):
    """(E, g, L)_i (+) (E, g, L)_j with i before j = (E_i E_j, E_i g_j + g_i, E_i L_j E_i' + L_i);
    arguments swapped because the scan runs from the end of each track."""
    e11, e12, e21, e22, gp, gv, l11, l12, l22 = earlier
    E11, E12, E21, E22, Gp, Gv, L11, L12, L22 = later
    e = (e11, e12, e21, e22)
    n11, n12, n21, n22 = _mul(e, (E11, E12, E21, E22))
    ngp = e11 * Gp + e12 * Gv + gp
    ngv = e21 * Gp + e22 * Gv + gv
    nl11, nl12, nl22 = _plus_sym(_mul(_mul(e, _sym(L11, L12, L22)), _transposed(e)), l11, l12, l22)
    return (n11, n12, n21, n22, ngp, ngv, nl11, nl12, nl22)

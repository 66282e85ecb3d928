"""The samples of each track before its second measurement, in closed form from the smoothed
state at the second (iu_tracks.smooth_core's `_Core`); the model is described in iu_tracks.smooth.
"""

from __future__ import annotations

import numpy as np

from iu_tracks.smooth_core import _NS_PER_S, _Core


def _head(core: _Core, t, x, y, f, j, q, r2, outs):
    """Samples from the first measurement up to the second, from the smoothed state at the second.

    With a flat prior the state at such a sample, given the smoothed state at the second
    measurement, is its back-prediction conditioned on the first measurement: closed form.
    Returns the store of them into `outs`, as a callable (their rows are spread over the whole
    outputs: the first touch of those pages, zeroed by the kernel, is left to whichever thread
    runs it).
    """
    xs, ys, vx, vy, pvar, pvcov, vvar = outs
    span = j - f
    total = int(span.sum())
    rows = np.arange(total) + np.repeat(f - (np.cumsum(span) - span), span)
    p0 = np.repeat(core.rank, span)  # position of the track's step 0 in the core arrays
    t1 = (t[rows] - np.repeat(t[f], span)) / _NS_PER_S  # since the first measurement
    t2 = (np.repeat(t[j], span) - t[rows]) / _NS_PER_S  # until the second
    zf = np.stack((x[f], y[f]))[:, np.repeat(np.arange(f.size), span)]
    mp0, mv0 = core.pos[:, p0], core.vel[:, p0]
    a, b, c = core.fa[p0], core.fb[p0], core.fc[p0]
    # back-prediction x_h = F(t2)^-1 (x_j - w): mean and the noise part G = F^-1 Q F^-T
    g11 = q * t2 * t2 * t2 / 3.0
    g12 = -0.5 * q * t2 * t2
    g22 = q * t2
    mp = mp0 - t2 * mv0
    # measurement of the first sample seen from h: z_f = pos - t1 vel + noise (r^2 + q t1^3 / 3)
    s = g11 - 2.0 * t1 * g12 + t1 * t1 * g22 + r2 + q * t1 * t1 * t1 / 3.0
    k1 = (g11 - t1 * g12) / s
    k2 = (g12 - t1 * g22) / s
    innov = zf - (mp - t1 * mv0)
    hp = mp + k1 * innov
    hv = mv0 + k2 * innov
    # covariance: M + J P_j J' with M = G - K K' S and J = (I - K H) F(t2)^-1
    m11 = g11 - k1 * k1 * s
    m12 = g12 - k1 * k2 * s
    m22 = g22 - k2 * k2 * s
    u11 = 1.0 - k1
    u12 = k1 * t1 - u11 * t2
    u21 = -k2
    u22 = 1.0 + k2 * (t1 + t2)
    w11 = u11 * a + u12 * b
    w12 = u11 * b + u12 * c
    w21 = u21 * a + u22 * b
    w22 = u21 * b + u22 * c
    pv = m11 + w11 * u11 + w12 * u12
    pc = m12 + w11 * u21 + w12 * u22
    vv = m22 + w21 * u21 + w22 * u22

    def store() -> None:
        xs[rows], ys[rows] = hp
        vx[rows], vy[rows] = hv
        pvar[rows], pvcov[rows], vvar[rows] = pv, pc, vv
    return store

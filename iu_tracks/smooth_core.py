"""The kernel of iu_tracks.smooth: the filter and RTS smoother over samples in step-major order.

`_Core` holds the samples from each track's second measurement on, step k of every track that
has one as one contiguous slice; `forward_backward` loops over the step index while many tracks
are active and solves the few long tracks' remaining steps with associative (parallel-prefix)
scans (iu_tracks.smooth_scan: the elements of Sarkka & Garcia-Fernandez); the samples from the
first measurement to the second are iu_tracks.smooth_head's. The model and the layout are
described in iu_tracks.smooth.
"""

from __future__ import annotations

import numpy as np

from iu_tracks.smooth_scan import _affine_combine, _cov_combine, _scan, _smooth_combine_reversed

_NS_PER_S = 1e9


def _q_terms(d: np.ndarray, q: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Q(d) = q [[d^3/3, d^2/2], [d^2/2, d]] as (qa, qb, qc)."""
    qc = d * q
    qb = qc * d
    qb *= 0.5
    qa = qb * d
    qa *= 2.0 / 3.0
    return qa, qb, qc


def _predict_cov(a, b, c, d, q):
    """F P F' + Q(d) for P = (a, b, c), as (pa, pb, pc)."""
    qa, qb, qc = _q_terms(d, q)
    pa, pb, pc = np.empty_like(a), np.empty_like(a), np.empty_like(a)
    np.multiply(d, c, out=pc)
    np.add(b, pc, out=pb)  # b + d c
    np.add(b, pb, out=pa)
    pa *= d
    pa += a
    pa += qa
    pb += qb
    np.add(c, qc, out=pc)
    return pa, pb, pc


def _predict_cov_scalar(a: float, b: float, c: float, d: float, q: float) -> tuple[float, float, float]:
    """`_predict_cov` of one covariance: the same operations in the same order."""
    qc = d * q
    qb = qc * d
    qb *= 0.5
    qa = qb * d
    qa *= 2.0 / 3.0
    pb = b + d * c
    pa = (b + pb) * d
    pa += a
    pa += qa
    pb += qb
    return pa, pb, c + qc


def _filtered_state_into(pos, vel, cur, prv, d, k1, k2) -> None:
    """The Kalman update of the columns `cur` of pos and vel in place: pos[:, cur] holds the
    measurement until it is replaced by the filtered position (`prv`: the previous step's
    columns; d the time steps; k1, k2 the gains)."""
    p, v, vp = pos[:, cur], vel[:, cur], vel[:, prv]
    pred = vp * d
    pred += pos[:, prv]
    p -= pred  # innovation
    np.multiply(p, k2, out=v)
    v += vp
    p *= k1
    p += pred


def _smoothed_state_into(pos, vel, cur, nxt, d, e11, e12, e21, e22) -> None:
    """x_s = x_f + E (x_s,next - F x_f) of the columns `cur` of pos and vel in place (`nxt`: the
    next step's columns; d its time steps)."""
    p, v = pos[:, cur], vel[:, cur]
    dp = pos[:, nxt] - p
    dp -= v * d
    dv = vel[:, nxt] - v
    p += e11 * dp + e12 * dv
    dp *= e21
    dv *= e22
    v += dp
    v += dv


def _smoothed_cov_into(a, b, c, sa, sb, sc, e11, e12, e21, e22, l11, l12, l22) -> None:
    """L + E P_s,next E' per track into the arrays a, b, c (the same operations in the same order
    as `_smoothed_cov`'s, so both give the same bits)."""
    h1 = e11 * sa + e12 * sb
    h2 = e11 * sb + e12 * sc
    np.multiply(h1, e11, out=a)
    a += h2 * e12
    a += l11
    np.multiply(h1, e21, out=b)
    b += h2 * e22
    b += l12
    h1 = e21 * sa + e22 * sb
    h2 = e21 * sb + e22 * sc
    np.multiply(h1, e21, out=c)
    c += h2 * e22
    c += l22


def _smoothed_cov(sa, sb, sc, e11, e12, e21, e22, l11, l12, l22) -> tuple[float, float, float]:
    """L + E P_s,next E' of one covariance: `_backward_loop`'s operations in its order."""
    h1 = e11 * sa + e12 * sb
    h2 = e11 * sb + e12 * sc
    a = h1 * e11
    a += h2 * e12
    a += l11
    b = h1 * e21
    b += h2 * e22
    b += l12
    h1 = e21 * sa + e22 * sb
    h2 = e21 * sb + e22 * sc
    c = h1 * e21
    c += h2 * e22
    c += l22
    return a, b, c


class _Core:
    """The samples from each track's second measurement on, in step-major order.

    Position p = off[k] + r holds step k (k = 0 at the second measurement) of the track of rank r
    (tracks ranked by core length, longest first); ``perm[p]`` is its input row. ``pos``/``vel``
    (axis, p) start as the measurements, become the filtered and then the smoothed state, with
    covariance (fa, fb, fc) = (var pos, cov pos-vel, var vel). ``pos``/``vel`` are (2, p) views of
    (p, 2) arrays: a step's columns are one contiguous block, so each per-step numpy operation
    takes the contiguous fast path (no strided 2-D iteration; ~35% less per step). Nothing but
    the filtered state is stored between the passes: the backward pass needs only it and the
    step (``_rts_terms``).
    """

    def __init__(self, t, x, y, f, j, e, q, r2):
        self.q, self.r2 = q, r2
        length = e - j
        order = np.argsort(-length, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        lmax = int(length[order[0]])
        # n_k[k] = number of tracks with a step k
        self.n_k = length.size - np.cumsum(np.bincount(length, minlength=lmax + 1))[:lmax]
        self.off = np.zeros(lmax + 1, dtype=np.intp)
        np.cumsum(self.n_k, out=self.off[1:])
        self.lmax = lmax
        self.length_sorted = length[order]
        self.rank = rank
        total = int(self.off[-1])
        j_sorted = j[order]
        step = np.repeat(np.arange(lmax), self.n_k)
        perm = np.arange(total)
        perm -= self.off[step]
        perm = j_sorted[perm]
        perm += step
        del step
        self.perm = perm

        n0 = int(self.n_k[0])
        f_sorted = f[order]
        gap = np.empty(t.size)  # gap[i] = t[i + 1] - t[i], seconds
        np.subtract(t[1:], t[:-1], out=gap[:-1], casting="unsafe")
        gap /= _NS_PER_S
        perm -= 1
        self.dt = gap[perm]
        perm += 1
        del gap
        tau = (t[j_sorted] - t[f_sorted]) / _NS_PER_S  # step 0 looks back to the first measurement
        self.dt[:n0] = tau
        self.pos = np.empty((total, 2)).T  # (axis, p), each position's two axes side by side
        np.take(x, perm, out=self.pos[0])
        np.take(y, perm, out=self.pos[1])
        missing = np.flatnonzero(np.isnan(self.pos[0]))
        self.w = None  # measurement weight 1/0, only needed when some are missing
        if missing.size:
            self.w = np.ones(total)
            self.w[missing] = 0.0
            self.pos[:, missing] = 0.0  # weight 0: keeps NaN out of the arithmetic
        self.vel = np.empty((total, 2)).T
        self.fa, self.fb, self.fc = (np.empty(total) for _ in range(3))
        # Exact posterior of the first two measurements (flat prior): position z_j, velocity the
        # difference quotient; the first measurement's error is inflated by the process noise over tau.
        z0 = np.stack((x[f_sorted], y[f_sorted]))
        np.subtract(self.pos[:, :n0], z0, out=self.vel[:, :n0])
        self.vel[:, :n0] /= tau
        self.fa[:n0] = r2
        self.fb[:n0] = r2 / tau
        # (no ** on arrays: numpy's SIMD pow can differ in the last bit from element to element)
        self.fc[:n0] = (2.0 * r2 + q * tau * tau * tau / 3.0) / (tau * tau)

    def forward_backward(self, tail_width: int, tail_min_steps: int) -> None:
        last = self.lmax - 1
        k_switch = last
        below = np.flatnonzero(self.n_k[1:] <= tail_width)
        if below.size and last - below[0] >= tail_min_steps:
            k_switch = int(below[0])
        even = self._even_step()
        if even is None:
            self._forward_loop(k_switch)
        else:
            seq = self._forward_even(k_switch, even)
        if k_switch < last:
            self._tail(k_switch)
        if even is None:
            self._backward_loop(k_switch)
        else:
            self._backward_even(k_switch, even, seq)

    def _even_step(self) -> float | None:
        """The one step (s) of every sample, if every step is that one and nothing is missing;
        else None. Then the filtered covariance at step k is the same for every track (it depends
        on the steps and the measurements' presence, not on their values): one scalar recursion,
        and the per-step loops do only the means (and the smoothed covariance, which also depends
        on where a track ends), with the same operations in the same order: the same bits."""
        if self.w is not None or not self.dt.size:
            return None
        d0 = self.dt[0]
        return float(d0) if (self.dt == d0).all() else None

    def _forward_even(self, k_end: int, d: float) -> list[tuple[float, float, float]]:
        """`_forward_loop` for an even step `d`: returns the filtered covariance of steps 0..k_end."""
        q, r2 = self.q, self.r2
        pos, vel = self.pos, self.vel
        off, n_k = self.off.tolist(), self.n_k.tolist()  # Python ints: cheaper to index and slice with
        a, b, c = float(self.fa[0]), float(self.fb[0]), float(self.fc[0])
        seq = [(a, b, c)]
        for k in range(1, k_end + 1):
            pa, pb, pc = _predict_cov_scalar(a, b, c, d, q)
            g = 1.0 / (pa + r2)
            k1 = pa * g
            k2 = pb * g
            c = pc - k2 * pb
            g *= r2
            a = pa * g
            b = pb * g
            seq.append((a, b, c))
            n = n_k[k]
            cur = slice(off[k], off[k] + n)
            prv = slice(off[k - 1], off[k - 1] + n)
            _filtered_state_into(pos, vel, cur, prv, d, k1, k2)
        hi = off[k_end + 1]
        reps = self.n_k[1:k_end + 1]
        for arr, col in zip((self.fa, self.fb, self.fc), zip(*seq[1:])):
            arr[off[1]:hi] = np.repeat(np.array(col), reps)
        return seq

    def _backward_even(self, k_start: int, d: float, seq) -> None:
        """`_backward_loop` for an even step `d`, with the filtered covariances `seq` of
        `_forward_even`: the RTS gains are scalars of the step. When every track has the same
        length and no tail was scanned, the smoothed covariance is one for all tracks too."""
        q = self.q
        pos, vel, fa, fb, fc = self.pos, self.vel, self.fa, self.fb, self.fc
        off, n_k = self.off.tolist(), self.n_k.tolist()
        one = k_start == self.lmax - 1 and self.length_sorted[0] == self.length_sorted[-1]
        sa, sb, sc = seq[k_start] if one else (None, None, None)  # the last step: smoothed = filtered
        smoothed = []
        for k in range(k_start - 1, -1, -1):
            n = n_k[k + 1]
            cur = slice(off[k], off[k] + n)
            nxt = slice(off[k + 1], off[k + 1] + n)
            e11, e12, e21, e22, l11, l12, l22 = _rts_terms(*seq[k], d, q)
            _smoothed_state_into(pos, vel, cur, nxt, d, e11, e12, e21, e22)
            # P_s = L + E P_s,next E'
            if one:
                sa, sb, sc = _smoothed_cov(sa, sb, sc, e11, e12, e21, e22, l11, l12, l22)
                smoothed.append((sa, sb, sc))
                continue
            a, b, c = fa[cur], fb[cur], fc[cur]
            sa, sb, sc = fa[nxt], fb[nxt], fc[nxt]
            _smoothed_cov_into(a, b, c, sa, sb, sc, e11, e12, e21, e22, l11, l12, l22)
        if one and smoothed:
            for arr, col in zip((fa, fb, fc), zip(*smoothed[::-1])):
                arr[:off[k_start]] = np.repeat(np.array(col), self.n_k[:k_start])

    def _forward_loop(self, k_end: int) -> None:
        dt, w, q, r2 = self.dt, self.w, self.q, self.r2
        pos, vel, fa, fb, fc = self.pos, self.vel, self.fa, self.fb, self.fc
        off, n_k = self.off, self.n_k
        for k in range(1, k_end + 1):
            n = n_k[k]
            cur = slice(off[k], off[k] + n)
            prv = slice(off[k - 1], off[k - 1] + n)
            d = dt[cur]
            pa, pb, pc = _predict_cov(fa[prv], fb[prv], fc[prv], d, q)
            # gain; w = 0 (no measurement) leaves the prediction untouched
            g = pa + r2
            if w is None:
                np.divide(1.0, g, out=g)
            else:
                np.divide(w[cur], g, out=g)
            k1 = pa * g
            k2 = pb * g
            fa_, fb_, fc_ = fa[cur], fb[cur], fc[cur]
            np.multiply(k2, pb, out=fc_)
            np.subtract(pc, fc_, out=fc_)
            g *= r2  # 1 - k1 = r^2 / S without the cancellation; 1 where nothing was measured
            if w is not None:
                g += 1.0 - w[cur]  # adds exactly 0 or 1
            np.multiply(pa, g, out=fa_)
            np.multiply(pb, g, out=fb_)
            _filtered_state_into(pos, vel, cur, prv, d, k1, k2)

    def _backward_loop(self, k_start: int) -> None:
        dt, q = self.dt, self.q
        pos, vel, fa, fb, fc = self.pos, self.vel, self.fa, self.fb, self.fc
        off, n_k = self.off, self.n_k
        for k in range(k_start - 1, -1, -1):
            n = n_k[k + 1]
            cur = slice(off[k], off[k] + n)
            nxt = slice(off[k + 1], off[k + 1] + n)
            d = dt[nxt]
            a, b, c = fa[cur], fb[cur], fc[cur]
            e11, e12, e21, e22, l11, l12, l22 = _rts_terms(a, b, c, d, q)
            _smoothed_state_into(pos, vel, cur, nxt, d, e11, e12, e21, e22)
            # P_s = L + E P_s,next E'
            sa, sb, sc = fa[nxt], fb[nxt], fc[nxt]
            _smoothed_cov_into(a, b, c, sa, sb, sc, e11, e12, e21, e22, l11, l12, l22)

    def _tail(self, k0: int) -> None:
        """Steps k0.. of the few tracks longer than k0 + 1, by parallel-prefix scans."""
        q = self.q
        nt = int(self.n_k[k0 + 1])
        seg = self.length_sorted[:nt] - k0  # elements per track, from step k0 (already filtered)
        seg_start = np.cumsum(seg) - seg
        total = int(seg.sum())
        k = k0 + np.arange(total) - np.repeat(seg_start, seg)
        idx = self.off[k] + np.repeat(np.arange(nt), seg)
        head = np.zeros(total, dtype=bool)
        head[seg_start] = True
        tail = np.zeros(total, dtype=bool)
        tail[seg_start + seg - 1] = True
        d = self.dt[idx]
        qa, qb, qc = _q_terms(d, q)
        z = self.pos[:, idx]
        c11, c12, c22 = self._tail_covariances(idx, head, d, qa, qb, qc)
        mp, mv = self._tail_means(idx, head, d, z, c11, c12, c22)
        self._tail_smoothed(idx, tail, d, mp, mv, c11, c12, c22)

    def _tail_covariances(self, idx, head, d, qa, qb, qc):
        """The tail's filtered covariances (c11, c12, c22 per element), by a parallel-prefix scan."""
        r2 = self.r2
        # Filtered covariances: the paper's filtering elements (A, C, J) per step (predict + update);
        # their b and eta parts would give the means too, but lose digits when measurements are
        # precise, so the means follow from the gains by an affine scan below.
        wg = 1.0 / (qa + r2)
        if self.w is not None:
            wg *= self.w[idx]
        k1 = qa * wg
        k2 = qb * wg
        a11 = r2 * wg  # 1 - k1 without the cancellation; 1 where nothing was measured
        if self.w is not None:
            a11 += 1.0 - self.w[idx]
        a12 = a11 * d
        a21 = -k2
        a22 = 1.0 - k2 * d
        c11 = qa * a11
        c12 = qb * a11
        c22 = qc - k2 * qb
        j11 = wg.copy()
        j12 = d * wg
        j22 = d * j12
        # a track's first element is its filtered state at step k0: absorbing (A = 0, J = 0)
        h = idx[head]
        for arr in (a11, a12, a21, a22, j11, j12, j22):
            arr[head] = 0.0
        c11[head], c12[head], c22[head] = self.fa[h], self.fb[h], self.fc[h]
        return _scan((a11, a12, a21, a22, c11, c12, c22, j11, j12, j22), _cov_combine)[4:7]

    def _tail_means(self, idx, head, d, z, c11, c12, c22):
        """The tail's filtered means (positions, velocities; 2 x n each), by an affine scan."""
        q, r2 = self.q, self.r2
        total = idx.size
        h = idx[head]
        # Filtered means: m_k = (I - K H) F m_k-1 + K z_k, an affine recursion, by an affine scan.
        nh = np.flatnonzero(~head)
        pa, pb, _ = _predict_cov(c11[nh - 1], c12[nh - 1], c22[nh - 1], d[nh], q)
        g = 1.0 / (pa + r2)
        if self.w is not None:
            g *= self.w[idx[nh]]
        m11, m12, m21, m22 = (np.zeros(total) for _ in range(4))
        m11[nh] = r2 * g
        if self.w is not None:
            m11[nh] += 1.0 - self.w[idx[nh]]
        m12[nh] = m11[nh] * d[nh]
        g1 = pa * g
        g2 = pb * g
        m21[nh] = -g2
        m22[nh] = 1.0 - g2 * d[nh]
        up = np.empty((2, total))
        uv = np.empty((2, total))
        up[:, nh] = g1 * z[:, nh]
        uv[:, nh] = g2 * z[:, nh]
        up[:, head], uv[:, head] = self.pos[:, h], self.vel[:, h]
        return _scan((m11, m12, m21, m22, up, uv), _affine_combine)[4:6]

    def _tail_smoothed(self, idx, tail, d, mp, mv, c11, c12, c22):
        """The tail's smoothed states and covariances, by a reversed scan, into the arrays."""
        q, total = self.q, idx.size
        # Smoothing elements (E, g, L): E the RTS gain, g = m - E F m, L = cov(x_k | x_k+1, data to k);
        # the last element of a track is (0, m, P).
        nl = np.flatnonzero(~tail)
        nx = nl + 1
        dn = d[nx]
        e11, e12, e21, e22 = (np.zeros(total) for _ in range(4))
        l11, l12, l22 = c11.copy(), c12.copy(), c22.copy()
        (e11[nl], e12[nl], e21[nl], e22[nl], l11[nl], l12[nl], l22[nl]) = _rts_terms(c11[nl], c12[nl], c22[nl], dn, q)
        fm = mp[:, nl] + dn * mv[:, nl]
        gp = mp.copy()
        gv = mv.copy()
        gp[:, nl] -= e11[nl] * fm + e12[nl] * mv[:, nl]
        gv[:, nl] -= e21[nl] * fm + e22[nl] * mv[:, nl]
        rev = tuple(arr[..., ::-1] for arr in (e11, e12, e21, e22, gp, gv, l11, l12, l22))
        out = _scan(rev, _smooth_combine_reversed)
        e11, e12, e21, e22, gp, gv, l11, l12, l22 = (arr[..., ::-1] for arr in out)
        self.pos[:, idx], self.vel[:, idx] = gp, gv
        self.fa[idx], self.fb[idx], self.fc[idx] = l11, l12, l22


def _rts_terms(a, b, c, d, q):
    """RTS gain E and conditional covariance L of step k given step k + 1, for filtered P = (a, b, c)
    at k and the step d to k + 1: L = (P^-1 + F' Q^-1 F)^-1, E = L F' Q^-1.

    The information form sums two positive definite matrices where the usual P - E P_pred E'
    subtracts nearly equal ones (digits are lost when P is large, e.g. right after two
    measurements close in time); so the smoothed covariance L + E P_s E' stays accurate.
    """
    idet = 1.0 / (a * c - b * b)
    iq = 1.0 / (q * d)
    g12 = 6.0 * iq / d  # F' Q^-1 F = [[12 / d^3, 6 / d^2], [6 / d^2, 4 / d]] / q
    g11 = 2.0 * g12 / d
    s11 = c * idet + g11
    s12 = g12 - b * idet
    s22 = a * idet + 4.0 * iq
    ldet = 1.0 / (s11 * s22 - s12 * s12)
    l11 = s22 * ldet
    l12 = -s12 * ldet
    l22 = s11 * ldet
    # F' Q^-1 = [[g11, -g12], [g12, -2 / (q d)]]
    iq *= 2.0
    return (
        l11 * g11 + l12 * g12,
        -(l11 * g12 + l12 * iq),
        l12 * g11 + l22 * g12,
        -(l12 * g12 + l22 * iq),
        l11,
        l12,
        l22,
    )


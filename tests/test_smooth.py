"""Batch smoother: cross-checked against filterpy per track and a batch least-squares solve, plus known answers."""

from __future__ import annotations

from decimal import Decimal, localcontext

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter, rts_smoother
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from iu_tracks.errors import ConfigError, InputError
from iu_tracks.smooth import SmoothParams, _smooth_tracks, smooth_tracks

T0 = 1_750_000_000 * 10**9  # an arbitrary UTC instant, ns
S = 10**9

# (tail_width, tail_min_steps) of the batch smoother: the default hand-over, per-step loop only,
# scans from the second step of every track on.
PATHS = {"default": (64, 64), "loop": (0, 10**9), "hand-over": (2, 3), "scan": (10**9, 1)}


def F4(dt: float) -> np.ndarray:
    return np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1.0]])


def filterpy_track(t_ns, x, y, q, r):
    """filterpy KalmanFilter + rts_smoother for one track from its second measurement on.

    The filter starts from the exact posterior of the first two measurements under a flat prior,
    computed here by generalised least squares; the state is [x, vx, y, vy].
    """
    vi = np.flatnonzero(~np.isnan(x))
    f, j = vi[0], vi[1]
    tau = (t_ns[j] - t_ns[f]) / 1e9
    # z_j = p + e1, z_f = p - tau v + e0 + process noise over tau (variance q tau^3 / 3)
    h = np.array([[1.0, 0.0], [1.0, -tau]])
    w = np.diag([1 / r**2, 1 / (r**2 + q * tau**3 / 3)])
    p2 = np.linalg.inv(h.T @ w @ h)
    x0, p0 = np.zeros(4), np.zeros((4, 4))
    for ax, z in ((0, x), (2, y)):
        x0[ax : ax + 2] = p2 @ h.T @ w @ np.array([z[j], z[f]])
        p0[ax : ax + 2, ax : ax + 2] = p2
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x, kf.P = x0.copy(), p0.copy()
    kf.H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    kf.R = np.eye(2) * r**2
    xs, ps, fs, qs = [x0], [p0], [], []
    for i in range(j + 1, len(t_ns)):
        dt = (t_ns[i] - t_ns[i - 1]) / 1e9
        F, Q = F4(dt), Q_continuous_white_noise(dim=2, dt=dt, spectral_density=q, block_size=2)
        fs.append(F)
        qs.append(Q)
        kf.predict(F=F, Q=Q)
        kf.update(None if np.isnan(x[i]) else np.array([x[i], y[i]]))
        xs.append(kf.x.copy())
        ps.append(kf.P.copy())
    # filterpy's rts_smoother uses Fs[k], Qs[k] to go from step k to k + 1: the last is unused
    fs.append(np.eye(4))
    qs.append(np.zeros((4, 4)))
    ms, pm, _, _ = rts_smoother(np.array(xs), np.array(ps), np.array(fs), np.array(qs))
    return j, ms, pm


def precise_track(t_ns, z, q, r, digits=40):
    """Posterior mean and (var pos, cov pos-vel, var vel) per sample of one axis, from its first
    measurement on, under a flat prior: all measurements and transitions as one block-tridiagonal
    system of normal equations, solved in 40-digit decimal arithmetic (an independent reference
    that is exact for our purposes: it matches a rational-arithmetic solve to the last float bit)."""
    f = int(np.flatnonzero(~np.isnan(z))[0])
    t, z = t_ns[f:], z[f:]
    m = t.size
    with localcontext() as ctx:
        ctx.prec = digits
        q, w = Decimal(float(q)), 1 / Decimal(float(r)) ** 2
        diag = [[[Decimal(0)] * 2 for _ in range(2)] for _ in range(m)]
        rhs = [[Decimal(0), Decimal(0)] for _ in range(m)]
        upper = []  # block (i, i + 1) of the information matrix
        for i in np.flatnonzero(~np.isnan(z)):
            diag[i][0][0] += w
            rhs[i][0] += Decimal(float(z[i])) * w
        for i in range(m - 1):
            d = Decimal(int(t[i + 1] - t[i])) / Decimal(10**9)
            a, b, c = 12 / (q * d**3), -6 / (q * d**2), 4 / (q * d)  # Q(d)^-1 = [[a, b], [b, c]]
            ab = a * d + b
            for (u, v), val in (((0, 0), a), ((0, 1), ab), ((1, 0), ab), ((1, 1), ab * d + b * d + c)):
                diag[i][u][v] += val  # F' Q^-1 F
            for (u, v), val in (((0, 0), a), ((0, 1), b), ((1, 0), b), ((1, 1), c)):
                diag[i + 1][u][v] += val  # Q^-1
            upper.append([[-a, -b], [-ab, -(b * d + c)]])  # -F' Q^-1

        def inv(x):
            det = x[0][0] * x[1][1] - x[0][1] * x[1][0]
            return [[x[1][1] / det, -x[0][1] / det], [-x[1][0] / det, x[0][0] / det]]

        def mul(x, y):
            return [[sum(x[u][k] * y[k][v] for k in range(2)) for v in range(2)] for u in range(2)]

        def tr(x):
            return [[x[0][0], x[1][0]], [x[0][1], x[1][1]]]

        def vec(x, v):
            return [x[0][0] * v[0] + x[0][1] * v[1], x[1][0] * v[0] + x[1][1] * v[1]]

        piv, y = [diag[0]], [rhs[0]]  # block elimination downwards
        for i in range(1, m):
            k = mul(tr(upper[i - 1]), inv(piv[-1]))
            ku = mul(k, upper[i - 1])
            piv.append([[diag[i][u][v] - ku[u][v] for v in range(2)] for u in range(2)])
            ky = vec(k, y[-1])
            y.append([rhs[i][0] - ky[0], rhs[i][1] - ky[1]])
        mean, cov = [None] * m, [None] * m
        mean[-1], cov[-1] = vec(inv(piv[-1]), y[-1]), inv(piv[-1])
        for i in range(m - 2, -1, -1):  # back substitution; diagonal blocks of the inverse
            pi = inv(piv[i])
            g = mul(pi, upper[i])
            us = vec(upper[i], mean[i + 1])
            mean[i] = vec(pi, [y[i][0] - us[0], y[i][1] - us[1]])
            gs = mul(mul(g, cov[i + 1]), tr(g))
            cov[i] = [[pi[u][v] + gs[u][v] for v in range(2)] for u in range(2)]
    return (
        f,
        np.array([[float(a), float(b)] for a, b in mean]),
        np.array([[float(c[0][0]), float(c[0][1]), float(c[1][1])] for c in cov]),
    )


def close(got, ref, tol):
    """|got - ref| <= tol (1 + |ref|) elementwise: relative for large values, absolute near 0."""
    return np.abs(got - ref) <= tol * (1.0 + np.abs(ref))


@st.composite
def track_sets(draw, max_tracks=6, max_len=40, min_len=1):
    """Random tracks: irregular steps (10 ms .. 3 s), random walks in position, some samples missing."""
    seed = draw(st.integers(0, 2**32 - 1))
    n_tracks = draw(st.integers(1, max_tracks))
    missing = draw(st.sampled_from([0.0, 0.1, 0.4]))
    rng = np.random.default_rng(seed)
    lens = rng.integers(min_len, max_len + 1, n_tracks)
    ids = np.sort(rng.choice(10**6, n_tracks, replace=False))
    track = np.repeat(ids, lens)
    t = np.concatenate([T0 + rng.integers(0, 10 * S) + np.cumsum(rng.integers(S // 100, 3 * S, k)) for k in lens])
    x = np.concatenate([rng.uniform(-500, 500) + np.cumsum(rng.normal(0, 5, k)) for k in lens])
    y = np.concatenate([rng.uniform(-500, 500) + np.cumsum(rng.normal(0, 5, k)) for k in lens])
    gone = rng.random(track.size) < missing
    x[gone] = y[gone] = np.nan
    q = float(draw(st.sampled_from([0.01, 0.3, 1.0, 10.0])))
    r = float(draw(st.sampled_from([0.05, 0.5, 2.0])))
    return track, t, x, y, SmoothParams(q_m2ps3=q, r_m=r)


def runs(track):
    starts = np.flatnonzero(np.r_[True, track[1:] != track[:-1]])
    return [slice(a, b) for a, b in zip(starts, np.r_[starts[1:], track.size])]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(track_sets())
@pytest.mark.parametrize("path", sorted(PATHS))
def test_agrees_with_filterpy(path, data):
    """Ours agrees with filterpy to 1e-9 beyond filterpy's own error, measured against the
    40-digit solve: where filterpy is accurate that is plain 1e-9 agreement. (With little process
    noise and two measurements close in time, filterpy's RTS loses up to ~1e-8 in the means and
    ~1e-7 relative in the covariance; ours stays within 1e-10 of the precise answer.)"""
    track, t, x, y, p = data
    out = _smooth_tracks(track, t, x, y, p, *PATHS[path])
    for sl in runs(track):
        if np.count_nonzero(~np.isnan(x[sl])) < 2:
            continue
        j, ms, pm = filterpy_track(t[sl], x[sl], y[sl], p.q_m2ps3, p.r_m)
        for ax, z, pos, vel in ((0, x, out.x_smooth_m, out.vx_mps), (2, y, out.y_smooth_m, out.vy_mps)):
            f, mean, var = precise_track(t[sl], z[sl], p.q_m2ps3, p.r_m)
            mean, var = mean[j - f :], var[j - f :]
            ours = np.column_stack((pos[sl], vel[sl]))[j:]
            theirs = ms[:, ax : ax + 2]
            assert close(ours, mean, 1e-10).all()
            assert (np.abs(ours - theirs) <= 1e-9 * (1 + np.abs(theirs)) + np.abs(theirs - mean)).all()
            ours_var = np.column_stack((out.pos_var_m2[sl], out.pos_vel_cov_m2ps[sl], out.vel_var_m2ps2[sl]))[j:]
            theirs_var = np.column_stack((pm[:, ax, ax], pm[:, ax, ax + 1], pm[:, ax + 1, ax + 1]))
            assert close(ours_var, var, 1e-10).all()
            assert (np.abs(ours_var - theirs_var) <= 1e-9 * (1 + np.abs(theirs_var)) + np.abs(theirs_var - var)).all()
        np.testing.assert_allclose(pm[:, 0, 2:], 0.0, atol=1e-12)  # x and y stay uncorrelated


@settings(max_examples=40, deadline=None)
@given(track_sets(max_tracks=4, max_len=30, min_len=2))
def test_whole_track_agrees_with_precise_solve(data):
    """Every sample from a track's first measurement on, including those before the second
    measurement, which filterpy cannot start from; nothing before the first."""
    track, t, x, y, p = data
    out = smooth_tracks(track, t, x, y, p)
    for sl in runs(track):
        if np.count_nonzero(~np.isnan(x[sl])) < 2:
            continue
        for z, pos, vel in ((x, out.x_smooth_m, out.vx_mps), (y, out.y_smooth_m, out.vy_mps)):
            f, mean, var = precise_track(t[sl], z[sl], p.q_m2ps3, p.r_m)
            assert np.isnan(pos[sl][:f]).all() and np.isnan(vel[sl][:f]).all()
            assert close(np.column_stack((pos[sl], vel[sl]))[f:], mean, 1e-10).all()
            ours_var = np.column_stack((out.pos_var_m2[sl], out.pos_vel_cov_m2ps[sl], out.vel_var_m2ps2[sl]))[f:]
            assert close(ours_var, var, 1e-10).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hard_cases_every_path(seed):
    """The first two measurements 10-20 ms apart, then long steps, little process noise, a long
    track: every path of the smoother (loop, hand-over, scans) against the precise solve."""
    rng = np.random.default_rng(seed)
    n = 200
    steps = np.r_[rng.integers(S // 100, S // 50), rng.integers(S // 2, 3 * S, n - 2)]
    t = T0 + np.r_[0, np.cumsum(steps)]
    x = np.cumsum(rng.normal(0, 5, n))
    x[rng.random(n) < 0.1] = np.nan
    x[:2] = [0.0, 0.1]
    q, r = 0.01, 0.5
    f, mean, var = precise_track(t, x, q, r)
    for path in list(PATHS.values()) + [(1, 20)]:
        out = _smooth_tracks(np.zeros(n, dtype=np.int64), t, x, x, SmoothParams(q_m2ps3=q, r_m=r), *path)
        assert close(np.column_stack((out.x_smooth_m, out.vx_mps)), mean, 1e-10).all(), path
        assert close(np.column_stack((out.pos_var_m2, out.pos_vel_cov_m2ps, out.vel_var_m2ps2)), var, 1e-10).all(), path


@settings(max_examples=30, deadline=None)
@given(track_sets(max_tracks=8, max_len=30))
def test_tracks_do_not_interact(data):
    """Smoothing all tracks at once equals smoothing each alone, whatever the order of the tracks."""
    track, t, x, y, p = data
    together = smooth_tracks(track, t, x, y, p).columns()
    pieces = runs(track)
    order = np.random.default_rng(0).permutation(len(pieces))
    rows = np.concatenate([np.arange(track.size)[pieces[i]] for i in order])
    shuffled = smooth_tracks(track[rows], t[rows], x[rows], y[rows], p).columns()
    for sl in pieces:
        alone = smooth_tracks(track[sl], t[sl], x[sl], y[sl], p).columns()
        for name, values in alone.items():
            np.testing.assert_allclose(together[name][sl], values, rtol=1e-12, atol=1e-12, err_msg=name)
    back = np.empty_like(rows)
    back[rows] = np.arange(rows.size)
    for name, values in together.items():
        np.testing.assert_allclose(shuffled[name][back], values, rtol=1e-12, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("path", sorted(PATHS))
def test_noise_free_constant_velocity_is_exact(path):
    rng = np.random.default_rng(7)
    n = 300
    t = T0 + np.cumsum(rng.integers(S // 50, 2 * S, n))
    ts = (t - t[0]) / 1e9
    vx, vy = 3.25, -1.5
    x, y = 100.0 + vx * ts, -40.0 + vy * ts
    xm, ym = x.copy(), y.copy()
    gone = rng.random(n) < 0.2
    gone[[0, 1, -1]] = [False, False, True]  # missing samples inside and at the end
    xm[gone] = ym[gone] = np.nan
    out = _smooth_tracks(np.zeros(n, dtype=np.int64), t, xm, ym, SmoothParams(q_m2ps3=0.5, r_m=2.0), *PATHS[path])
    np.testing.assert_allclose(out.x_smooth_m, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.y_smooth_m, y, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.vx_mps, vx, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.vy_mps, vy, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.speed_mps, np.hypot(vx, vy), rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("vx", "vy", "heading"),
    [(5.0, 0.0, 90.0), (0.0, 5.0, 0.0), (-5.0, 0.0, 270.0), (0.0, -5.0, 180.0), (3.0, 3.0, 45.0), (-2.0, 2.0, 315.0)],
)
def test_speed_and_heading_known_answers(vx, vy, heading):
    t = T0 + np.arange(20) * (S // 10)
    ts = np.arange(20) / 10
    out = smooth_tracks(np.zeros(20, dtype=np.int64), t, 10 + vx * ts, 20 + vy * ts)
    np.testing.assert_allclose(out.speed_mps, np.hypot(vx, vy), atol=1e-9)
    np.testing.assert_allclose(out.heading_deg, heading, atol=1e-7)
    assert ((out.heading_deg >= 0) & (out.heading_deg < 360)).all()


def test_heading_is_nan_below_the_speed_threshold():
    t = T0 + np.arange(30) * S
    rng = np.random.default_rng(3)
    still = rng.normal(0, 0.01, 30)  # a parked car: jitter only
    slow = 0.2 * np.arange(30.0)  # 0.2 m/s north
    track = np.repeat([0, 1], 30)
    p = SmoothParams(heading_min_speed_mps=0.3)
    out = smooth_tracks(track, np.r_[t, t], np.r_[still, np.zeros(30)], np.r_[still, slow], p)
    assert np.isnan(out.heading_deg).all()
    np.testing.assert_allclose(out.speed_mps[30:], 0.2, atol=1e-9)
    assert (out.speed_mps[:30] < 0.05).all()
    faster = smooth_tracks(track, np.r_[t, t], np.r_[still, np.zeros(30)], np.r_[still, slow], SmoothParams(heading_min_speed_mps=0.1))
    np.testing.assert_allclose(faster.heading_deg[30:], 0.0, atol=1e-7)


def test_single_measurements_and_unmeasured_samples():
    nan = np.nan
    track = np.array([1, 2, 2, 2, 3, 3, 4, 4, 4, 4])
    t = T0 + np.array([0, 0, 1, 2, 0, 1, 0, 1, 2, 3]) * S
    x = np.array([5.0, 7.0, nan, nan, nan, nan, nan, 1.0, 2.0, nan])
    y = np.array([6.0, 8.0, nan, nan, nan, nan, nan, 1.0, 1.0, nan])
    out = smooth_tracks(track, t, x, y, SmoothParams(r_m=0.5))
    # track 1: one sample; track 2: one measurement then predictions without a velocity
    assert (out.x_smooth_m[[0, 1]] == [5.0, 7.0]).all() and (out.y_smooth_m[[0, 1]] == [6.0, 8.0]).all()
    assert (out.pos_var_m2[[0, 1]] == 0.25).all()
    for name in ("vx_mps", "vy_mps", "speed_mps", "heading_deg", "pos_vel_cov_m2ps", "vel_var_m2ps2"):
        assert np.isnan(getattr(out, name)[:4]).all(), name
    assert np.isnan(out.x_smooth_m[2:4]).all()
    # track 3: no measurement at all
    for name, values in out.columns().items():
        assert np.isnan(values[4:6]).all(), name
    # track 4: nothing before the first measurement; two measurements 1 s apart: exact velocity,
    # the sample after them is dead-reckoned
    assert np.isnan(out.x_smooth_m[6])
    np.testing.assert_allclose(out.x_smooth_m[7:], [1.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(out.vx_mps[7:], 1.0, atol=1e-12)
    np.testing.assert_allclose(out.heading_deg[7:], 90.0, atol=1e-9)
    assert out.pos_var_m2[9] > out.pos_var_m2[8]


def test_empty_input():
    out = smooth_tracks(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))
    assert all(v.shape == (0,) for v in out.columns().values())


def test_inputs_are_not_modified():
    rng = np.random.default_rng(5)
    track = np.repeat(np.arange(5), 40)
    t = T0 + np.tile(np.cumsum(rng.integers(S // 10, S, 40)), 5)
    x, y = rng.normal(0, 10, 200), rng.normal(0, 10, 200)
    x[::7] = y[::7] = np.nan
    copies = [a.copy() for a in (track, t, x, y)]
    out = smooth_tracks(track, t, x, y)
    for a, b in zip((track, t, x, y), copies):
        np.testing.assert_array_equal(a, b)
    assert not any(np.shares_memory(o, a) for o in out.columns().values() for a in (x, y))


def test_bad_input_is_an_input_error():
    track = np.array([1, 1, 1, 2, 2])
    t = T0 + np.array([0, 1, 2, 0, 1]) * S
    x = np.arange(5.0)
    with pytest.raises(InputError, match=r"duplicate timestamp .* within track 1 at row\(s\) 2"):
        smooth_tracks(track, np.r_[t[:2], t[1], t[3:]], x, x)
    with pytest.raises(InputError, match="time goes back within track 2"):
        smooth_tracks(track, np.r_[t[:3], t[4], t[3]], x, x)
    with pytest.raises(InputError, match="track 1 appears in separate runs"):
        smooth_tracks(np.array([1, 1, 2, 2, 1]), t, x, x)
    with pytest.raises(InputError, match="only one of the two is NaN at row"):
        smooth_tracks(track, t, np.r_[x[:4], np.nan], x)
    with pytest.raises(InputError, match="x_m: infinite value at row"):
        smooth_tracks(track, t, np.r_[x[:4], np.inf], x)
    with pytest.raises(InputError, match="t_ns: expected int64 UTC nanoseconds"):
        smooth_tracks(track, t.astype(float), x, x)
    with pytest.raises(InputError, match="y_m: 4 values, expected 5"):
        smooth_tracks(track, t, x, x[:4])
    with pytest.raises(InputError, match="track_index: expected integers"):
        smooth_tracks(track.astype(str), t, x, x)


def test_params_are_validated():
    with pytest.raises(ConfigError, match="r_m = 0.0"):
        SmoothParams(r_m=0)
    with pytest.raises(ConfigError, match="q_m2ps3 = nan"):
        SmoothParams(q_m2ps3=float("nan"))
    with pytest.raises(ConfigError, match="expected a number"):
        SmoothParams(r_m="1")
    with pytest.raises(ConfigError, match=r"ingest/x.toml: unknown key\(s\) 'r'"):
        SmoothParams.from_mapping({"r": 1.0}, "ingest/x.toml")
    assert SmoothParams.from_mapping({"r_m": 2, "q_m2ps3": 0.5}) == SmoothParams(q_m2ps3=0.5, r_m=2.0)


@pytest.mark.parametrize("path", sorted(PATHS))
@pytest.mark.parametrize("lengths", [[300] * 40, [900, 700, 3, 2, 1] + [60] * 30])
def test_even_steps_give_the_general_loops_bits(monkeypatch, path, lengths):
    """Every step one value, nothing missing: the scalar covariance recursion (_Core._even_step)
    gives bit for bit what the per-track loops give."""
    from iu_tracks.smooth_core import _Core

    rng = np.random.default_rng(len(lengths))
    track = np.repeat(np.arange(len(lengths)), lengths)
    t = T0 + np.concatenate([np.arange(k) for k in lengths]) * (S // 25)
    x, y = np.cumsum(rng.normal(0, 0.3, track.size)), np.cumsum(rng.normal(0, 0.3, track.size))
    p = SmoothParams(q_m2ps3=0.5, r_m=0.7)
    even = _smooth_tracks(track, t, x, y, p, *PATHS[path]).columns()
    monkeypatch.setattr(_Core, "_even_step", lambda self: None)
    loops = _smooth_tracks(track, t, x, y, p, *PATHS[path]).columns()
    for name, values in loops.items():
        np.testing.assert_array_equal(even[name], values, err_msg=name)

"""Batch constant-velocity Kalman filter and Rauch-Tung-Striebel smoother over many tracks at once.

Model, per axis (x east and y north are independent and share every matrix), in LVCS metres:
state (position, velocity), white-noise acceleration of spectral density ``q`` (filterpy's
``Q_continuous_white_noise``: Q(dt) = q [[dt^3/3, dt^2/2], [dt^2/2, dt]], which composes exactly
over any split of a step, so irregular and missing steps are consistent), position measured with
noise std ``r``. In filterpy's 4-state order this is state [x, vx, y, vy], F = block-diag
[[1, dt], [0, 1]], Q = ``Q_continuous_white_noise(dim=2, dt, q, block_size=2)``, H picks x and y,
R = r^2 I.

Initialisation is diffuse (no prior on the state, the limit of an infinite prior variance): the
filter starts at a track's second measurement with the exact posterior of its first two, so no
initial velocity has to be guessed and a noise-free constant-velocity track comes out exact.
Samples between the first and second measurement are then smoothed in closed form.

Layout: samples are re-ordered "step-major" (step k of every track that has one, longest tracks
first), so step k of all tracks is one contiguous slice and its predecessor is the slice before:
the forward and backward passes loop over the step index (the longest track's length), never over
tracks or observations, and nothing is padded. When only a few long tracks remain, looping per
step costs more in call overhead than it computes, so their remaining steps are solved with
associative (parallel-prefix) scans instead: filtered covariances by the filtering elements of
Sarkka & Garcia-Fernandez ("Temporal parallelization of Bayesian smoothers", IEEE TAC 2021),
filtered means by an affine scan over the gains, the RTS pass by its smoothing elements. Same
model, same answers (to ~1e-13), log-depth in the track length.
Peak memory is about 160 bytes per sample including the outputs (250 with a very long track).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from iu_tracks.errors import ConfigError, InputError
from iu_tracks.smooth_core import _Core
from iu_tracks.smooth_head import _head
from iu_tracks.textfiles import params_from_table

__all__ = ["SmoothParams", "Smoothed", "smooth_tracks", "speed_heading"]

_NS_PER_S = 1e9
# Hand-over from the per-step loop to the scans: when at most _TAIL_WIDTH tracks are still active
# and at least _TAIL_MIN_STEPS steps remain. The loop costs ~60 us per step (both passes) whatever
# its width, the scans ~1.1 us per sample: break-even near 55 tracks; log-normal track lengths
# run equally fast with any width from 32 to 128 (bench/bench_smooth.py).
_TAIL_WIDTH = 64
_TAIL_MIN_STEPS = 64
_MAX_LISTED = 5

def check_number(owner: str, name: str, value: Any, *, low: float, strict: bool) -> float:
    """``value`` as a finite float >= ``low`` (> if ``strict``); ConfigError naming ``owner.name`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{owner}.{name} = {value!r}: expected a number")
    value = float(value)
    if not math.isfinite(value) or value < low or (strict and value == low):
        relation = ">" if strict else ">="
        raise ConfigError(f"{owner}.{name} = {value!r}: expected a finite number {relation} {low:g}")
    return value


@dataclass(frozen=True)
class SmoothParams:
    """Parameters of the constant-velocity smoother (``[smooth]`` in an ingest profile).

    There is no initial-state parameter: the state starts diffuse (an infinite prior variance,
    solved exactly from a track's first two measurements), so no initial velocity is assumed.
    """

    q_m2ps3: float = 1.0
    """Spectral density of the white-noise acceleration, m^2/s^3 (> 0). Larger follows manoeuvres."""
    r_m: float = 1.0
    """Standard deviation of the position measurement noise along each of x and y, m (> 0)."""
    heading_min_speed_mps: float = 0.3
    """Below this smoothed speed, m/s, the heading is NaN: the direction of a near-zero velocity is noise."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name, low, strict in (("q_m2ps3", 0.0, True), ("r_m", 0.0, True), ("heading_min_speed_mps", 0.0, False)):
            object.__setattr__(self, name, check_number(owner, name, getattr(self, name), low=low, strict=strict))

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], source: str = "<mapping>") -> SmoothParams:
        """Load from a TOML table; unknown keys and bad values are a ConfigError naming ``source``."""
        return params_from_table(cls, mapping, source)


@dataclass(frozen=True)
class Smoothed:
    """Per-sample smoother output, aligned with the input rows (new arrays, float64).

    The covariance of the smoothed state is the same for x and y (they share every matrix) and
    zero across axes: ``pos_var_m2`` = var(x) = var(y), ``pos_vel_cov_m2ps`` = cov(x, vx) =
    cov(y, vy), ``vel_var_m2ps2`` = var(vx) = var(vy).
    """

    x_smooth_m: np.ndarray
    y_smooth_m: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    speed_mps: np.ndarray
    heading_deg: np.ndarray
    pos_var_m2: np.ndarray
    pos_vel_cov_m2ps: np.ndarray
    vel_var_m2ps2: np.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        """The outputs as named columns, e.g. for ``pandas.DataFrame`` or ``pyarrow.table``."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def smooth_tracks(
    track_index: ArrayLike,
    t_ns: ArrayLike,
    x_m: ArrayLike,
    y_m: ArrayLike,
    params: SmoothParams = SmoothParams(),
) -> Smoothed:
    """Smooth every track at once; rows sorted by (track, t); returns per-row estimates.

    ``track_index``: integer track key per row, each track's rows contiguous. ``t_ns``: int64 UTC
    nanoseconds, strictly increasing within a track (irregular steps are fine; a repeated or
    decreasing timestamp is an InputError). ``x_m``, ``y_m``: LVCS metres; NaN in both = no
    measurement in that sample (the filter only predicts there); NaN in one only, or an infinite
    value, is an InputError.

    What is estimated where:
    - from a track's first measurement to its last sample: smoothed position and velocity;
      samples after the last measurement are dead-reckoned (uncertainty grows);
    - samples before a track's first measurement, and tracks without any, have nothing to start
      from: every output is NaN;
    - a track with a single measurement: the position there is the measurement (variance r^2);
      velocity is unknown, so velocity, speed, heading and the other samples' positions are NaN.
    ``speed_mps`` = hypot(vx, vy); ``heading_deg`` = atan2(vx, vy) in degrees clockwise from
    north, in [0, 360), and NaN wherever the speed is below ``params.heading_min_speed_mps``.
    """
    return _smooth_tracks(track_index, t_ns, x_m, y_m, params, _TAIL_WIDTH, _TAIL_MIN_STEPS)


def _rows(mask: np.ndarray) -> str:
    rows = np.flatnonzero(mask)
    listed = ", ".join(str(r) for r in rows[:_MAX_LISTED])
    more = f" and {rows.size - _MAX_LISTED} more" if rows.size > _MAX_LISTED else ""
    return f"row(s) {listed}{more}"


def _validated(track_index: ArrayLike, t_ns: ArrayLike, x_m: ArrayLike, y_m: ArrayLike):
    arrays = {}
    for name, value in (("track_index", track_index), ("t_ns", t_ns), ("x_m", x_m), ("y_m", y_m)):
        a = np.asarray(value)
        if a.ndim != 1:
            raise InputError(f"{name}: expected a 1-D array, got shape {a.shape}")
        integral = name in ("track_index", "t_ns")
        if integral and not np.issubdtype(a.dtype, np.integer):
            unit = "int64 UTC nanoseconds" if name == "t_ns" else "integers"
            raise InputError(f"{name}: expected {unit}, got dtype {a.dtype}")
        if not integral and not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise InputError(f"{name}: expected float64 metres, got dtype {a.dtype}")
        arrays[name] = a
    n = arrays["track_index"].size
    for name, a in arrays.items():
        if a.size != n:
            raise InputError(f"{name}: {a.size} values, expected {n} (one per row, like track_index)")
    track = arrays["track_index"]
    t = arrays["t_ns"].astype(np.int64, copy=False)
    x = arrays["x_m"].astype(np.float64, copy=False)
    y = arrays["y_m"].astype(np.float64, copy=False)
    with np.errstate(invalid="ignore"):
        if np.isfinite(np.add.reduce(x) + np.add.reduce(y)):  # common case: no NaN, no inf anywhere
            return track, t, x, y
    for name, a in (("x_m", x), ("y_m", y)):
        bad = np.isinf(a)
        if bad.any():
            raise InputError(f"{name}: infinite value at {_rows(bad)}; expected finite metres or NaN for no measurement")
    half = np.isnan(x) != np.isnan(y)
    if half.any():
        raise InputError(f"x_m/y_m: only one of the two is NaN at {_rows(half)}; a missing measurement is NaN in both")
    return track, t, x, y


def _runs(track: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end row of each track; checks that rows are sorted by (track, t)."""
    n = track.size
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(track[1:], track[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    values = track[starts]
    uniq, counts = np.unique(values, return_counts=True)
    if uniq.size != values.size:
        v = uniq[np.argmax(counts > 1)]
        where = starts[values == v][:2]
        raise InputError(
            f"track_index: track {v} appears in separate runs (rows {where[0]} and {where[1]}); "
            "rows must be sorted by (track, t)"
        )
    bad = np.zeros(n, dtype=bool)
    np.less_equal(t[1:], t[:-1], out=bad[1:])
    bad &= ~new
    if bad.any():
        dup = bad & (t == np.roll(t, 1))
        if dup.any():
            r = int(np.argmax(dup))
            raise InputError(
                f"t_ns: duplicate timestamp {t[r]} within track {track[r]} at {_rows(dup)}; "
                "expected strictly increasing times within a track"
            )
        r = int(np.argmax(bad))
        raise InputError(
            f"t_ns: time goes back within track {track[r]} at {_rows(bad)} ({t[r - 1]} then {t[r]}); "
            "rows must be sorted by (track, t)"
        )
    return starts, np.append(starts[1:], n)


def _first_two(x: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row of each track's first and second measurement, -1 where there is none."""
    valid = ~np.isnan(x)
    length = ends - starts
    first = np.where(valid[starts], starts, -1)
    second = np.full(starts.size, -1)
    two = length > 1
    nxt = starts[two] + 1
    second[two] = np.where(valid[nxt], nxt, -1)
    # usually both are a track's first two rows; search the few other tracks
    odd = np.flatnonzero((first < 0) | (two & (second < 0)))
    if odd.size:
        span = length[odd]
        rows = np.arange(int(span.sum())) + np.repeat(starts[odd] - (np.cumsum(span) - span), span)
        run = np.repeat(np.arange(odd.size), span)
        seen = np.cumsum(valid[rows])
        seen -= (seen - valid[rows])[np.cumsum(span) - span][run]  # measurements so far within the track
        f = np.full(odd.size, -1)
        j = np.full(odd.size, -1)
        at = valid[rows] & (seen == 1)
        f[run[at]] = rows[at]
        at = valid[rows] & (seen == 2)
        j[run[at]] = rows[at]
        first[odd], second[odd] = f, j
    return first, second


def _smooth_tracks(
    track_index: ArrayLike,
    t_ns: ArrayLike,
    x_m: ArrayLike,
    y_m: ArrayLike,
    params: SmoothParams,
    tail_width: int,
    tail_min_steps: int,
    derive: bool = True,
    later: list | None = None,
) -> Smoothed:
    """`smooth_tracks` with the hand-over to the scans given; `derive=False` leaves speed and
    heading None (the ingest works them out in a helper thread: `speed_heading`). `later` (with
    `derive=False`): a list the store of the step-major results into the outputs is appended
    to, as a callable, instead of being done here; the outputs are complete once it ran (the
    ingest runs it in a helper thread)."""
    assert later is None or not derive
    track, t, x, y = _validated(track_index, t_ns, x_m, y_m)
    n = t.size
    xs, ys, vx, vy, pvar, pvcov, vvar = outs = tuple(np.empty(n) for _ in range(7))
    if n:
        q = params.q_m2ps3
        r2 = params.r_m**2
        starts, ends = _runs(track, t)
        first, second = _first_two(x, starts, ends)
        # rows that get no estimate: before the first measurement, around a lone one, empty tracks
        has = first >= 0
        multi = second >= 0
        lone = first[has & ~multi]
        lo = first[has]
        hi = np.where(multi, ends, first + 1)[has]
        if int((hi - lo).sum()) < n:
            marks = np.zeros(n + 1, dtype=np.int8)
            np.add.at(marks, lo, 1)
            np.add.at(marks, hi, -1)
            blank = np.flatnonzero(np.cumsum(marks[:n]) == 0)
            for o in outs:
                o[blank] = np.nan
        xs[lone], ys[lone], pvar[lone] = x[lone], y[lone], r2
        vx[lone] = vy[lone] = pvcov[lone] = vvar[lone] = np.nan

        if multi.any():
            f, j, e = first[multi], second[multi], ends[multi]
            core = _Core(t, x, y, f, j, e, q, r2)
            core.forward_backward(tail_width, tail_min_steps)
            store_head = _head(core, t, x, y, f, j, q, r2, outs)  # rows before the second measurement: not the core's
            if later is None:
                store_head()
                _store_core(core, outs)
            else:
                later.append(lambda: (store_head(), _store_core(core, outs)))

    speed, heading = speed_heading(vx, vy, params.heading_min_speed_mps) if derive else (None, None)
    return Smoothed(xs, ys, vx, vy, speed, heading, pvar, pvcov, vvar)


def _store_core(core: _Core, outs: tuple[np.ndarray, ...]) -> None:
    """The core's results (step-major) into the per-row outputs."""
    xs, ys, vx, vy, pvar, pvcov, vvar = outs
    rows = core.perm
    xs[rows], ys[rows] = core.pos
    vx[rows], vy[rows] = core.vel
    pvar[rows], pvcov[rows], vvar[rows] = core.fa, core.fb, core.fc


def speed_heading(vx: np.ndarray, vy: np.ndarray, heading_min_speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """``speed_mps`` and ``heading_deg`` of smoothed velocities (see smooth_tracks)."""
    speed = np.hypot(vx, vy)
    heading = np.arctan2(vx, vy)
    heading *= 180.0 / math.pi
    heading[heading < 0.0] += 360.0
    heading[heading >= 360.0] = 0.0  # -tiny + 360 rounds to 360
    heading += 0.0  # -0.0 -> 0.0
    with np.errstate(invalid="ignore"):
        heading[~(speed >= heading_min_speed_mps)] = np.nan  # also where speed is NaN
    return speed, heading

"""Fragment linking: join the fragments of one mover that a detection gap split into several tracks.

An earlier fragment a is a candidate predecessor of a later fragment b when b starts after a ends,
within ``max_gap_s`` (a ceiling), on the same sensor (unless ``same_sensor_only`` is off) and with
the same or a compatible class. How long a gap may be is decided by the motion model's
uncertainty, not by one fixed gap; a's end state is predicted to b's start under two hypotheses:

- **moving**: the constant-velocity model of ``iu_tracks.smooth``: a's smoothed end state and its
  covariance, grown by the process noise ``q_m2ps3`` over the gap, plus the uncertainty of b's
  start. The link is possible while the predicted position's standard deviation (the geometric
  mean of the two axes') is at most ``max_pos_std_m``: at q = 1 m^2/s^3 and 8 m, about 5 s for a
  walker or a car (the smoother's end velocity is uncertain to ~0.7 m/s, which grows as the gap).
  Beyond that a fast mover may bridge more while the spread is within ``travel_std_frac`` of its
  way, such links and a fast mover's priced by their two-leg path (``iu_tracks.link_path``).
- **still**: a mover that stood at a's end (mean speed over its last ``velocity_window_s`` below
  ``still_speed_mps``) and stands at b's start stayed where it was: its position's variance grows
  only by ``still_diffusion_m2ps`` per second of gap, so a person standing still or a parked car
  is re-linked after a long occlusion (30 s and more, up to ``max_gap_s``) within a gate about
  2-3 m wide, where the moving prediction would be tens of metres wide.

A pair is kept when the squared Mahalanobis distance d2 of b's start from either hypothesis'
prediction is inside the chi-square gate (2 dof, ``gate_prob``), the smaller of the two being
the pair's cost. Links are one-to-one, chosen by ``scipy.optimize.linear_sum_assignment``
minimising the summed d2, with leaving a fragment unlinked priced at half the gate per side (so
every gated link is worth taking unless it conflicts with a cheaper one). A fragment's end and
its start are separate sides of the assignment, so chains a -> b -> c come out of one round.
(Pricing a link by its negative log-likelihood, d2 + ln det S, was tried: it prefers short gaps
in a conflict and lost convoys at 30 % dropout in tests/events/test_composite_convoy.py.)

Velocity agreement: where the fragments carry their mean velocities, a pair whose directions
differ by more than ``max_turn_deg`` (both speeds at least ``turn_min_speed_mps``) is not a
candidate. The position gate alone lets through two movers that cross or pass head-on where one
is lost and the other appears; the direction of a 2 s mean velocity is well determined, and one
mover cannot reverse within a short gap without stopping.

Candidates come from an index, never from all pairs: moving links from a time window (fragments
sorted by end time, ``searchsorted`` on each start) only as long as the process noise alone keeps
the prediction within ``max_pos_std_m``; still links from a k-d tree over (x, y, t) of the
standing ends, queried with the standing starts (a box of the still gate's reach in space and
``max_gap_s`` in time). The cost is about linear in the number of fragments for realistic data.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from iu_tracks.errors import ConfigError, InputError
from iu_tracks.link_carry import better, carried_ends
from iu_tracks.link_index import _assign, _candidates, _far_candidates, _still_candidates
from iu_tracks.link_long import unambiguous
from iu_tracks.link_path import far_cost
from iu_tracks.link_summaries import FRAGMENT_COLUMNS, HEADING_COLUMNS, VELOCITY_WINDOW_S, fragment_summaries
from iu_tracks.smooth import check_number
from iu_tracks.textfiles import params_from_table

__all__ = ["FRAGMENT_COLUMNS", "HEADING_COLUMNS", "LinkParams", "fragment_summaries", "link_fragments"]

_NS_PER_S = 1e9
_MAX_LISTED = 5

CARRY_ROUNDS = 4  # a chain is offered on through at most this many short fragments in a row


@dataclass(frozen=True)
class LinkParams:
    """Parameters of fragment linking (``[link]`` in an ingest profile)."""

    max_gap_s: float = 60.0
    """Ceiling on the gap between a fragment's end and the next one's start, s (> 0). Within it
    the motion model's uncertainty decides (``max_pos_std_m``): moving movers link across a few
    seconds, standing ones across up to this."""
    max_pos_std_m: float = 8.0
    """Largest standard deviation (m, > 0; the geometric mean of the two axes') of the moving
    hypothesis' predicted position that a link may bridge: the prediction's own uncertainty,
    growing with the gap, bounds how long a moving mover may be lost (about 5 s at q = 1)."""
    still_speed_mps: float = 0.3
    """The still hypothesis: both the earlier fragment's mean speed over its last
    ``velocity_window_s`` and the later one's over its first are below this, m/s (>= 0; 0: off)."""
    still_diffusion_m2ps: float = 0.05
    """Growth of a standing mover's position variance per axis over the gap, m^2/s (>= 0): a
    person shifting on the spot; 30 s add 1.5 m^2."""
    gate_prob: float = 0.99
    """Probability mass of the chi-square (2 dof) gate on the Mahalanobis distance, in (0, 1)."""
    q_m2ps3: float = 1.0
    """White-noise acceleration spectral density for the prediction over the gap, m^2/s^3 (> 0),
    for a mover at rest or walking (see ``q_speed_ref_mps``)."""
    q_speed_ref_mps: float = 0.0
    """Speed scale of the process noise, m/s (>= 0; 0: off): a mover at end speed v is predicted
    with q (1 + (v / q_speed_ref_mps)^2), and the largest prediction it may bridge grows alike
    (``max_pos_std_m`` times the square root of that factor), so a fast mover may be lost about as
    long as a walker. Why: sideways acceleration is speed times turn rate; a car that brakes and
    turns a corner during a gap of 4 s leaves a constant-velocity prediction by 20 m and more, in
    both directions (an anisotropic noise, across the heading only, did not link it)."""
    travel_std_frac: float = 0.0
    """A faster mover's longer reach (>= 0; 0: off): the moving prediction may also bridge a gap
    while its standard deviation is at most this fraction of the distance the mover covers over
    the gap at its end speed (a prediction spread less than the way travelled still says where the
    mover went). With the speed-scaled process noise the reach grows with speed to about
    3 f^2 q_speed_ref^2 / q seconds (f 0.7, 3 m/s, q 1: ~13 s for a car, 10 s at 5 m/s, ~2 s
    for a walker, who keeps ``max_pos_std_m``'s ~5 s)."""
    path_speed_frac: float = 0.15
    """The path term of a link beyond the walkers' reach (only with ``travel_std_frac``): the
    two-leg path from the earlier fragment's end to the later one's start (``iu_tracks.link_path``)
    must be as long as the way covered in the gap, to within this fraction of it (> 0); its
    squared residual is the link's cost (the moving prediction, tens of metres wide, only gates
    it): a car of the same column seconds ahead or behind is as close to that prediction but off
    in time."""
    unambiguous_gap_s: float = 0.0
    """A walker's long gap (>= 0; 0: off): beyond the other reaches, a link of a gap up to this
    many seconds between two ends slower than ``path_min_speed_mps`` (walkers; a car lost that
    long is priced by its path or not at all) is made when b's start is inside a's (wide) moving
    gate and no other candidate of a's end or b's start is nearly as likely
    (``unambiguous_margin``; ``iu_tracks.link_long``)."""
    unambiguous_margin: float = 6.0
    """How much less likely every other candidate of both ends must be, as a difference of
    d2 + ln det S (> 0; 6: a likelihood ratio of e^3, about 20)."""
    path_min_speed_mps: float = 3.0
    """The path term prices the links of movers whose end speed is at least this, m/s (>= 0): cars;
    a walker's path bends."""
    path_lateral_m: float = 3.0
    """The path residuals' floor, m (> 0): a lane and the noise of a 2 s mean position."""
    start_pos_std_m: float = 1.0
    """Standard deviation of a fragment's start position along x and y, m (>= 0), added to the gate."""
    same_sensor_only: bool = True
    """Link only fragments of the same sensor (the default: ids and clocks are per sensor)."""
    compatible_classes: tuple[tuple[str, str], ...] = ()
    """Pairs of different classes that may link (either order), e.g. (("car", "truck"),)."""
    max_turn_deg: float = 120.0
    """Velocity-agreement gate: the largest angle, degrees in (0, 180], between the earlier
    fragment's mean velocity over its last ``velocity_window_s`` and the later one's over its first
    (180: no turn check). Two movers that cross or pass head-on meet this gate; one mover that
    reverses within a detection gap is rare (a reversal needs a stop)."""
    turn_min_speed_mps: float = 0.3
    """The turn gate applies only when both mean speeds are at least this, m/s (>= 0): the
    direction of a slow or standing mover is noise."""
    velocity_window_s: float = VELOCITY_WINDOW_S
    """Length of a fragment's first and last stretch whose mean velocity the turn gate compares,
    s (> 0); a shorter fragment uses all of itself. Longer than the smoother's velocity memory
    (~1 s at q = 1 m^2/s^3), so one noisy sample cannot turn a fragment around."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name, low, strict in (("max_gap_s", 0.0, True), ("max_pos_std_m", 0.0, True),
                                  ("still_speed_mps", 0.0, False), ("still_diffusion_m2ps", 0.0, False),
                                  ("q_speed_ref_mps", 0.0, False), ("travel_std_frac", 0.0, False),
                                  ("path_speed_frac", 0.0, True),
                                  ("path_min_speed_mps", 0.0, False),
                                  ("unambiguous_gap_s", 0.0, False), ("unambiguous_margin", 0.0, True), ("path_lateral_m", 0.0, True),
                                  ("q_m2ps3", 0.0, True), ("start_pos_std_m", 0.0, False),
                                  ("max_turn_deg", 0.0, True), ("turn_min_speed_mps", 0.0, False),
                                  ("velocity_window_s", 0.0, True)):
            object.__setattr__(self, name, check_number(owner, name, getattr(self, name), low=low, strict=strict))
        p = check_number(owner, "gate_prob", self.gate_prob, low=0.0, strict=True)
        if p >= 1.0:
            raise ConfigError(f"{owner}.gate_prob = {p!r}: expected a probability in (0, 1)")
        object.__setattr__(self, "gate_prob", p)
        if self.max_turn_deg > 180.0:
            raise ConfigError(f"{owner}.max_turn_deg = {self.max_turn_deg!r}: expected degrees in (0, 180] (180: no turn check)")
        if not isinstance(self.same_sensor_only, bool):
            raise ConfigError(f"{owner}.same_sensor_only = {self.same_sensor_only!r}: expected true or false")
        pairs = []
        for pair in self.compatible_classes:
            if isinstance(pair, str) or len(pair) != 2 or not all(isinstance(c, str) for c in pair):
                raise ConfigError(
                    f"{owner}.compatible_classes: {pair!r} is not a pair of class names, e.g. [\"car\", \"truck\"]"
                )
            pairs.append((pair[0], pair[1]))
        object.__setattr__(self, "compatible_classes", tuple(pairs))

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], source: str = "<mapping>") -> LinkParams:
        """Load from a TOML table; unknown keys and bad values are a ConfigError naming ``source``."""
        return params_from_table(cls, mapping, source)

    @property
    def gate_d2(self) -> float:
        """The gate on the squared Mahalanobis distance: the chi-square (2 dof) quantile at
        ``gate_prob``, which for 2 dof is -2 ln(1 - p)."""
        return -2.0 * math.log1p(-self.gate_prob)


def _listed(ids: np.ndarray) -> str:
    shown = ", ".join(repr(str(i)) for i in ids[:_MAX_LISTED])
    return shown + (f" and {ids.size - _MAX_LISTED} more" if ids.size > _MAX_LISTED else "")


def _validated(frags: pd.DataFrame):
    missing = [c for c in FRAGMENT_COLUMNS if c not in frags.columns]
    if missing:
        raise InputError(f"link_fragments: missing column(s) {', '.join(missing)}; expected {', '.join(FRAGMENT_COLUMNS)}")
    ids = frags["fragment_id"].to_numpy(dtype=object)
    bad = np.array([not isinstance(i, str) or not i or "+" in i for i in ids], dtype=bool)
    if bad.any():
        raise InputError(f"link_fragments: fragment_id {_listed(ids[bad])}: expected a non-empty string without '+'")
    dup = pd.Series(ids).duplicated(keep=False).to_numpy()
    if dup.any():
        raise InputError(f"link_fragments: fragment_id {_listed(np.unique(ids[dup].astype(str)))} appear more than once")
    for name in ("t_start_ns", "t_end_ns"):
        if not pd.api.types.is_integer_dtype(frags[name].dtype):
            raise InputError(f"link_fragments: {name} has dtype {frags[name].dtype}; expected int64 UTC nanoseconds")
    for name in ("sensor", "class"):
        absent = frags[name].isna().to_numpy()
        if absent.any():
            raise InputError(f"link_fragments: {name} is missing for fragment(s) {_listed(ids[absent])}")
    known = (frags["t_start_ns"].notna() & frags["t_end_ns"].notna()).to_numpy()  # NA: never estimated
    t_start = frags["t_start_ns"].to_numpy(dtype=np.int64, na_value=0)
    t_end = frags["t_end_ns"].to_numpy(dtype=np.int64, na_value=0)
    back = known & (t_end < t_start)
    if back.any():
        raise InputError(f"link_fragments: fragment(s) {_listed(ids[back])} end before they start (t_end_ns < t_start_ns)")
    num = {}
    for name in ("start_x_m", "start_y_m", "end_x_m", "end_y_m", "end_vx_mps", "end_vy_mps"):
        values = pd.to_numeric(frags[name], errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)
        inf = np.isinf(values)
        if inf.any():
            raise InputError(f"link_fragments: {name} is infinite for fragment(s) {_listed(ids[inf])}; expected finite or NaN")
        num[name] = values
    try:
        cov = np.stack([np.asarray(c, dtype=np.float64) for c in frags["end_cov"]]) if len(frags) else np.zeros((0, 4, 4))
    except (TypeError, ValueError) as exc:
        raise InputError(f"link_fragments: end_cov: expected a 4x4 array of numbers per fragment ({exc})") from None
    if cov.shape[1:] != (4, 4):
        raise InputError(f"link_fragments: end_cov: expected 4x4 per fragment, got {cov.shape[1:]}")
    start = np.column_stack((num["start_x_m"], num["start_y_m"]))
    end = np.column_stack((num["end_x_m"], num["end_y_m"], num["end_vx_mps"], num["end_vy_mps"]))
    can_succeed = known & np.isfinite(start).all(axis=1)
    can_precede = known & np.isfinite(end).all(axis=1)
    bad_cov = can_precede & ~np.isfinite(cov).all(axis=(1, 2))
    if bad_cov.any():
        raise InputError(f"link_fragments: end_cov is not finite for fragment(s) {_listed(ids[bad_cov])} with a finite end state")
    return ids, t_start, t_end, start, end, cov, can_succeed, can_precede


def _optional(frags: pd.DataFrame, ids: np.ndarray, name: str) -> np.ndarray:
    """An optional numeric column (NaN where absent); an infinite value is an InputError."""
    if name not in frags.columns:
        return np.full(len(frags), np.nan)
    values = pd.to_numeric(frags[name], errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)
    inf = np.isinf(values)
    if inf.any():
        raise InputError(f"link_fragments: {name} is infinite for fragment(s) {_listed(ids[inf])}; expected finite or NaN")
    return values


def _mean_velocities(frags: pd.DataFrame, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(end, start) mean velocities, [n, 2] each, from the optional HEADING_COLUMNS (NaN if absent)."""
    return tuple(np.column_stack([_optional(frags, ids, f"{side}_mean_{axis}_mps") for axis in ("vx", "vy")])
                 for side in ("end", "start"))


def _turn_ok(a: np.ndarray, b: np.ndarray, v_end: np.ndarray, v_start: np.ndarray, params: LinkParams) -> np.ndarray:
    """False where a's end and b's start mean velocities, both at least turn_min_speed_mps, differ
    in direction by more than max_turn_deg (a reversal: two movers, not one); True otherwise."""
    va, vb = v_end[a], v_start[b]
    sa, sb = np.hypot(va[:, 0], va[:, 1]), np.hypot(vb[:, 0], vb[:, 1])
    dot = va[:, 0] * vb[:, 0] + va[:, 1] * vb[:, 1]
    fast = (sa >= params.turn_min_speed_mps) & (sb >= params.turn_min_speed_mps) & (sa > 0.0) & (sb > 0.0)
    turned = dot < math.cos(math.radians(params.max_turn_deg)) * sa * sb
    return ~(fast & turned)  # NaN velocities compare False: no check


def _mahalanobis2(a, b, t_start, t_end, start, end, cov, q, start_var):
    """Squared Mahalanobis distance of b's start from a's end state predicted over the gap (the
    moving hypothesis)."""
    return _moving_cost(a, b, t_start, t_end, start, end, cov, q, start_var)[0]


def _d2_logdet(rx, ry, s00, s01, s11):
    """r' S^-1 r and ln det S for 2x2 S = [[s00, s01], [s01, s11]] (inf where S is degenerate)."""
    det = s00 * s11 - s01 * s01
    with np.errstate(divide="ignore", invalid="ignore"):
        d2 = (s11 * rx * rx - 2.0 * s01 * rx * ry + s00 * ry * ry) / det
        logdet = np.log(det)
    bad = ~(det > 0.0)  # a degenerate prediction gates nothing
    return np.where(bad, np.inf, d2), np.where(bad, np.inf, logdet)


def _moving_cost(a, b, t_start, t_end, start, end, cov, q, start_var):
    """(d2, ln det S) of the moving hypothesis for the pairs (a, b): a's end state (x, y, vx, vy)
    and covariance predicted over the gap, F P F' + Q (q a number or one per pair), plus b's
    start variance."""
    tau = (t_start[b] - t_end[a]) / _NS_PER_S
    flat = cov.reshape(-1, 16)

    def p(i: int) -> np.ndarray:  # entry i of each pair's end covariance, (x, y, vx, vy) row-major
        return np.ascontiguousarray(flat[:, i])[a]

    tau2 = tau * tau
    grow = q * tau2 * tau / 3.0 + start_var
    s00 = p(0) + 2.0 * tau * p(2) + tau2 * p(10) + grow
    s11 = p(5) + 2.0 * tau * p(7) + tau2 * p(15) + grow
    s01 = p(1) + tau * (p(3) + p(6)) + tau2 * p(11)
    rx = start[b, 0] - (end[a, 0] + end[a, 2] * tau)
    ry = start[b, 1] - (end[a, 1] + end[a, 3] * tau)
    return _d2_logdet(rx, ry, s00, s01, s11)


def _candidate_pairs(t_start, t_end, start, end, pos_var, v_end, v_start, can_succeed, can_precede,
                     params: LinkParams):
    """(a, b, beyond): the pairs the moving, far and still hypotheses may link, from the time
    window and the k-d tree (never all pairs); `beyond`: the pairs past every reach that only the
    long links' doubt test looks at."""
    n = t_start.size
    gate, max_var = params.gate_d2, params.max_pos_std_m ** 2
    start_var = params.start_pos_std_m ** 2
    # moving links: only as long as the process noise alone keeps the prediction within max_pos_std_m
    tau_move = min(params.max_gap_s, (3.0 * max(max_var - start_var, 0.0) / params.q_m2ps3) ** (1.0 / 3.0))
    window = max(tau_move, min(params.unambiguous_gap_s, params.max_gap_s))  # the long links' too
    # the long links' doubt test sees the candidates of twice their reach: a continuation just
    # past the reach is still a competitor (it cannot be linked here, but it makes the link unsure)
    seen = max(window, min(2.0 * params.unambiguous_gap_s, params.max_gap_s)) if params.unambiguous_gap_s > 0 else window
    a, b = _candidates(t_start, t_end, can_succeed, can_precede, int(round(window * _NS_PER_S)))
    a, b = _far_candidates(a, b, t_start, t_end, end, can_succeed, can_precede, window, params)
    extra = np.zeros(0, dtype=np.int64)  # keys a * n + b of the pairs the doubt test alone sees
    if seen > window:
        ca, cb = _candidates(t_start, t_end, can_succeed, can_precede, int(round(seen * _NS_PER_S)))
        extra = np.setdiff1d(ca * n + cb, a * n + b)
        if extra.size:
            key = np.union1d(a * n + b, extra)
            a, b = key // n, key % n
    still_a = np.zeros(0, dtype=np.intp)
    if params.still_speed_mps > 0:
        slow_end = can_precede & (np.hypot(v_end[:, 0], v_end[:, 1]) < params.still_speed_mps)
        slow_start = can_succeed & (np.hypot(v_start[:, 0], v_start[:, 1]) < params.still_speed_mps)
        # the still gate's reach at the ceiling: sqrt(gate * largest variance) on each axis
        var_hi = (pos_var[slow_end].max() if slow_end.any() else 0.0) + start_var + \
            params.still_diffusion_m2ps * params.max_gap_s
        still_a, still_b = _still_candidates(t_start, t_end, start, end[:, :2], np.flatnonzero(slow_end),
                                             np.flatnonzero(slow_start), math.sqrt(gate * var_hi) + 1e-9,
                                             int(round(params.max_gap_s * _NS_PER_S)))
        if still_a.size:
            key = np.unique(np.r_[a * n + b, still_a * n + still_b])
            a, b = key // n, key % n
    # pairs beyond the moving reach that only the doubt test looks at (the still search's own are kept)
    beyond = np.isin(a * n + b, extra) if extra.size else np.zeros(a.size, dtype=bool)
    if still_a.size and beyond.any():
        beyond &= ~np.isin(a * n + b, still_a * n + still_b)
    return a, b, beyond


def _gated_pairs(frags, ids, t_start, t_end, start, end, cov, can_succeed, can_precede, params: LinkParams):
    """Candidate pairs (a, b) inside the gate of either hypothesis, with the better one's d2."""
    n = ids.size
    v_end, v_start = _mean_velocities(frags, ids)
    pos_var = cov[:, 0, 0] if n else np.zeros(0)
    gate, max_var = params.gate_d2, params.max_pos_std_m ** 2
    start_var = params.start_pos_std_m ** 2
    a, b, beyond = _candidate_pairs(t_start, t_end, start, end, pos_var, v_end, v_start, can_succeed, can_precede,
                                    params)
    ok = np.ones(a.size, dtype=bool)
    if params.same_sensor_only:
        sensor, _ = pd.factorize(frags["sensor"])
        ok &= sensor[a] == sensor[b]
    cls, names = pd.factorize(frags["class"])
    compatible = np.eye(names.size, dtype=bool)
    code = {name: i for i, name in enumerate(names)}
    for x, y in params.compatible_classes:
        if x in code and y in code:
            compatible[code[x], code[y]] = compatible[code[y], code[x]] = True
    if "unknown" in code:  # no class given and none inferred (too little evidence): it may be either
        compatible[code["unknown"], :] = compatible[:, code["unknown"]] = True
    ok &= compatible[cls[a], cls[b]]
    if params.max_turn_deg < 180.0 and a.size:
        ok &= _turn_ok(a, b, v_end, v_start, params)
    a, b, beyond = a[ok], b[ok], beyond[ok]
    scale = 1.0
    if params.q_speed_ref_mps > 0 and a.size:
        scale = 1.0 + (np.hypot(end[a, 2], end[a, 3]) / params.q_speed_ref_mps) ** 2
    move_d2, logdet = _moving_cost(a, b, t_start, t_end, start, end, cov, params.q_m2ps3 * scale, start_var)
    # a vaguer prediction bridges nothing (a faster mover's cap grows with its process noise), but
    # a fast mover's path may
    d2 = far_cost(move_d2, logdet, math.log(max_var * max_var) + 2.0 * np.log(scale), a, b, t_start, t_end,
                  start, end, v_end, v_start, gate, params)
    nll = np.where(move_d2 <= gate, move_d2 + logdet, np.inf)  # each pair's likelihood, for the doubt test
    if params.still_speed_mps > 0 and a.size:
        still = (np.hypot(v_end[a, 0], v_end[a, 1]) < params.still_speed_mps) & \
            (np.hypot(v_start[b, 0], v_start[b, 1]) < params.still_speed_mps)
        tau = (t_start[b] - t_end[a]) / _NS_PER_S
        var = start_var + params.still_diffusion_m2ps * tau
        sd2, slog = _d2_logdet(start[b, 0] - end[a, 0], start[b, 1] - end[a, 1], cov[a, 0, 0] + var, cov[a, 0, 1],
                               cov[a, 1, 1] + var)
        d2 = np.where(still & (sd2 < d2), sd2, d2)
        nll = np.where(still & (sd2 <= gate), np.minimum(nll, sd2 + slog), nll)
    if params.unambiguous_gap_s > 0 and a.size:
        # beyond every other reach: linked only where no other candidate of either end is near as likely
        tau = (t_start[b] - t_end[a]) / _NS_PER_S
        # a walker's gap only (both ends slower than the path term's cars): a car lost that long
        # is out of view or behind cover, and another car at its prediction is no evidence
        walk = (np.hypot(v_end[a, 0], v_end[a, 1]) < params.path_min_speed_mps) & \
            (np.hypot(v_start[b, 0], v_start[b, 1]) < params.path_min_speed_mps)
        long = ~(d2 <= gate) & (move_d2 <= gate) & (tau <= params.unambiguous_gap_s) & walk
        sure = unambiguous(a, b, nll, long, params.unambiguous_margin, n)
        d2 = np.where(sure, move_d2, d2)
    inside = (d2 <= gate) & ~beyond
    return a[inside], b[inside], d2[inside]


def _carried_rounds(frags, ids, t_start, t_end, start, end, cov, can_succeed, can_precede, params: LinkParams,
                    a, b, d2, rounds: int = CARRY_ROUNDS):
    """The chosen links (a, b, d2) and those of further rounds: a chain whose last fragment is too
    short for an end state of its own (one measurement; a few) is offered on with the state
    carried through it from its predecessor (``iu_tracks.link_carry``), to the starts no link
    has claimed."""
    n = ids.size
    end, cov, can_precede = end.copy(), cov.copy(), can_precede.copy()
    v_end = _optional(frags, ids, "end_mean_vx_mps").copy(), _optional(frags, ids, "end_mean_vy_mps").copy()
    done = np.zeros(n, dtype=bool)
    start_var = params.start_pos_std_m ** 2
    for _ in range(rounds):
        has_succ = np.zeros(n, dtype=bool)
        has_succ[a] = True
        # a chain's last fragment with a known end position (one that left the view has none: no successor)
        tail = ~has_succ[b] & ~done[b] & np.isfinite(end[b, :2]).all(axis=1)
        ta, tb = a[tail], b[tail]
        if not tb.size:
            break
        done[tb] = True
        own_var = cov[tb, 0, 0]
        end_var = np.full(n, start_var)
        end_var[tb] = np.where(np.isfinite(own_var), own_var, start_var)
        scale = 1.0 + (np.hypot(end[ta, 2], end[ta, 3]) / params.q_speed_ref_mps) ** 2 \
            if params.q_speed_ref_mps > 0 else 1.0
        x, P = carried_ends(ta, tb, t_end, end, cov, end_var, params.q_m2ps3 * scale)
        use = better(cov[tb], P, can_precede[tb]) & np.isfinite(x).all(axis=1) & np.isfinite(P).all(axis=(1, 2))
        if not use.any():
            break
        fill = tb[use]
        end[fill], cov[fill] = x[use], P[use]
        can_precede[fill] = True
        v_end[0][fill], v_end[1][fill] = x[use, 2], x[use, 3]
        more = frags.assign(end_mean_vx_mps=v_end[0], end_mean_vy_mps=v_end[1])
        has_pred = np.zeros(n, dtype=bool)
        has_pred[b] = True
        offered = np.zeros(n, dtype=bool)
        offered[fill] = True
        a2, b2, d22 = _gated_pairs(more, ids, t_start, t_end, start, end, cov, can_succeed & ~has_pred, offered, params)
        ch = _assign(a2, b2, d22, params.gate_d2, n)
        if not ch.size:
            break
        a, b, d2 = np.r_[a, a2[ch]], np.r_[b, b2[ch]], np.r_[d2, d22[ch]]
    return a, b, d2


def link_fragments(frags: pd.DataFrame, params: LinkParams = LinkParams()) -> pd.DataFrame:
    """Link fragments into tracks; one output row per input row, in the same order.

    ``frags`` has the columns of ``FRAGMENT_COLUMNS`` (``fragment_summaries`` makes them). Returns
    ``fragment_id``; ``track_id``, the ids of the fragments of its chain joined by '+' in time
    order (a fragment that links to nothing keeps its own id); ``prev_fragment_id``, the
    fragment it continues (missing, NA, for the first of a chain); ``link_d2``, the squared
    Mahalanobis distance of that link (NaN for the first). The input is not modified.
    """
    ids, t_start, t_end, start, end, cov, can_succeed, can_precede = _validated(frags)
    n = ids.size
    a, b, d2 = _gated_pairs(frags, ids, t_start, t_end, start, end, cov, can_succeed, can_precede, params)
    chosen = _assign(a, b, d2, params.gate_d2, n)
    a, b, d2 = _carried_rounds(frags, ids, t_start, t_end, start, end, cov, can_succeed, can_precede, params,
                               a[chosen], b[chosen], d2[chosen])

    prev = np.full(n, -1)
    prev[b] = a
    link_d2 = np.full(n, np.nan)
    link_d2[b] = d2
    # chain root of every fragment by pointer jumping (chains are acyclic: each link goes forward in time)
    root = np.where(prev >= 0, prev, np.arange(n))
    while True:
        nxt = root[root]
        if np.array_equal(nxt, root):
            break
        root = nxt
    track_id = ids.copy()
    linked = np.flatnonzero(root != np.arange(n))
    if linked.size:
        members = np.union1d(linked, root[linked])  # every fragment of a chain of two or more
        members = members[np.lexsort((t_start[members], root[members]))]
        cut = np.flatnonzero(np.diff(root[members])) + 1
        for chain in np.split(members, cut):  # one join per linked track
            track_id[chain] = "+".join(ids[chain])
    prev_id = np.where(prev >= 0, ids[np.maximum(prev, 0)], None)
    return pd.DataFrame(
        {"fragment_id": ids, "track_id": track_id, "prev_fragment_id": prev_id, "link_d2": link_d2},
        index=frags.index,
    )

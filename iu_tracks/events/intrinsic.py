"""Intrinsic events (one track alone): START, END, STOP, TURN, SPEED_CHANGE."""

from __future__ import annotations

import numpy as np

from . import arrays as A

NS = A.NS


def extract(b, out) -> None:
    if b.n == 0:
        return
    _start_end(b, out)
    _stop(b, out)
    _turn(b, out)
    _speed_change(b, out)


def _start_end(b, out) -> None:
    for typ, idx, true_t, times in (("START", b.first, b.t_start_ns, b.t_first), ("END", b.last, b.t_end_ns, b.t_last)):
        if not b.rules.enabled(typ):
            continue
        # only where the samples given reach the track's true first / last sample
        ok = b.track_enabled(typ) & (times[idx] == true_t)
        tr = np.flatnonzero(ok)
        i = idx[tr]
        attrs = [{"x_m": x, "y_m": y} for x, y in zip(b.motion["xm"][i].tolist(), b.motion["ym"][i].tolist())]
        out.add(typ, times[i], times[i], tr, attrs=attrs)


def _stop(b, out) -> None:
    if not b.rules.enabled("STOP"):
        return
    m = b.motion
    sp = m["speed"]
    enabled = _sample_enabled(b, "STOP")
    v_stop, v_go = b.sample_param("STOP", "v_stop_mps"), b.sample_param("STOP", "v_go_mps")
    on = enabled & (m["speed_q"] <= v_stop)
    # an isolated sample (no speed) is not a stop; a one-sided speed at a gap's edge holds the state
    off = (m["speed_q"] >= v_go) | np.isnan(sp)
    state = A.hysteresis(on, off, m["seg_start"])
    s, e = A.runs(state, m["seg_start"])
    seg = A.group_ids(m["seg_start"])
    radius = b.sample_param("STOP", "radius_m")
    if np.any(np.asarray(radius) > 0) and len(s):
        s, e = _extend_runs(b, s, e, seg, radius)
    merge_ns = _ns(b.sample_param("STOP", "merge_gap_s"))
    s, e = A.merge_runs(s, e, b.t_first, seg, merge_ns, b.t_last)
    s, e = _hold_across_segments(b, s, e, seg, merge_ns)
    dur = b.t_last[e] - b.t_first[s]
    keep = dur >= _ns(_at(b.sample_param("STOP", "t_min_s"), s))
    s, e = s[keep], e[keep]
    if not len(s):
        return
    con = A.cumsum0(on.astype(np.float64))
    score = (con[e + 1] - con[s]) / (e - s + 1)
    x0, y0 = m["xm"][0], m["ym"][0]
    cw = A.cumsum0(b.w)
    cx, cy = A.cumsum0(b.w * (m["xm"] - x0)), A.cumsum0(b.w * (m["ym"] - y0))
    nw = cw[e + 1] - cw[s]
    px = (cx[e + 1] - cx[s]) / nw + x0
    py = (cy[e + 1] - cy[s]) / nw + y0
    attrs = [{"x_m": x, "y_m": y, "duration_s": d}
             for x, y, d in zip(px.tolist(), py.tolist(), ((b.t_last[e] - b.t_first[s]) / NS).tolist())]
    out.add("STOP", b.t_first[s], b.t_last[e], b.code[s], attrs=attrs, score=score)


def _hold_across_segments(b, s, e, seg, merge_ns):
    """Join a stop that ends at its segment's last bin with one of the same track that begins at the
    next segment's first bin (each within merge_gap of the edge), across a gap of at most
    STOP.hold_max_s, where the two stops' mean positions are within STOP.hold_d_m."""
    if len(s) < 2:
        return s, e
    m = b.motion
    a, c = e[:-1], s[1:]
    hold_ns = _ns(_at(b.sample_param("STOP", "hold_max_s"), c))
    if not np.any(hold_ns > 0):
        return s, e
    sf = np.flatnonzero(m["seg_start"])
    sl = np.r_[sf[1:] - 1, b.n - 1]
    cw = A.cumsum0(b.w)
    x0, y0 = m["xm"][0], m["ym"][0]
    cx, cy = A.cumsum0(b.w * (m["xm"] - x0)), A.cumsum0(b.w * (m["ym"] - y0))
    nw = cw[e + 1] - cw[s]
    px, py = (cx[e + 1] - cx[s]) / nw, (cy[e + 1] - cy[s]) / nw
    mg_a, mg_c = _at(merge_ns, a), _at(merge_ns, c)
    join = ((b.code[a] == b.code[c]) & (seg[c] == seg[a] + 1)
            & (b.t_last[sl[seg[a]]] - b.t_last[a] <= mg_a) & (b.t_first[c] - b.t_first[sf[seg[c]]] <= mg_c)
            & (b.t_first[c] - b.t_last[a] <= hold_ns)
            & (np.hypot(px[1:] - px[:-1], py[1:] - py[:-1]) <= _at(b.sample_param("STOP", "hold_d_m"), c)))
    keep = np.r_[True, ~join]
    last = np.r_[np.flatnonzero(keep)[1:] - 1, len(s) - 1]
    return s[keep], e[last]


def _extend_runs(b, s, e, seg, radius):
    """Grow each run over the neighbouring bins (same segment, not in another run) whose position
    is within `radius` of the run's mean position: with sparse fixes the speed window blurs the
    first and last fix of a dwell, which are still at the stop."""
    n = b.n
    cw = A.cumsum0(b.w)
    cx, cy = A.cumsum0(b.w * (b.x - b.x[0])), A.cumsum0(b.w * (b.y - b.y[0]))
    nw = cw[e + 1] - cw[s]
    px, py = (cx[e + 1] - cx[s]) / nw + b.x[0], (cy[e + 1] - cy[s]) / nw + b.y[0]
    r = _at(radius, s) * np.ones(len(s))
    in_run = np.zeros(n, bool)
    _, idx = A.expand_ranges(s, e - s + 1)
    in_run[idx] = True
    run_at = np.full(n, -1)
    new_s, new_e = s.copy(), e.copy()
    for side in ("left", "right"):
        mark = np.zeros(n, bool)
        if side == "left":
            mark[s] = True
            run_at[:] = -1
            run_at[s] = np.arange(len(s))
            owner = A.first_true_after(mark)  # the run a free bin would join on its right
        else:
            mark[e] = True
            run_at[:] = -1
            run_at[e] = np.arange(len(e))
            owner = A.last_true_before(mark)
        ok = (owner >= 0) & (owner < n)
        rid = np.where(ok, run_at[np.clip(owner, 0, n - 1)], -1)
        rc = np.maximum(rid, 0)
        far = np.hypot(b.x - px[rc], b.y - py[rc]) > r[rc]
        blocker = in_run | (rid < 0) | far | (seg != seg[s[rc]])
        if side == "left":
            prev = np.maximum(s - 1, 0)
            lb = A.last_true_before(blocker)[prev]
            new_s = np.where(s > 0, np.maximum(lb + 1, 0), s)
            new_s = np.minimum(new_s, s)
        else:
            nxt = np.minimum(e + 1, n - 1)
            fb = A.first_true_after(blocker)[nxt]
            new_e = np.where(e < n - 1, np.minimum(fb - 1, n - 1), e)
            new_e = np.maximum(new_e, e)
    return new_s, new_e


def _turn(b, out) -> None:
    if not b.rules.enabled("TURN"):
        return
    m = b.motion
    w = m["omega"]
    enabled = _sample_enabled(b, "TURN")
    sq = m["speed_q"]
    moving = enabled & A.hysteresis(sq >= b.sample_param("TURN", "v_min_mps"),
                                    (sq < b.sample_param("TURN", "v_hold_mps")) | np.isnan(m["speed"]),
                                    m["seg_start"])
    r_on, r_off = b.sample_param("TURN", "rate_on_degps"), b.sample_param("TURN", "rate_off_degps")
    dts = np.r_[np.diff(b.t), 0] / NS
    cw = A.cumsum0(np.nan_to_num(w) * dts)
    for sign in (1.0, -1.0):
        sw = sign * w
        on = moving & (sw >= r_on)
        # no rate (NaN: the window cut by dropout) holds the state, except at a segment's edge
        off = ~moving | (sw < r_off) | m["edge"]
        state = A.hysteresis(on, off, m["seg_start"])
        s, e = A.runs(state, m["seg_start"])
        if not len(s):
            continue
        integral = cw[e] - cw[s]  # turn rate integrated over the run, sign kept
        # heading change from the path before the run to the path after it, on the integral's branch
        # headings of the path before the run and after it (smoothed positions, window ends)
        lo, hi = m["lo"][s], m["hi"][e]
        h0 = np.degrees(np.arctan2(m["xm"][s] - m["xm"][lo], m["ym"][s] - m["ym"][lo]))
        h1 = np.degrees(np.arctan2(m["xm"][hi] - m["xm"][e], m["ym"][hi] - m["ym"][e]))
        d = A.wrap_deg(h1 - h0)
        d = d + 360.0 * np.round((integral - d) / 360.0)
        dur = b.t_last[e] - b.t_first[s]
        keep = ((sign * d) >= _at(b.sample_param("TURN", "angle_min_deg"), s)) & (
            dur <= _ns(_at(b.sample_param("TURN", "span_max_s"), s))) & (dur > 0)
        s, e, d, h0, h1 = s[keep], e[keep], d[keep], h0[keep], h1[keep]
        if not len(s):
            continue
        score = np.minimum(1.0, np.abs(d) / (2 * _at(b.sample_param("TURN", "angle_min_deg"), s)) + 0.5)
        attrs = [{"angle_deg": a, "heading_from_deg": f, "heading_to_deg": t, "direction": "right" if a > 0 else "left"}
                 for a, f, t in zip(d.tolist(), np.mod(h0, 360).tolist(), np.mod(h1, 360).tolist())]
        out.add("TURN", b.t_first[s], b.t_last[e], b.code[s], attrs=attrs, score=score)


def _speed_change(b, out) -> None:
    if not b.rules.enabled("SPEED_CHANGE"):
        return
    m = b.motion
    acc = m["accel"]
    enabled = _sample_enabled(b, "SPEED_CHANGE")
    a_on, a_off = b.sample_param("SPEED_CHANGE", "accel_on_mps2"), b.sample_param("SPEED_CHANGE", "accel_off_mps2")
    sp = m["speed"]
    for sign in (1.0, -1.0):
        sa = sign * acc
        on = enabled & (sa >= a_on)
        off = ~(sa >= a_off)
        state = A.hysteresis(on, off, m["seg_start"])
        s, e = A.runs(state, m["seg_start"])
        if not len(s):
            continue
        v0, v1 = sp[m["lo"][s]], sp[m["hi"][e]]
        dv = v1 - v0
        dur = b.t_last[e] - b.t_first[s]
        floor = _at(b.sample_param("SPEED_CHANGE", "v_floor_mps"), s)
        keep = (sign * dv >= _at(b.sample_param("SPEED_CHANGE", "dv_min_mps"), s)) & (
            dur >= _ns(_at(b.sample_param("SPEED_CHANGE", "t_min_s"), s))) & (np.minimum(v0, v1) >= floor)
        s, e, v0, v1, dv = s[keep], e[keep], v0[keep], v1[keep], dv[keep]
        if not len(s):
            continue
        score = np.minimum(1.0, np.abs(dv) / (2 * _at(b.sample_param("SPEED_CHANGE", "dv_min_mps"), s)) + 0.5)
        kind = "accelerate" if sign > 0 else "decelerate"
        attrs = [{"v_from_mps": a, "v_to_mps": c, "dv_mps": d, "kind": kind}
                 for a, c, d in zip(v0.tolist(), v1.tolist(), dv.tolist())]
        out.add("SPEED_CHANGE", b.t_first[s], b.t_last[e], b.code[s], attrs=attrs, score=score)


def _sample_enabled(b, section):
    """Per bin: the rule applies to its track (True itself where it applies to every track)."""
    en = b.track_enabled(section)
    return True if en.all() else en[b.code]


def _ns(seconds):
    return (np.asarray(seconds) * NS).astype(np.int64)


def _at(param, idx):
    """A per-sample parameter at `idx` (or the scalar itself)."""
    p = np.asarray(param)
    return p if p.ndim == 0 else p[idx]

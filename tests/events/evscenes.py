"""Small scene generators for the event engine's tests: planted events with known truth.

A mover follows a list of commands (cruise, ramp, hold, turn) integrated at 100 Hz and sampled
at 10 Hz; the truth of its intrinsic events comes from the commands themselves, that of Type I
events from the noise-free path against the objects, and that of Type II events from how the
scenario was built. Noise, dropout and fragmentation are applied afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import shapely

NS = 1_000_000_000
T0 = 1_767_225_600 * NS  # 2026-01-01T00:00:00Z
DT_FINE = 0.01
RATE_HZ = 10.0


@dataclass
class Mover:
    track_id: str
    cls: str
    t: np.ndarray        # ns, at RATE_HZ
    x: np.ndarray        # noise-free
    y: np.ndarray
    speed: np.ndarray
    truth: list = field(default_factory=list)  # (type, t0_ns, t1_ns)


def mover(track_id, cls, t0_s, xy, heading_deg, commands, v0=0.0, stop=(0.4, 3.0)) -> Mover:
    """Integrate commands: ("cruise", s, v) ("ramp", v_to, a) ("hold", s) ("turn", angle_deg, s).

    Truth: STOP where the speed is at most stop[0] for at least stop[1] s; TURN for turns of at
    least 45 deg; SPEED_CHANGE for ramps changing the speed by at least 2 m/s.
    """
    v, h = v0, np.radians(heading_deg)
    ts, vs, hs = [0.0], [v], [h]
    truth = []
    t = 0.0
    for c in commands:
        kind = c[0]
        if kind == "cruise":
            n = int(round(c[1] / DT_FINE))
            v = c[2]
            ts += list(t + DT_FINE * np.arange(1, n + 1))
            vs += [v] * n
            hs += [h] * n
            t += n * DT_FINE
        elif kind == "hold":
            n = int(round(c[1] / DT_FINE))
            ts += list(t + DT_FINE * np.arange(1, n + 1))
            vs += [0.0] * n
            hs += [h] * n
            t += n * DT_FINE
            v = 0.0
        elif kind == "ramp":
            v_to, a = c[1], c[2]
            dur = abs(v_to - v) / a
            n = max(1, int(round(dur / DT_FINE)))
            if abs(v_to - v) >= 2.0:
                truth.append(("SPEED_CHANGE", t, t + n * DT_FINE))
            ramp = v + (v_to - v) * np.arange(1, n + 1) / n
            ts += list(t + DT_FINE * np.arange(1, n + 1))
            vs += list(ramp)
            hs += [h] * n
            t += n * DT_FINE
            v = v_to
        elif kind == "turn":
            ang, dur = np.radians(c[1]), c[2]
            n = int(round(dur / DT_FINE))
            if abs(c[1]) >= 45:
                truth.append(("TURN", t, t + n * DT_FINE))
            hh = h + ang * np.arange(1, n + 1) / n
            ts += list(t + DT_FINE * np.arange(1, n + 1))
            vs += [v] * n
            hs += list(hh)
            h = h + ang
            t += n * DT_FINE
        else:
            raise ValueError(kind)
    ts, vs, hs = np.array(ts), np.array(vs), np.array(hs)
    # heading: clockwise from north, so east = sin, north = cos
    dx = np.r_[0, np.cumsum(vs[1:] * np.sin(hs[1:]) * DT_FINE)]
    dy = np.r_[0, np.cumsum(vs[1:] * np.cos(hs[1:]) * DT_FINE)]
    step = int(round(1 / (RATE_HZ * DT_FINE)))
    sel = np.arange(0, len(ts), step)
    # stop truth from the fine speed profile
    slow = vs <= stop[0]
    edges = np.flatnonzero(np.diff(np.r_[0, slow.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        if ts[b - 1] - ts[a] >= stop[1]:
            truth.append(("STOP", ts[a], ts[b - 1]))
    tt = T0 + np.round((t0_s + ts[sel]) * 1e6).astype(np.int64) * 1000
    m = Mover(track_id, cls, tt, xy[0] + dx[sel], xy[1] + dy[sel], vs[sel])
    off = T0 + int(round(t0_s * 1e6)) * 1000
    m.truth = [(k, off + int(round(a * 1e6)) * 1000, off + int(round(b * 1e6)) * 1000) for k, a, b in truth]
    m.truth += [("START", int(m.t[0]), int(m.t[0])), ("END", int(m.t[-1]), int(m.t[-1]))]
    return m


@dataclass
class Scene:
    movers: list = field(default_factory=list)
    objects: list = field(default_factory=list)   # (name, kind, geometry)
    pair_truth: list = field(default_factory=list)  # (type, t0, t1, track_a, track_b)
    sensor: str = "cam"

    def add(self, m: Mover) -> Mover:
        self.movers.append(m)
        return m

    def truth(self, type_i=True) -> pd.DataFrame:
        rows = []
        for m in self.movers:
            for k, a, b in m.truth:
                rows.append((k, a, b, m.track_id, None, None))
        for k, a, b, ta, tb in self.pair_truth:
            rows.append((k, a, b, ta, tb, None))
        if type_i:
            rows += self._type_i_truth()
        return pd.DataFrame(rows, columns=["type", "t_start_ns", "t_end_ns", "track_a", "track_b", "object"])

    def _type_i_truth(self, near=3.0, far=15.0, t_dwell=10.0):
        rows = []
        for name, kind, g in self.objects:
            for m in self.movers:
                d = shapely.distance(g, shapely.points(m.x, m.y))
                if d.min() > far:
                    continue
                inside = d == 0
                # enter / exit / dwell on the noise-free path
                ch = np.flatnonzero(np.diff(inside.astype(int)))
                for i in ch:
                    if inside[i + 1]:
                        rows.append(("ENTER", int(m.t[i + 1]), int(m.t[i + 1]), m.track_id, None, name))
                    else:
                        rows.append(("EXIT", int(m.t[i + 1]), int(m.t[i + 1]), m.track_id, None, name))
                edges = np.flatnonzero(np.diff(np.r_[0, inside.astype(int), 0]))
                for a, b in zip(edges[::2], edges[1::2]):
                    t0 = m.t[a]
                    t1 = m.t[b] if b < len(m.t) else m.t[-1]
                    if t1 - t0 >= t_dwell * NS:
                        rows.append(("DWELL", int(t0), int(t1), m.track_id, None, name))
                # approach / depart
                state = None
                last_far = last_near = None
                for i in range(len(d)):  # test-side reference, a few thousand samples
                    if d[i] >= far:
                        if state in ("near", "near-start") and last_near is not None:
                            rows.append(("DEPART", int(m.t[last_near]), int(m.t[i]), m.track_id, None, name))
                        state, last_far = "far", i
                    elif d[i] <= near:
                        if state == "far":
                            rows.append(("APPROACH", int(m.t[last_far]), int(m.t[i]), m.track_id, None, name))
                        if state is None:
                            state = "near-start"
                        if state != "near-start":
                            state = "near"
                        last_near = i
        return rows

    def observations(self, rng, noise_m=0.3, dropout=0.1, fragment_p=0.0, gap_s=(1.0, 2.0)):
        """(obs, tracks) with the fragments' ids mapped onto linked ids, and the raw fragment tables."""
        rows = []
        frag_rows = []
        next_id = 1000
        for m in self.movers:
            n = len(m.t)
            keep = rng.random(n) >= dropout
            keep[0] = keep[-1] = True
            pieces = [(0, n)]
            if fragment_p and rng.random() < fragment_p and n > 200:
                cut = int(rng.integers(n // 4, 3 * n // 4))
                gap = int(rng.uniform(*gap_s) * RATE_HZ)
                pieces = [(0, cut), (min(n - 1, cut + gap), n)]
            frag_ids = []
            for a, b in pieces:
                fid = m.track_id if not frag_ids else f"{self.sensor}:{next_id}"
                next_id += 1 if frag_ids else 0
                frag_ids.append(fid)
                sel = np.arange(a, b)
                sel = sel[keep[a:b] | (sel == a) | (sel == b - 1)]
                frag_rows.append((fid, sel))
            linked = "+".join(frag_ids) if len(frag_ids) > 1 else frag_ids[0]
            if linked != m.track_id:
                self._rename(m.track_id, linked)
                m.track_id = linked
            for fid, sel in frag_rows[-len(pieces):]:
                rows.append(pd.DataFrame({
                    "fragment": fid, "track_id": linked, "t_ns": m.t[sel],
                    "x_m": m.x[sel] + rng.normal(0, noise_m, len(sel)),
                    "y_m": m.y[sel] + rng.normal(0, noise_m, len(sel)),
                }))
        obs = pd.concat(rows, ignore_index=True)
        obs = obs.sort_values(["track_id", "t_ns"], kind="stable").reset_index(drop=True)
        cls = {m.track_id: m.cls for m in self.movers}
        g = obs.groupby("track_id")["t_ns"]
        tracks = pd.DataFrame({"track_id": g.min().index, "t_start_ns": g.min().to_numpy(), "t_end_ns": g.max().to_numpy()})
        tracks["sensor"] = self.sensor
        tracks["class"] = tracks["track_id"].map(cls)
        # truth START / END at the first / last kept sample (they are kept)
        return obs, tracks

    def _rename(self, old, new):
        self.pair_truth = [(k, a, b, new if ta == old else ta, new if tb == old else tb)
                           for k, a, b, ta, tb in self.pair_truth]

    def objects_frame(self) -> pd.DataFrame:
        return pd.DataFrame({"name": [o[0] for o in self.objects], "kind": [o[1] for o in self.objects],
                             "geometry": [o[2] for o in self.objects]})


# -- scenarios (each in its own tile of the site, at its own time) --------------------------------

def walker_stop(sc, k, ox, oy, t0):
    sc.add(mover(f"cam:{k}", "person", t0, (ox, oy), 90, [("cruise", 15, 1.4), ("ramp", 0, 1.5), ("hold", 10),
                                                           ("ramp", 1.4, 1.5), ("cruise", 15, 1.4)], v0=1.4))


def walker_turn(sc, k, ox, oy, t0, angle=90):
    sc.add(mover(f"cam:{k}", "person", t0, (ox, oy), 90, [("cruise", 12, 1.4), ("turn", angle, 3.0),
                                                           ("cruise", 12, 1.4)], v0=1.4))


def vehicle_speed(sc, k, ox, oy, t0):
    sc.add(mover(f"cam:{k}", "vehicle", t0, (ox, oy), 0, [
        ("cruise", 8, 6.0), ("ramp", 12.0, 1.5), ("cruise", 6, 12.0), ("ramp", 0.0, 2.5), ("hold", 8),
        ("ramp", 8.0, 2.0), ("cruise", 6, 8.0)], v0=6.0, stop=(0.5, 3.0)))


def walker_area(sc, k, ox, oy, t0, name):
    """A walker crosses a 20 x 20 m square: APPROACH, ENTER, DWELL, EXIT, DEPART."""
    sq = shapely.box(ox + 30, oy - 10, ox + 50, oy + 10)
    sc.objects.append((name, "area", sq))
    sc.add(mover(f"cam:{k}", "person", t0, (ox, oy), 90, [("cruise", 55, 1.4)], v0=1.4))


def walker_lingers(sc, k, ox, oy, t0, name):
    """A walker enters a square, stops inside a while, and leaves the way it came (edge jitter)."""
    sq = shapely.box(ox + 30, oy - 10, ox + 50, oy + 10)
    sc.objects.append((name, "area", sq))
    sc.add(mover(f"cam:{k}", "person", t0, (ox, oy), 90, [
        ("cruise", 30, 1.4), ("ramp", 0, 1.5), ("hold", 8), ("ramp", 1.4, 1.5), ("turn", 180, 4.0),
        ("cruise", 28, 1.4)], v0=1.4))


def meet(sc, k, ox, oy, t0):
    """Two walkers come from opposite sides, stand 1.2 m apart for 15 s, and walk on."""
    a = mover(f"cam:{k}", "person", t0, (ox, oy), 90, [("cruise", 10, 1.4), ("ramp", 0, 1.5), ("hold", 15),
                                                       ("ramp", 1.4, 1.5), ("turn", -90, 3), ("cruise", 10, 1.4)], v0=1.4)
    # b arrives 1 s later, from the east, and stands 1.2 m east of a
    ia = int(np.flatnonzero(a.speed == 0)[0])
    stand = (a.x[ia] + 1.2, a.y[ia])
    dist_b = 1.4 * 10 + 1.4 ** 2 / (2 * 1.5)
    b = mover(f"cam:{k + 1}", "person", t0 + 1.0, (stand[0] + dist_b, stand[1]), 270,
              [("cruise", 10, 1.4), ("ramp", 0, 1.5), ("hold", 13), ("ramp", 1.4, 1.5), ("turn", 90, 3),
               ("cruise", 10, 1.4)], v0=1.4)
    sc.add(a)
    sc.add(b)
    sa = [x for x in a.truth if x[0] == "STOP"][0]
    sb = [x for x in b.truth if x[0] == "STOP"][0]
    ta, tb = sorted([a.track_id, b.track_id])
    sc.pair_truth.append(("MEET", max(sa[1], sb[1]), min(sa[2], sb[2]), ta, tb))


def column(sc, k, ox, oy, t0, n=3, headway_s=2.5, v=10.0):
    """n vehicles on one route (straight, a 90 deg turn, straight) at a fixed headway: n-1 FOLLOWs."""
    ms = []
    for j in range(n):
        m = mover(f"cam:{k + j}", "vehicle", t0 + j * headway_s, (ox, oy), 0,
                  [("cruise", 12, v), ("turn", 90, 3.0), ("cruise", 12, v)], v0=v, stop=(0.5, 3.0))
        ms.append(sc.add(m))
    for lead, foll in zip(ms[:-1], ms[1:]):
        sc.pair_truth.append(("FOLLOW", int(foll.t[0]), int(foll.t[-1]), foll.track_id, lead.track_id))


def walker_column(sc, k, ox, oy, t0, gap_s=3.0):
    """Two walkers, one 3 s behind the other on the same path with a turn."""
    a = sc.add(mover(f"cam:{k}", "person", t0, (ox, oy), 0, [("cruise", 15, 1.3), ("turn", -90, 4), ("cruise", 15, 1.3)], v0=1.3))
    b = sc.add(mover(f"cam:{k + 1}", "person", t0 + gap_s, (ox, oy), 0, [("cruise", 15, 1.3), ("turn", -90, 4), ("cruise", 15, 1.3)], v0=1.3))
    sc.pair_truth.append(("FOLLOW", int(b.t[0]), int(b.t[-1]), b.track_id, a.track_id))


def planted_scene(n_each=6, seed=0) -> Scene:
    """A site with n_each instances of every scenario, each in its own 200 m tile and time slot."""
    sc = Scene()
    k = 1
    tile = 0
    makers = ["stop", "turn", "speed", "area", "linger", "meet", "column", "wcolumn"]
    rng = np.random.default_rng(seed)
    for rep in range(n_each):
        for what in makers:
            ox, oy = (tile % 10) * 250.0, (tile // 10) * 250.0
            t0 = tile * 7.0 + float(rng.uniform(0, 3))
            tile += 1
            if what == "stop":
                walker_stop(sc, k, ox, oy, t0)
                k += 1
            elif what == "turn":
                walker_turn(sc, k, ox, oy, t0, angle=90 if rep % 2 else -120)
                k += 1
            elif what == "speed":
                vehicle_speed(sc, k, ox, oy, t0)
                k += 1
            elif what == "area":
                walker_area(sc, k, ox, oy, t0, f"square{tile}")
                k += 1
            elif what == "linger":
                walker_lingers(sc, k, ox, oy, t0, f"square{tile}")
                k += 1
            elif what == "meet":
                meet(sc, k, ox, oy, t0)
                k += 2
            elif what == "column":
                column(sc, k, ox, oy, t0)
                k += 3
            elif what == "wcolumn":
                walker_column(sc, k, ox, oy, t0)
                k += 2
    return sc


# -- negative cases ------------------------------------------------------------------------------

def passing_cars(sc, k, ox, oy, t0, lane_m=3.5):
    """Two cars pass each other in opposite lanes: not FOLLOW."""
    sc.add(mover(f"cam:{k}", "vehicle", t0, (ox, oy), 0, [("cruise", 20, 10.0)], v0=10.0, stop=(0.5, 3.0)))
    sc.add(mover(f"cam:{k + 1}", "vehicle", t0 + 2, (ox + lane_m, oy + 200), 180, [("cruise", 20, 10.0)], v0=10.0,
                 stop=(0.5, 3.0)))


def side_by_side(sc, k, ox, oy, t0, apart_m=0.7):
    """Two walkers side by side, with a turn: not FOLLOW (nor MEET: they are moving)."""
    cmds = [("cruise", 15, 1.3), ("turn", 90, 4), ("cruise", 15, 1.3)]
    sc.add(mover(f"cam:{k}", "person", t0, (ox, oy), 0, cmds, v0=1.3))
    sc.add(mover(f"cam:{k + 1}", "person", t0, (ox + apart_m, oy), 0, cmds, v0=1.3))


def parked_car_and_walker(sc, k, ox, oy, t0, d_m=20.0):
    """A parked car and a walker who stops 20 m from it: not MEET."""
    sc.add(mover(f"cam:{k}", "vehicle", t0, (ox, oy), 0, [("hold", 60)], v0=0.0, stop=(0.5, 3.0)))
    sc.add(mover(f"cam:{k + 1}", "person", t0 + 5, (ox + d_m - 14.65, oy + d_m * 0), 90,
                 [("cruise", 10, 1.4), ("ramp", 0, 1.5), ("hold", 20), ("ramp", 1.4, 1.5), ("cruise", 10, 1.4)], v0=1.4))


def with_gap(m: Mover, t_from_s: float, t_to_s: float) -> Mover:
    """Remove the samples of a mover between two times (seconds after its start): a detection gap."""
    rel = (m.t - m.t[0]) / NS
    keep = (rel < t_from_s) | (rel > t_to_s)
    m.t, m.x, m.y, m.speed = m.t[keep], m.x[keep], m.y[keep], m.speed[keep]
    return m


def long_scene(duration_s=7200.0, seed=0, spacing_s=40.0) -> Scene:
    """Scenarios every `spacing_s` over `duration_s`, plus parked cars whose stops span many windows."""
    rng = np.random.default_rng(seed)
    sc = Scene()
    k = 1
    makers = ["stop", "turn", "speed", "area", "meet", "column", "wcolumn"]
    n = int(duration_s // spacing_s)
    for tile in range(n):
        ox, oy = (tile % 12) * 250.0, (tile // 12 % 12) * 250.0
        t0 = tile * (duration_s - 120) / n + float(rng.uniform(0, 5))
        what = makers[tile % len(makers)]
        if what == "stop":
            walker_stop(sc, k, ox, oy, t0)
            k += 1
        elif what == "turn":
            walker_turn(sc, k, ox, oy, t0)
            k += 1
        elif what == "speed":
            vehicle_speed(sc, k, ox, oy, t0)
            k += 1
        elif what == "area":
            walker_area(sc, k, ox, oy, t0, f"sq{tile}")
            k += 1
        elif what == "meet":
            meet(sc, k, ox, oy, t0)
            k += 2
        elif what == "column":
            column(sc, k, ox, oy, t0)
            k += 3
        else:
            walker_column(sc, k, ox, oy, t0)
            k += 2
    # parked cars: one long STOP each, over many windows
    for j in range(3):
        sc.add(mover(f"cam:{k}", "vehicle", 100.0 + 900 * j, (-500.0 - 50 * j, -500.0), 0,
                     [("hold", duration_s / 2)], v0=0.0, stop=(0.5, 3.0)))
        k += 1
    return sc

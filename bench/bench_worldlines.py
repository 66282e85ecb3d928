"""Cross-sensor association into site tracks (iu_tracks.site): identity against the generator's
truth on the demo's two-camera site and on the six-camera site (iu_tracks.sim.six), hand-off
precision/recall (on the six-camera site by motion alone and with the appearance term), and the
cost relative to extract.

Run: .venv/bin/python bench/bench_worldlines.py [--minutes 10] [--seed 0] [--scale 1000,4000]
     [--six-hours 1 --six-from 8]
Targets (issue 19): IDF1 >= 0.95 (motmetrics, 1 s grid: a site track matches a mover at a second
when one of its member sensor tracks saw the mover then); hand-off precision >= 0.95 at recall
>= 0.9; extraction with association within 1.3x of extraction without it. Baselines in the same
run: every sensor track alone (no association) and overlaps only (no hand-offs).

Times are process CPU time (single-threaded parts dominate), meaningful on a shared, loaded box.
The scale section times `associate` alone on synthetic walkers seen by two sensors (per track
flat means linear in tracks).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from iu_tracks import cli  # noqa: E402
from iu_tracks.site.site_tracks import compute_site_tracks  # noqa: E402
from iu_tracks.site.worldlines import AssociationParams, associate  # noqa: E402
from iu_tracks.site.worldlines_eval import blind_cameras, handoffs, idf1, membership, sim_truth  # noqa: E402
from iu_tracks.store import connect  # noqa: E402


NEG = np.iinfo(np.int64).min  # an explicit window from the first sample: a full extract


def _cpu(fn):
    t0 = time.process_time()
    out = fn()
    return out, time.process_time() - t0


def build_store(root: Path, seed: int, minutes: float, cameras=None) -> Path:
    from iu_tracks.sim import write_site

    site = write_site(root / "site", seed=seed, minutes=minutes, cameras=cameras)
    store = root / "store"
    o = site.origin
    cli.main(["init", str(store), "--origin", f"{o[0]},{o[1]},{o[2]}", "--quiet"])
    for s in site.sensors:
        cli.main(["sensor", "add", str(store), s.name, "--homography", str(s.homography_path),
                  "--size", f"{s.width_px}x{s.height_px}", "--quiet"])
        cli.main(["ingest", str(store), str(s.mot_path), "--sensor", s.name, "--format", "mot", "--fps", str(s.fps),
                  "--start", s.start_iso, "--link", "--quiet"])
    return store


def identity(store: Path, truth: pd.DataFrame, params: AssociationParams, label: str) -> dict:
    (_, cpu) = _cpu(lambda: compute_site_tracks(store, params))
    con = connect(store)
    try:
        m = idf1(truth, membership(con))
        h = handoffs(con, truth, params.gap_any_speed_s)  # the truth of gaps any mover may take (as before 2026-12-22)
        slow = handoffs(con, truth, max(params.max_gap_s, params.gap_any_speed_s))  # and those of slow movers too
        n = con.execute("SELECT count(*), count(*) FILTER (WHERE n_members > 1) FROM site_tracks").fetchone()
    finally:
        con.close()
    print(f"  {label:<22} IDF1 {m['idf1']:.3f} (IDP {m['idp']:.3f}, IDR {m['idr']:.3f})  site tracks {n[0]} "
          f"({n[1]} multi)  hand-offs: precision {h['handoff_precision']:.3f} of {h['handoffs_found']}, "
          f"recall {h['handoff_recall']:.3f} of {h['handoffs_truth']} (gap <= {params.gap_any_speed_s:g} s; "
          f"{slow['handoff_recall']:.3f} of {slow['handoffs_truth']} <= {params.max_gap_s:g} s)  [{cpu:.2f} s CPU]")
    return {**m, **h, "cpu_s": cpu}


def demo_section(seed: int, minutes: float, cameras=None, label: str = "demo site") -> None:
    from iu_tracks.events.runner import run_extract

    with tempfile.TemporaryDirectory(prefix="bench-worldlines-") as tmp:
        store = build_store(Path(tmp), seed, minutes, cameras)
        truth = sim_truth(seed=seed, minutes=minutes, cameras=cameras)
        con = connect(store)
        n_tracks, n_obs = con.execute("SELECT count(*), sum(n_obs) FROM tracks").fetchone()
        con.close()
        print(f"{label}: seed {seed}, {minutes:g} min, 2 cameras, {n_tracks} tracks, {n_obs} observations, "
              f"{truth['mover_id'].nunique()} movers seen")
        # the cost: a full extract without the association (--per-sensor) and with it (the default on
        # several sensors: the association inside extract's read), alternating, the median of three
        per, site, phase = [], [], []
        for _ in range(3):
            per.append(_cpu(lambda: run_extract(store, rules_path="sim", since_ns=NEG, per_sensor=True))[1])
            marks = []  # the association's phase ("site tracks": the read, association, fusing, writes), CPU
            site.append(_cpu(lambda: run_extract(store, rules_path="sim", since_ns=NEG, progress=lambda stage, *_: (
                marks.append((stage, time.process_time())))))[1])
            at = [i for i, (st, _) in enumerate(marks) if st == "site tracks"]
            phase.append(marks[at[0] + 1][1] - marks[at[0]][1] if at and at[0] + 1 < len(marks) else float("nan"))
        t_without, t_with = float(np.median(per)), float(np.median(site))
        alone = idf1(truth, pd.DataFrame({"track_id": [], "site_track_id": []}))
        print(f"  {'no association':<22} IDF1 {alone['idf1']:.3f} (every sensor track alone)")
        identity(store, truth, AssociationParams(max_gap_s=-2.0), "overlaps only")
        r = identity(store, truth, AssociationParams(), "overlaps + hand-offs")
        print(f"  cost: extract with association {t_with:.2f} s CPU, without (--per-sensor) {t_without:.2f} s: "
              f"{t_with / t_without:.2f}x (target <= 1.3; medians of 3, alternating; +{t_with - t_without:.2f} s, the site "
              f"tracks phase {np.median(phase):.2f} s; load {open('/proc/loadavg').read().split()[0]}); "
              f"compute_site_tracks on its own {r['cpu_s']:.2f} s")
        print(f"  targets: IDF1 {r['idf1']:.3f} (>= 0.95), hand-off precision {r['handoff_precision']:.3f} (>= 0.95), "
              f"recall {r['handoff_recall']:.3f} (>= 0.9) of {r['handoffs_truth']} truth hand-offs")


def build_six_store(root: Path, seed: int, hours: int, first_hour: int, people: float, vehicles: float,
                    with_chips: bool) -> tuple[Path, pd.DataFrame, list, dict]:
    """The six-camera site (iu_tracks.sim.six) written, ingested hour by hour (--link), with its truth."""
    from iu_tracks.sim.six import write_six_site

    truth, chips = [], ([] if with_chips else None)
    (site, t_gen) = _cpu(lambda: write_six_site(root / "six", seed=seed, hours=hours, first_hour=first_hour,
                                                people_per_day=people, vehicles_per_day=vehicles,
                                                truth=truth, chips=chips))
    store = root / "store"
    o = site.origin
    cli.main(["init", str(store), "--origin", f"{o[0]},{o[1]},{o[2]}", "--quiet"])
    for c in site.cameras:
        cli.main(["sensor", "add", str(store), c.name, "--homography", str(site.homographies[c.name]),
                  "--size", f"{c.width_px}x{c.height_px}", "--quiet"])
    for (name, _h), path in sorted(site.mot.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        cli.main(["ingest", str(store), str(path), "--sensor", name, "--format", "mot", "--fps", str(site.fps),
                  "--start", site.start_iso, "--link", "--quiet"])
    return store, pd.concat(truth, ignore_index=True), chips or [], {"generate_cpu_s": t_gen, **site.summary}


def six_section(seed: int, hours: int, first_hour: int, people: float, vehicles: float) -> dict:
    """The six-camera site: identity and hand-offs by motion alone, then with the appearance term
    (chips drawn by the generator, stored, histograms per track)."""
    from iu_tracks.sim.chips import store_chips

    with tempfile.TemporaryDirectory(prefix="bench-worldlines-six-") as tmp:
        store, truth, chips, info = build_six_store(Path(tmp), seed, hours, first_hour, people, vehicles, True)
        con = connect(store)
        n_tracks, n_obs = con.execute("SELECT count(*), sum(n_obs) FROM tracks").fetchone()
        con.close()
        print(f"six-camera site: seed {seed}, {hours} h from {first_hour:02d}:00, {people:g} people and {vehicles:g} "
              f"vehicles a day, {info['movers']} movers appear, {truth['mover_id'].nunique()} seen; {n_tracks} tracks, "
              f"{n_obs} observations (generated in {info['generate_cpu_s']:.1f} s CPU)")
        alone = idf1(truth, pd.DataFrame({"track_id": [], "site_track_id": []}))
        print(f"  {'no association':<22} IDF1 {alone['idf1']:.3f} (every sensor track alone)")
        identity(store, truth, AssociationParams(max_gap_s=-2.0), "overlaps only")
        motion = identity(store, truth, AssociationParams(appearance_weight=0.0), "+ hand-offs (motion)")
        n_chips, t_chips = _cpu(lambda: store_chips(store, chips))
        print(f"  {n_chips} chips stored (one a second of track, {t_chips:.1f} s CPU)")
        app = identity(store, truth, AssociationParams(), "+ appearance")
        for label, r in (("motion alone", motion), ("with appearance", app)):
            print(f"  targets ({label}): IDF1 {r['idf1']:.3f} (>= 0.95), hand-off precision "
                  f"{r['handoff_precision']:.3f} (>= 0.95), recall {r['handoff_recall']:.3f} (>= 0.9) of "
                  f"{r['handoffs_truth']} truth hand-offs")
        return {"motion": motion, "appearance": app}


def synthetic(n_movers: int, rng: np.random.Generator) -> pd.DataFrame:
    """Per-second states of n_movers walkers over an hour, each seen by sensor a for 60 s and by
    sensor b for 60 s starting 30 s in (a 30 s overlap), 0.5 m noise."""
    t0 = rng.uniform(0, 3600, n_movers).astype(np.int64)
    x0, y0 = rng.uniform(-2000, 2000, (2, n_movers))
    ang = rng.uniform(0, 2 * np.pi, n_movers)
    vx, vy = 1.4 * np.cos(ang), 1.4 * np.sin(ang)
    parts = []
    for sensor, off in (("a", 0), ("b", 30)):
        k = np.arange(60)
        i = np.repeat(np.arange(n_movers), 60)
        s = t0[i] + off + np.tile(k, n_movers)
        dt = s - t0[i]
        parts.append(pd.DataFrame({
            "track": sensor + ":" + pd.Series(i).astype(str),
            "sensor": sensor, "cls": "person", "s": s,
            "x": x0[i] + vx[i] * dt + rng.normal(0, 0.5, len(i)), "y": y0[i] + vy[i] * dt + rng.normal(0, 0.5, len(i)),
            "vx": vx[i], "vy": vy[i], "cxx": 0.5, "cxy": 0.0, "cyy": 0.5}))
    return pd.concat(parts, ignore_index=True)


def scale_section(sizes: list[int]) -> None:
    rng = np.random.default_rng(0)
    print("scale: associate() on synthetic walkers, two sensors overlapping 30 s each")
    for n in sizes:
        sec = synthetic(n, rng)
        (mem, links), cpu = _cpu(lambda: associate(sec, AssociationParams()))
        ok = (links["track_a"].str[2:] == links["track_b"].str[2:]).mean() if len(links) else float("nan")
        print(f"  {2 * n:>7} tracks: {cpu:6.2f} s CPU, {1e3 * cpu / (2 * n):.3f} ms per track, "
              f"{len(links)} links ({ok:.3f} right)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--scale", default="1000,4000", help="synthetic mover counts (comma separated; empty: skip)")
    p.add_argument("--no-demo", action="store_true")
    p.add_argument("--no-blind", action="store_true", help="skip the site with a blind stretch between the views")
    p.add_argument("--six-hours", type=int, default=1, help="hours of the six-camera site (0: skip it)")
    p.add_argument("--six-from", type=int, default=8, help="first hour of the six-camera site (08: the morning peak)")
    p.add_argument("--six-people", type=float, default=2400.0, help="people a day on the six-camera site")
    p.add_argument("--six-vehicles", type=float, default=2000.0, help="vehicles a day on the six-camera site")
    args = p.parse_args(argv)
    print(f"load average: {open('/proc/loadavg').read().split()[:3]}")
    if not args.no_demo:
        demo_section(args.seed, args.minutes)
    if not args.no_blind:
        demo_section(args.seed, args.minutes, blind_cameras(), "blind-stretch site (bench cameras, views apart)")
    if args.six_hours > 0:
        six_section(args.seed, args.six_hours, args.six_from, args.six_people, args.six_vehicles)
    if args.scale:
        scale_section([int(x) for x in args.scale.split(",")])
    return 0


if __name__ == "__main__":
    sys.exit(main())

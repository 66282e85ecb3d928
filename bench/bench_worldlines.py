"""Cross-sensor association into site tracks (iu_tracks.site): identity against the generator's
truth on the demo's two-camera site, hand-off precision/recall, and its cost relative to extract.

Run: .venv/bin/python bench/bench_worldlines.py [--minutes 10] [--seed 0] [--scale 1000,4000]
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
        h = handoffs(con, truth, params.max_gap_s)
        n = con.execute("SELECT count(*), count(*) FILTER (WHERE n_members > 1) FROM site_tracks").fetchone()
    finally:
        con.close()
    print(f"  {label:<22} IDF1 {m['idf1']:.3f} (IDP {m['idp']:.3f}, IDR {m['idr']:.3f})  site tracks {n[0]} "
          f"({n[1]} multi)  hand-offs: precision {h['handoff_precision']:.3f} of {h['handoffs_found']}, "
          f"recall {h['handoff_recall']:.3f} of {h['handoffs_truth']}  [{cpu:.2f} s CPU]")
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
        _, t_extract = _cpu(lambda: run_extract(store, rules_path="sim"))
        alone = idf1(truth, pd.DataFrame({"track_id": [], "site_track_id": []}))
        print(f"  {'no association':<22} IDF1 {alone['idf1']:.3f} (every sensor track alone)")
        identity(store, truth, AssociationParams(max_gap_s=-2.0), "overlaps only")
        r = identity(store, truth, AssociationParams(), "overlaps + hand-offs")
        ratio = (t_extract + r["cpu_s"]) / t_extract
        print(f"  cost: extract {t_extract:.2f} s CPU, association {r['cpu_s']:.2f} s CPU: extract with association "
              f"{ratio:.2f}x extract without (target <= 1.3)")
        print(f"  targets: IDF1 {r['idf1']:.3f} (>= 0.95), hand-off precision {r['handoff_precision']:.3f} (>= 0.95), "
              f"recall {r['handoff_recall']:.3f} (>= 0.9) of {r['handoffs_truth']} truth hand-offs")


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
    args = p.parse_args(argv)
    print(f"load average: {open('/proc/loadavg').read().split()[:3]}")
    if not args.no_demo:
        demo_section(args.seed, args.minutes)
    if not args.no_blind:
        demo_section(args.seed, args.minutes, blind_cameras(), "blind-stretch site (bench cameras, views apart)")
    if args.scale:
        scale_section([int(x) for x in args.scale.split(",")])
    return 0


if __name__ == "__main__":
    sys.exit(main())

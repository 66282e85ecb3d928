"""Georegistration throughput against naive baselines measured in the same run.

Run: .venv/bin/python bench/bench_geo.py [--n 5000000]
Targets on the 2-core dev box: >= 5 M points/s image->ground through a homography and for
LVCS->WGS84; >= 1 M points/s for distorted frame-camera back-projection onto a plane; a cached
TransformGraph path costs no search.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from iu_tracks.geo import (  # noqa: E402
    FrameCamera,
    TransformGraph,
    crop_pyramid_to_image,
    geodetic_to_utm,
    homography,
    lvcs_to_geodetic,
)


def best_of(fn: Callable[[], object], repeat: int = 3) -> float:
    """Best wall time (s) of `repeat` calls."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def report(name: str, n: int, ours_s: float, base_s: float, base_name: str, target_mps: float | None) -> None:
    mps = n / ours_s / 1e6
    verdict = "" if target_mps is None else ("  [target %.1f M/s: %s]" % (target_mps, "met" if mps >= target_mps else "MISSED"))
    print(f"{name:<44} {mps:8.2f} M pts/s  vs {base_name}: {n / base_s / 1e6:8.2f} M pts/s  (x{base_s / ours_s:5.2f}){verdict}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=5_000_000, help="points per measurement")
    n = ap.parse_args().n
    rng = np.random.default_rng(0)
    print(f"iu_tracks.geo benchmark, {n:,} points, best of 3")

    # 1. homography image -> ground
    hm = np.array([[0.032529736503653, -0.000730604859308, -7.969749046103707],
                   [0.000883577230612, 0.026589331317173, -8.754694531864281],
                   [0.001039809003515, 0.000025010101498, 1.007920696981254]])  # UCY students03 H-old
    h = homography(hm)
    uv = rng.uniform([0, 0], [720, 576], (n, 2))

    def naive_h() -> np.ndarray:
        ph = np.c_[uv, np.ones(n)] @ hm.T
        return ph[:, :2] / ph[:, 2:3]

    np.testing.assert_allclose(h.apply(uv[:1000]), naive_h()[:1000], rtol=1e-12)
    report("homography image->ground", n, best_of(lambda: h.apply(uv)), best_of(naive_h), "naive numpy", 5.0)

    # 2. LVCS -> WGS84
    import pyproj

    lat0, lon0, h0 = 47.37, 8.54, 410.0
    t = lvcs_to_geodetic(lat0, lon0, h0)
    enu = rng.uniform([-5000, -5000, -50], [5000, 5000, 500], (n, 3))
    pipe = pyproj.Transformer.from_pipeline(
        f"+proj=pipeline +step +inv +proj=topocentric +ellps=WGS84 +lat_0={lat0} +lon_0={lon0} +h_0={h0} "
        "+step +inv +proj=cart +ellps=WGS84"
    )

    def pyproj_baseline() -> tuple:
        return pipe.transform(enu[:, 0], enu[:, 1], enu[:, 2])

    lon_p, lat_p, _ = pyproj_baseline()
    ours = t.apply(enu)
    err = max(np.abs(ours[:, 0] - lat_p).max(), np.abs(ours[:, 1] - lon_p).max())
    report("LVCS->WGS84 (closed form, numpy)", n, best_of(lambda: t.apply(enu)), best_of(pyproj_baseline), "pyproj topocentric", 5.0)
    print(f"{'':<44} max |ours - pyproj| = {err:.2e} deg")

    # 3. distorted frame-camera back-projection onto z = 0
    c = np.array([5.0, -60.0, 20.0])
    z = -c / np.linalg.norm(c)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    cam = FrameCamera.from_centre([[1000.0, 0, 640.0], [0, 1000.0, 360.0], [0, 0, 1.0]], np.vstack([x, np.cross(z, x), z]), c,
                                  [-0.25, 0.08, 0.001, -0.0005, -0.01], (1280, 720))
    m = min(n, 2_000_000)
    pix = rng.uniform([0, 360], [1280, 720], (m, 2))
    import cv2

    kk, dd, rr = np.array(cam.K), np.array(cam.dist), np.array(cam.R)

    def cv2_baseline() -> np.ndarray:
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-12)
        xy = cv2.undistortPoints(pix.reshape(-1, 1, 2), kk, dd, None, None, None, crit).reshape(-1, 2)
        d = np.c_[xy, np.ones(m)] @ rr
        lam = -c[2] / d[:, 2]
        return c + d * lam[:, None]

    np.testing.assert_allclose(cam.back_project_to_plane(pix[:1000]), cv2_baseline()[:1000], atol=1e-6)
    report("frame camera back-projection (distorted)", m, best_of(lambda: cam.back_project_to_plane(pix)), best_of(cv2_baseline),
           "cv2.undistortPoints", 1.0)

    # 4. graph: first path search vs cached look-ups
    g = TransformGraph([
        crop_pyramid_to_image((0.0, 0.0), 1, source="crop", target="image"),
        homography(hm, source="image", target="ground"),
        lvcs_to_geodetic(lat0, lon0, h0, source="lvcs"),
        geodetic_to_utm(32),
    ])
    t0 = time.perf_counter()
    g.path("crop", "ground")
    first = time.perf_counter() - t0
    before = g.searches
    reps = 100_000
    t0 = time.perf_counter()
    for _ in range(reps):
        g.path("crop", "ground")
    cached = (time.perf_counter() - t0) / reps
    print(f"{'graph path crop->ground':<44} first {first * 1e6:8.1f} us, cached {cached * 1e6:6.3f} us "
          f"(x{first / cached:,.0f}); searches during {reps:,} cached calls: {g.searches - before}")


if __name__ == "__main__":
    main()

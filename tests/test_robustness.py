"""Events on a tracker the rules were never tuned for (iu_tracks.sim.robust, not the demo's site),
through the real command line, scored strictly (bench/bench_robustness.py runs the whole grid):
the grid's corners on a small site of a held-out seed, each with a floor just under what was
measured (docs/linking.md)."""

from __future__ import annotations

import pytest

from iu_tracks.sim.robust import TrackerModel, make_site
from iu_tracks.sim.robust_run import identity, run_cli, score

SEED = 101  # a held-out seed of bench_robustness (the linker was tuned on 1-3)
CLEAN = TrackerModel(gap_s=0.0, dropout=0.0, noise_m=0.1, with_class=True)
TARGET = TrackerModel(gap_s=4.0, max_gaps=2, new_id=True, dropout=0.3, noise_m=0.3, with_class=True)
NO_CLASS = TrackerModel(gap_s=4.0, max_gaps=2, new_id=True, dropout=0.3, noise_m=0.3, with_class=False)
GAP8 = TrackerModel(gap_s=8.0, max_gaps=2, new_id=True, dropout=0.3, noise_m=0.3, with_class=False)
HZ5 = TrackerModel(gap_s=4.0, max_gaps=2, new_id=True, dropout=0.3, noise_m=0.3, with_class=True, fps=5.0)

# setting, floor on every type's F1, floors of the types measured lower, IDF1 floor
CORNERS = [
    pytest.param(CLEAN, 0.95, {}, 0.99, id="clean"),  # measured: every type 1.000, IDF1 1.000
    pytest.param(TARGET, 0.95, {}, 0.98, id="gap4-newids-drop30-0.3m-class"),  # 1.000, IDF1 1.000
    # no class column: every track is `unknown`, and the cars get the people's FOLLOW thresholds
    # (d_path 1.5 m, not 2.0); the FOLLOW that split there (0.857) holds through the follower's
    # data gap ([type2] hold_max_s): measured every type 1.000 (CONVOY too; its floor stays 0 as
    # CONVOY of unknown tracks is the composites' rule), IDF1 1.000
    pytest.param(NO_CLASS, 0.95, {"CONVOY": 0.0}, 0.98, id="gap4-newids-drop30-0.3m-noclass"),
    # 8 s gaps: a car is re-linked by its way and path (link.py travel_std_frac, link_path.py),
    # and its FOLLOW holds where it passes a hole in its leader's path ([type2] hold_max_s 20 s);
    # a walker lost 8 s is linked where no other candidate is near as likely (link_long.py): m:19's
    # three fragments are one track (IDF1 0.909 -> 0.935, ID switches 12 -> 8), and its gate ENTER,
    # which fell in a gap, is found, but its time, interpolated across the 8 s gap, is 2.5 s after
    # the truth's (strict scoring allows 2 s): one false alarm and one miss, ENTER 0.833
    pytest.param(GAP8, 0.85, {"ENTER": 0.8}, 0.9, id="gap8-newids-drop30-0.3m-noclass"),  # the rest 1.000
]


@pytest.mark.parametrize("tracker, floor, lower, idf1_floor", CORNERS)
def test_robustness_corner(tracker, floor, lower, idf1_floor, tmp_path):
    site = make_site(SEED, minutes=2.0, tracker=tracker, fps=tracker.fps)
    out = run_cli(site, tmp_path, link=True if tracker.with_class else None)
    rep = score(site, out)
    f1 = rep.per_type.set_index("type")["f1"]
    low = {t: round(v, 3) for t, v in f1.items() if t != "ALL" and v < lower.get(t, floor)}
    print(f"\n{tracker}: " + ", ".join(f"{t} {v:.3f}" for t, v in f1.items()))
    assert not low, (low, rep.format(20))
    assert identity(site, out["store"])["idf1"] >= idf1_floor


def test_robustness_at_5_hz(tmp_path):
    """The target setting at 5 Hz on held-out seed 103's 3-minute site. A car re-acquired for one
    frame between two gaps is a fragment with no velocity of its own: its chain is carried through
    it (link_carry.py); and a follower does not take its leader's leader while the leader is lost
    (follow._skips_a_leader). Before both: FOLLOW 0.286 here; measured every type 1.000."""
    site = make_site(103, minutes=3.0, tracker=HZ5, fps=HZ5.fps)
    out = run_cli(site, tmp_path, link=True)
    f1 = score(site, out).per_type.set_index("type")["f1"]
    print("\n5 Hz: " + ", ".join(f"{t} {v:.3f}" for t, v in f1.items()))
    assert (f1 >= 0.95).all(), f1.to_dict()

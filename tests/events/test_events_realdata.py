"""Real data: ETH / UCY groups (MEET / FOLLOW figures), BODS buses (STOP vs MovingPandas), VIRAT truth."""

from __future__ import annotations

import warnings
from datetime import timedelta

import pandas as pd
import pytest

import realdata as RD
from iu_tracks.events.engine import extract
from iu_tracks.events.evaluate import evaluate, read_virat_truth
from iu_tracks.events.rules import load_rules
from iu_tracks.resources import folder


def test_eth_ucy_group_pairs(shared_data):
    """Prints, per sequence, the share of annotated group pairs that get MEET / FOLLOW, and the
    share of co-existing non-group pairs that do (the false-positive rate).

    Groups mostly walk abreast, which by definition is neither MEET (both slow) nor FOLLOW
    (one behind the other on its path), so only standing groups (MEET) and groups in file
    (FOLLOW) are found; FOLLOW also fires for strangers walking in file on a pavement, which is
    following in the geometric sense. What must hold: standing together is rare among strangers.
    """
    fig = RD.group_figures()
    with pd.option_context("display.width", 250):
        print("\n" + fig.round(3).to_string(index=False))
    assert len(fig) == 4 and (fig["group_pairs"] > 0).all()
    assert (fig["group_MEET"] >= fig["other_MEET"]).all()
    assert (fig["other_MEET"] < 0.02).all()
    s3 = fig[fig["sequence"] == "students03"].iloc[0]
    assert s3["group_MEET"] > 10 * s3["other_MEET"]
    # floors and ceilings a little off the figures measured with events/default.toml (session 2:
    # group pairs with a MEET or FOLLOW eth 9 / 168, hotel 1 / 40, zara01 5 / 73, students03 99 / 174;
    # non-group pairs with one 0.034, 0.019, 0.083, 0.019): a change to the rules or the engine
    # that loses the groups found, or makes strangers meet, fails here
    by = fig.set_index("sequence")
    floor = {"eth": 7, "hotel": 1, "zara01": 4, "students03": 85}
    ceiling = {"eth": 0.05, "hotel": 0.03, "zara01": 0.11, "students03": 0.03}
    for seq in floor:
        assert by.loc[seq, "n_group_hit"] >= floor[seq], (seq, by.loc[seq, "n_group_hit"])
        assert by.loc[seq, "other_MEET|FOLLOW"] <= ceiling[seq], (seq, by.loc[seq, "other_MEET|FOLLOW"])


def test_bus_stops_against_movingpandas(shared_data):
    """STOP on BODS buses (a fix every ~30 s) against MovingPandas' TrajectoryStopDetector.

    MovingPandas: all fixes within a 20 m diameter for at least 60 s. Ours (events/gps-vehicles.toml):
    speed at most 0.6 m/s (until above 1.5 m/s) over a 90 s window for at least 60 s, grown over
    the fixes within 20 m. They disagree where a dwell barely reaches 60 s (three fixes ~32 s
    apart: one criterion passes, the other misses by a fix) and where a bus crawls in traffic
    (under 0.6 m/s but over 20 m in a minute: a stop for us, not for MovingPandas); and timing
    differs by up to a fix (~30 s), hence the IoU of 0.3. Measured here: F1 ~0.67 at IoU 0.3.
    """
    mpd = pytest.importorskip("movingpandas", reason="movingpandas is a test-only extra: pip install movingpandas")
    gpd = pytest.importorskip("geopandas")
    obs, tracks = RD.load_bus()
    ev = extract(obs, tracks, None, load_rules(folder("events") / "gps-vehicles.toml"))
    mine = ev[ev["type"] == "STOP"]
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for tid, g in obs.groupby("track_id"):
            t = pd.to_datetime(g["t_ns"].to_numpy(), utc=True).tz_localize(None)
            gdf = gpd.GeoDataFrame({"t": t}, geometry=gpd.points_from_xy(g["longitude"], g["latitude"]), crs="EPSG:4326")
            traj = mpd.Trajectory(gdf, traj_id=tid, t="t")
            for r in mpd.TrajectoryStopDetector(traj).get_stop_time_ranges(max_diameter=20,
                                                                          min_duration=timedelta(seconds=60)):
                rows.append(("STOP", pd.Timestamp(r.t_0).tz_localize("UTC").value,
                             pd.Timestamp(r.t_n).tz_localize("UTC").value, tid, None, None))
    theirs = pd.DataFrame(rows, columns=["type", "t_start_ns", "t_end_ns", "track_a", "track_b", "object"])
    rep = evaluate(mine, theirs, iou=0.3, point_tol_s=0.0)
    m = rep.metrics("STOP")
    print(f"\nBODS STOP: ours {m['n_pred']}, MovingPandas {m['n_truth']}, matched {m['tp']}: "
          f"precision {m['precision']:.2f}, recall {m['recall']:.2f}, F1 {m['f1']:.2f} (IoU 0.3)")
    assert m["n_truth"] >= 30 and m["f1"] >= 0.55


def test_virat_truth_reader(shared_data):
    """VIRAT mapping files: 6 entering and 8 exiting a facility across the 11 clips (SOURCE.md)."""
    ann = shared_data / "virat" / "annotations"
    frames = []
    for mp in sorted(ann.glob("*.mapping.txt")):
        clip = mp.name.split(".")[0]
        frames.append(read_virat_truth(mp, 23.976, RD.T0, clip, objects_file=ann / f"{clip}.viratdata.objects.txt"))
    truth = pd.concat(frames, ignore_index=True)
    counts = truth["type"].value_counts().to_dict()
    assert counts["ENTER"] == 6 and counts["EXIT"] == 8 and counts["VIRAT_CARRYING"] == 50
    assert (truth.loc[truth["type"].isin(["ENTER", "EXIT"]), "object"] == "facility").all()
    assert (truth["t_end_ns"] >= truth["t_start_ns"]).all()
    one = truth[truth["event_id"] == "VIRAT_S_010003_01_000111_000137:11"].iloc[0]
    assert one["type"] == "EXIT" and one["track_a"] == "VIRAT_S_010003_01_000111_000137:13"
    assert one["t_start_ns"] - RD.T0 == int(round(192 / 23.976 * 1e9))

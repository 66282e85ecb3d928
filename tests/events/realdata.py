"""Real data for the event engine: ETH / UCY pedestrians with annotated groups, BODS bus GPS.

Run as a script to print the figures: python tests/events/realdata.py
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from helpers import SHARED_DATA as DATA  # noqa: E402 - tests/helpers.py: one place for the path

NS = 1_000_000_000
T0 = 1_767_225_600 * NS

# sequence -> (obsmat, groups, video frames per second (frame numbers are video frames))
CROWDS = {
    "eth": (DATA / "eth-ewap/seq_eth/obsmat.txt", DATA / "eth-ewap/seq_eth/groups.txt", 15.0),
    "hotel": (DATA / "eth-ewap/seq_hotel/obsmat.txt", DATA / "eth-ewap/seq_hotel/groups.txt", 25.0),
    "zara01": (DATA / "ucy-crowds/zara01/obsmat.txt", DATA / "ucy-crowds/zara01/groups.txt", 25.0),
    "students03": (DATA / "ucy-crowds/students03/obsmat.txt", DATA / "ucy-crowds/students03/groups.txt", 25.0),
}


def load_obsmat(path: Path, fps: float, sensor: str):
    """obsmat (frame id x 0 y vx 0 vy, metres) -> (obs, tracks) as the engine takes them."""
    a = np.loadtxt(path)
    frame, pid, x, y = a[:, 0], a[:, 1].astype(int), a[:, 2], a[:, 4]
    t = T0 + np.round(frame / fps * 1e6).astype(np.int64) * 1000
    ids = np.array([f"{sensor}:{p:04d}" for p in pid], dtype=object)
    obs = pd.DataFrame({"track_id": ids, "t_ns": t, "x_m": x, "y_m": y})
    obs = obs.sort_values(["track_id", "t_ns"], kind="stable").drop_duplicates(["track_id", "t_ns"])
    obs = obs.reset_index(drop=True)
    g = obs.groupby("track_id")["t_ns"]
    tracks = pd.DataFrame({"track_id": g.min().index, "sensor": sensor, "class": "person",
                           "t_start_ns": g.min().to_numpy(), "t_end_ns": g.max().to_numpy()})
    return obs, tracks


def load_groups(path: Path, sensor: str, known: set) -> set:
    """Unordered pairs of track ids annotated as walking together."""
    lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    if len(lines[0]) == 1 and len(lines) > 1 and int(lines[0][0]) == len(lines) - 1:
        lines = lines[1:]  # students03 starts with the number of groups
    out = set()
    for ln in lines:
        ids = sorted({f"{sensor}:{int(float(v)):04d}" for v in ln} & known)
        out |= set(itertools.combinations(ids, 2))
    return out


def coexisting_pairs(tracks: pd.DataFrame, min_overlap_s: float) -> set:
    """Pairs of tracks that exist at the same time for at least min_overlap_s (test-side reference)."""
    t0 = tracks["t_start_ns"].to_numpy()
    t1 = tracks["t_end_ns"].to_numpy()
    ids = tracks["track_id"].to_numpy()
    ov = np.minimum(t1[:, None], t1[None, :]) - np.maximum(t0[:, None], t0[None, :])
    i, j = np.nonzero(np.triu(ov >= min_overlap_s * NS, 1))
    return {tuple(sorted((ids[a], ids[b]))) for a, b in zip(i, j)}


def group_figures(rules=None) -> pd.DataFrame:
    """Per sequence: group pairs with MEET / FOLLOW, and the rate on co-existing non-group pairs."""
    from iu_tracks.events.engine import extract
    from iu_tracks.events.rules import load_rules

    rules = rules or load_rules()
    rows = []
    for name, (obsmat, groups, fps) in CROWDS.items():
        obs, tracks = load_obsmat(obsmat, fps, name)
        ev = extract(obs, tracks, None, rules)
        pairs = load_groups(groups, name, set(tracks["track_id"]))
        co = coexisting_pairs(tracks, 4.0)
        grp = pairs & co
        non = co - pairs
        row = {"sequence": name, "tracks": len(tracks), "group_pairs": len(grp), "other_pairs": len(non)}
        for typ in ("MEET", "FOLLOW", "MEET|FOLLOW"):
            e = ev[ev["type"].isin(typ.split("|"))]
            hit = {tuple(sorted((a, b))) for a, b in zip(e["track_a"], e["track_b"])}
            row[f"group_{typ}"] = len(grp & hit) / max(1, len(grp))
            row[f"other_{typ}"] = len(non & hit) / max(1, len(non))
        row["n_group_hit"] = len(grp & hit)  # pairs with a MEET or a FOLLOW (the last typ)
        row["n_other_hit"] = len(non & hit)
        rows.append(row)
    return pd.DataFrame(rows)


# -- BODS Liverpool buses (GPS every ~24 s) -------------------------------------------------------

BUS = DATA / "bods-liverpool-bus/route14_outbound.csv"


def load_bus():
    """(obs, tracks, raw): one track per trip, positions in a local ENU frame (metres)."""
    from iu_tracks.geo import geodetic_to_lvcs

    raw = pd.read_csv(BUS)
    raw["t_ns"] = pd.to_datetime(raw["timestamp"], utc=True).dt.as_unit("ns").astype("int64")
    lat0, lon0 = float(raw["latitude"].mean()), float(raw["longitude"].mean())
    enu = geodetic_to_lvcs(lat0, lon0, 0.0).apply(
        np.column_stack([raw["latitude"].to_numpy(), raw["longitude"].to_numpy(), np.zeros(len(raw))]))
    raw["x_m"], raw["y_m"] = enu[:, 0], enu[:, 1]
    raw["track_id"] = "bus:" + raw["trip_id"].astype(str)
    obs = raw.sort_values(["track_id", "t_ns"], kind="stable").drop_duplicates(["track_id", "t_ns"])
    obs = obs[["track_id", "t_ns", "x_m", "y_m", "latitude", "longitude"]].reset_index(drop=True)
    g = obs.groupby("track_id")["t_ns"]
    tracks = pd.DataFrame({"track_id": g.min().index, "sensor": "bus", "class": "vehicle",
                           "t_start_ns": g.min().to_numpy(), "t_end_ns": g.max().to_numpy()})
    return obs, tracks


def main() -> int:
    pd.set_option("display.width", 200)
    print(group_figures().round(3).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    sys.exit(main())

"""The extract run's read of the observations: rows sorted by (linked track, time)."""

from __future__ import annotations

import numpy as np
import pytest

from iu_tracks.events.reads import _order, _sorted_by


@pytest.mark.parametrize("n_codes", [1, 7, 2000, 70000])
@pytest.mark.parametrize("t_sorted", [True, False])
def test_the_order_is_the_stable_sort_by_code_then_time(n_codes, t_sorted):
    rng = np.random.default_rng(n_codes)
    n = 5000
    t = rng.integers(0, 50, n).astype(np.int64) * 40_000_000  # equal times: the stable sort keeps their order
    if t_sorted:
        t = np.sort(t)
    code = rng.integers(0, n_codes, n).astype(np.int32)
    order = _order(code, t)
    assert np.array_equal(order, np.lexsort((t, code)))
    assert _sorted_by(code[order], t[order])


def test_one_row_and_none():
    assert list(_order(np.zeros(1, np.int32), np.zeros(1, np.int64))) == [0]
    assert list(_order(np.zeros(0, np.int32), np.zeros(0, np.int64))) == []


def test_sorted_by_tells_rows_out_of_order_after_the_first_ones():
    code = np.repeat(np.arange(3, dtype=np.int32), 3000)
    t = np.tile(np.arange(3000, dtype=np.int64), 3)
    assert _sorted_by(code, t)
    t[6000] = 5000  # (the first 4096 rows in order, the rest not)
    assert not _sorted_by(code, t)
    assert not _sorted_by(code[::-1].copy(), t)


@pytest.mark.parametrize("interleaved", [True, False])
def test_read_obs_is_the_linked_rows_with_a_position_by_track_then_time(interleaved):
    """read_obs against its definition, in pandas: rows of known tracks with x_m and y_m, fragments
    on their linked id, stably sorted by (linked id, time), the position the engine's (the smoothed
    one where finite, else the measured one); every value carried bit for bit."""
    import duckdb
    import pandas as pd

    from iu_tracks.events.reads import NEG, POS, read_obs

    rng = np.random.default_rng(3)
    n = 20_000
    frag = rng.integers(0, 60, n)
    frame = np.sort(rng.integers(0, 4000, n)) if interleaved else np.arange(n)
    if not interleaved:
        frag = np.sort(frag)
    obs = pd.DataFrame({"track_id": [f"cam:{k:02d}" for k in frag],
                        "t": pd.to_datetime(1.78e18 + frame * 40_000_000, utc=True).as_unit("us"),
                        "x_m": rng.normal(size=n), "y_m": rng.normal(size=n),
                        "x_smooth_m": rng.normal(size=n), "y_smooth_m": rng.normal(size=n)})
    obs.loc[rng.random(n) < 0.02, "x_m"] = None
    obs.loc[rng.random(n) < 0.02, "y_m"] = None
    obs.loc[rng.random(n) < 0.05, "x_smooth_m"] = None
    obs.loc[rng.random(n) < 0.02, "y_smooth_m"] = np.nan  # (stored as NaN, not NULL)
    obs.loc[rng.random(n) < 0.01, "x_smooth_m"] = -np.inf
    ids = [f"cam:{k:02d}" for k in range(58)]  # (fragments 58 and 59: no track)
    linked = [None if k % 3 or not interleaved else f"cam:{k + 1:02d}" for k in range(58)]  # (else: in order)
    tracks = pd.DataFrame({"track_id": ids, "linked_id": linked})
    con = duckdb.connect()
    con.execute("SET TimeZone = 'UTC'")
    con.register("_o", obs)
    con.register("_t", tracks)
    con.execute("CREATE TABLE observations AS SELECT * FROM _o")
    con.execute("CREATE TABLE tracks AS SELECT track_id, CAST(linked_id AS VARCHAR) AS linked_id FROM _t")
    got = read_obs(con, NEG, POS)
    lid = dict(zip(tracks["track_id"], tracks["linked_id"].fillna(tracks["track_id"])))
    want = obs[obs["track_id"].isin(lid) & obs["x_m"].notna() & obs["y_m"].notna()].copy()
    want["track_id"] = want["track_id"].map(lid)
    want["t_ns"] = want["t"].astype("int64") * 1000
    want = want.sort_values(["track_id", "t_ns"], kind="stable")
    for a in ("x", "y"):
        s = want[f"{a}_smooth_m"]
        want[f"{a}_m"] = s.where(np.isfinite(s.to_numpy(float)), want[f"{a}_m"])  # engine._position
    assert got["track_id"].tolist() == want["track_id"].tolist()
    assert list(got.columns) == ["track_id", "t_ns", "x_m", "y_m"]
    for c in ("t_ns", "x_m", "y_m"):
        a, b = got[c].to_numpy(), want[c].to_numpy()
        assert np.array_equal(a.view(np.int64), b.astype(a.dtype).view(np.int64)), c

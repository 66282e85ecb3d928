"""The replay's direct Parquet reads (replay/direct.py) against the SQL they stand in for.

A window's rows and the window scan read straight from the files must be what the SQL returns
on the same store: the same rows (as multisets), the same aggregates; where the files alone
cannot give the answer (deleted rows, rows inlined in the catalog) the reader must say so.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from iu_tracks.replay import source, write_replay
from iu_tracks.replay.direct import DirectObservations
from iu_tracks.store import Site, connect, init_store, writer

from test_replay import Recording, _scrambled_store
from test_replay_store import T0_NS, _insert, _tracks_sql


def _with_ground_tracker(path, n: int = 900):
    """A second sensor without frames or boxes (a ground tracker at 2 Hz, one file, time order),
    some positions missing, over the camera's span."""
    rng = np.random.default_rng(3)
    k = np.tile(np.arange(9), n // 9)
    i = np.repeat(np.arange(n // 9), 9)
    g = pd.DataFrame({"track_id": "gps:" + pd.Series(k).astype(str), "sensor": "gps",
                      "t_ns": T0_NS + i * 500_000_000 + k * 7_000_000, "x_m": rng.normal(0, 30, n), "y_m": rng.normal(0, 30, n),
                      "lat_deg": 48.1, "lon_deg": 11.5})
    g.loc[rng.random(n) < 0.05, "x_m"] = np.nan
    with writer(path, "test") as con:
        con.execute("INSERT INTO sensors VALUES ('gps', 'ground', NULL, NULL, NULL, now())")
        _insert(con, "observations", g.sort_values("t_ns"))
        _tracks_sql(con, g.assign(**{"class": "person"}))
    return g


def _rows(table: pa.Table) -> pd.DataFrame:
    """A window's rows as a frame in one canonical order (the reads promise no order)."""
    df = table.to_pandas()
    df["orphan_track"] = df["orphan_track"].fillna("")
    return df.sort_values(["t_ns", "code", "orphan_track", "x_m"], na_position="first").reset_index(drop=True)


@pytest.fixture(scope="module")
def two_sensor_store(tmp_path_factory):
    path = tmp_path_factory.mktemp("direct") / "store"
    _scrambled_store(path)  # camera rows in three shuffled files, one track missing from `tracks`
    _with_ground_tracker(path)
    return path


@pytest.mark.parametrize("by_catalog", [False, True], ids=["files-from-duckdb", "files-from-the-catalog"])
@pytest.mark.parametrize("sensors", [None, ("cam",), ("gps",)])
def test_windows_and_scan_equal_the_sql(two_sensor_store, sensors, by_catalog):
    con = connect(two_sensor_store)
    window, _ = source.resolve_window(con, None, None, sensors, None, None, 0.0)
    tracks = source.read_tracks(con, window, sensors)
    ids, _ = source.track_codes(tracks)
    direct = DirectObservations(con, sensors, ids, store=two_sensor_store if by_catalog else None)
    assert direct.ok
    sql_scan = source.scan_window(con, window, sensors)
    file_scan = source.scan_window(con, window, sensors, direct)
    key = [("sensor", "ascending"), ("b", "ascending")]
    assert file_scan.table.sort_by(key).equals(sql_scan.table.sort_by(key))
    assert file_scan.per_sensor() == sql_scan.per_sensor() and len(sql_scan.per_sensor()) == (2 if sensors is None else 1)
    mid = (window.start_ns + window.end_ns) // 2  # row groups cut by the window's edges: decoded, not footers
    part = source.Window(window.start_ns + (mid - window.start_ns) // 3, mid + 40_000_000)
    a, b = source.scan_window(con, part, sensors), source.scan_window(con, part, sensors, direct)
    assert b.table.sort_by(key).equals(a.table.sort_by(key))
    assert b.per_sensor() == a.per_sensor() and a.table.num_rows
    plan = sql_scan.plan(300)
    assert len(plan) >= 4
    n_orphans = 0
    for lo, hi, rows in plan:
        a = source.read_observations(con, lo, hi, sensors, 3.0, ids)
        b = direct.read(lo, hi, 3.0)
        assert a.num_rows == b.num_rows >= rows
        pd.testing.assert_frame_equal(_rows(a), _rows(b), check_dtype=False)
        n_orphans += b.column("code").null_count
    con.close()
    assert (n_orphans > 0) == (sensors != ("gps",)), "the camera's orphan track is read (by id and sensor)"


def test_deleted_or_inlined_rows_send_the_reads_to_sql(tmp_path):
    store = tmp_path / "s"
    _scrambled_store(store)
    files = "SELECT count(*) FROM ducklake_list_files('lake', 'observations')"
    con = connect(store)
    assert DirectObservations(con, None).ok
    n_files = con.execute(files).fetchone()[0]
    con.close()
    with writer(store, "test") as con:  # a handful of rows: DuckLake may keep them in its catalog
        _insert(con, "observations", pd.DataFrame({"track_id": ["cam:99"], "sensor": ["cam"], "t_ns": [T0_NS], "x_m": [1.0]}))
    con = connect(store)
    inlined = con.execute(files).fetchone()[0] == n_files
    assert DirectObservations(con, None).ok is not inlined
    con.close()
    with writer(store, "test") as con:
        con.execute("DELETE FROM observations WHERE track_id = 'cam:1'")
    con = connect(store)
    assert not DirectObservations(con, None).ok and not DirectObservations(con, None, store=store).ok
    con.close()
    s = write_replay(store, out=tmp_path / "r.rrd")
    assert s["observation_reads"] == "sql" and s["n_boxes"] == s["n_observations"] - 1  # the added row has no box


@pytest.fixture(scope="module")
def files_only_store(tmp_path_factory):
    """Observations and tracks in Parquet files only; the sensor and the site inlined in the catalog."""
    path = tmp_path_factory.mktemp("files-only") / "store"
    _scrambled_store(path)
    return path


@pytest.mark.parametrize("which", ["two_sensor_store", "files_only_store"])
def test_a_replay_by_files_is_the_replay_by_sql(which, request, tmp_path):
    """The same recording by files and by SQL; by files, neither store needs its DuckDB connection
    (the two-sensor store's tracks are partly inlined in the catalog, the other's are in a file)."""
    store = request.getfixturevalue(which)
    recs = {}
    for direct in (True, False):
        layout = tmp_path / f"l{direct}.toml"
        layout.write_text(f"[replay]\nwindow_rows = 500\ndirect_reads = {str(direct).lower()}\n")
        out = tmp_path / f"r{direct}.rrd"
        s = write_replay(store, out=out, layout=layout)
        assert s["observation_reads"] == ("parquet" if direct else "sql")
        assert s["store_opened"] == (not direct)
        recs[direct] = (s, Recording(out))
    (a, ra), (b, rb) = recs[True], recs[False]
    assert a["instances"] == b["instances"] and a["windows"] == b["windows"] >= 4
    for entity in a["instances"]:
        for comp in ("Boxes2D:centers", "Points2D:positions", "GeoPoints:positions", "LineStrips2D:strips"):
            ta, va = ra.rows(entity, comp)
            tb, vb = rb.rows(entity, comp)
            assert np.array_equal(ta, tb)
            assert [sorted(map(str, v)) for v in va] == [sorted(map(str, v)) for v in vb]


def _plan_by_bucket(b: list[int], n: list[int], lo_us: int, hi_us: int, bucket: int, max_rows: int) -> list:
    """The plan's rule written as one step per bucket: the reference the plan's searches must match.
    A window takes buckets until the next would overflow it (a quarter of max_rows for the first,
    max_rows after); the rest forms the last window once a quarter or one bucket is left."""
    left = [sum(n[i:]) for i in range(len(n))]
    quarter = max(1, max_rows // 4)
    out, lo_b, acc, tail = [], b[0], 0, False
    for i in range(len(b)):
        to_tail = not tail and acc > 0 and left[i] <= max(quarter, n[i])
        if acc and (to_tail or acc + n[i] > (max_rows if out else quarter)):
            out.append((lo_us + lo_b * bucket, lo_us + b[i] * bucket, acc))
            lo_b, acc, tail = b[i], 0, tail or to_tail
        acc += n[i]
    out.append((lo_us + lo_b * bucket, hi_us, acc))
    return out


@settings(max_examples=80, deadline=None)
@given(st.lists(st.integers(0, 400), min_size=1, max_size=60), st.integers(1, 500))
@example([1] * 60, 20)
@example([5, 0, 300, 1, 1, 1, 250], 40)
@example([1, 1], 8)
def test_plan_covers_the_window_in_bounded_windows(counts, max_rows):
    """Windows are contiguous, cover the window, cut only between buckets, hold every row once,
    and stay within max_rows unless one bucket alone is bigger; the first and last are small;
    and the cuts are the step-per-bucket rule's."""
    b = [i for i, c in enumerate(counts) if c]
    if not b:
        return
    n = [c for c in counts if c]
    window = source.Window(0, len(counts) * 10 * 1000)  # ns: buckets of 10 us
    table = pa.table({"sensor": ["s"] * len(b), "b": pa.array(b, pa.int64()), "n": pa.array(n, pa.int64())})
    plan = source.WindowScan(window, 10, table, None).plan(max_rows)  # the plan reads the counts only
    assert plan[0][0] == window.lo_us + b[0] * 10 and plan[-1][1] == window.hi_us
    assert all(p[1] == q[0] for p, q in zip(plan, plan[1:])) and all(p[0] < p[1] for p in plan)
    assert sum(p[2] for p in plan) == sum(n)
    per_bucket = dict(zip(b, n))
    for lo, hi, rows in plan:
        inside = [per_bucket[k] for k in b if lo <= window.lo_us + k * 10 < hi]
        assert rows == sum(inside)
        assert rows <= max_rows or len(inside) == 1
    quarter = max(1, max_rows // 4)
    if len(plan) > 1:
        for lo, hi, rows in (plan[0], plan[-1]):  # the pipeline fills and drains on small windows
            biggest = max(per_bucket[k] for k in b if lo <= window.lo_us + k * 10 < hi)
            assert rows <= max(quarter, biggest)
    assert plan == _plan_by_bucket(b, n, window.lo_us, window.hi_us, 10, max_rows)


def test_queries_from_cursors_run_one_at_a_time():
    """A query waits while another holds the replay's query lock, then runs and gives its result."""
    import threading

    import duckdb

    lock = threading.Lock()
    cur = source.OneAtATime(duckdb.connect(), lock).cursor()
    got = []
    lock.acquire()  # as if another cursor's query were running
    worker = threading.Thread(target=lambda: got.append(cur.execute("SELECT 42").fetchone()[0]))
    worker.start()
    worker.join(0.3)
    assert worker.is_alive() and not got, "the query ran while the lock was held"
    lock.release()
    worker.join(10)
    assert got == [42]


def _asof_by_hand(poses: pd.DataFrame, chips: pd.DataFrame) -> list[tuple]:
    """Per pose, its track's newest chip at or before it (the last one listed among equal times,
    as the stable sort keeps them); none: the pose is left out."""
    out = []
    for p in poses.itertuples(index=False):  # test reference only
        c = chips[(chips.track_id == p.track_id) & (chips.t_ns <= p.t_ns)]
        if len(c):
            last = c[c.t_ns == c.t_ns.max()].iloc[-1]
            out.append((p.track_id, p.t_ns, int(last.width_px), int(last.height_px)))
    return sorted(out)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 4), st.integers(0, 30)), max_size=25),
       st.lists(st.tuples(st.integers(0, 5), st.integers(0, 30), st.integers(1, 99)), max_size=25),
       st.sampled_from([1, 10**3, 2**57]))
@example([(0, 30)], [(0, 0, 5), (1, 0, 7)], 2**57)  # the latest pose and the next track's earliest chip: adjacent keys
@example([(0, 30)], [(0, 0, 5), (1, 0, 7)], 1)
def test_chip_sizes_as_of_each_pose(pose_keys, chip_keys, scale):
    """Each pose gets its own track's newest chip at or before it, or is left out; also where the
    times span too much for the direct key (scale 2**57: the rank fallback)."""
    poses = pd.DataFrame({"track_id": [f"cam:{k}" for k, _ in pose_keys], "t_ns": [t * scale for _, t in pose_keys]})
    chips = pd.DataFrame({"track_id": [f"cam:{k}" for k, _, _ in chip_keys], "t_ns": [t * scale for _, t, _ in chip_keys],
                          "width_px": [w for *_, w in chip_keys], "height_px": [2 * w for *_, w in chip_keys]})
    pt = pa.table({"track_id": pa.array(poses.track_id, pa.utf8()), "t_ns": pa.array(poses.t_ns, pa.int64())})
    ct = pa.table({"track_id": pa.array(chips.track_id, pa.utf8()), "t_ns": pa.array(chips.t_ns, pa.int64()),
                   "width_px": pa.array(chips.width_px, pa.int32()), "height_px": pa.array(chips.height_px, pa.int32())})
    got = source.chip_sizes_asof(pt, ct)
    assert got.schema.field("chip_width_px").type == pa.int32()
    rows = sorted(zip(got.column("track_id").to_pylist(), got.column("t_ns").to_pylist(),
                      got.column("chip_width_px").to_pylist(), got.column("chip_height_px").to_pylist()))
    assert rows == _asof_by_hand(poses, chips)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["cam", "gps", "uav"]), st.sampled_from(["car", "person", "unknown"]),
                          st.one_of(st.none(), st.integers(0, 10**12)), st.one_of(st.none(), st.integers(0, 10**12)),
                          st.one_of(st.none(), st.integers(0, 40))), min_size=1, max_size=30))
@example([("cam", "car", 0, 4_000_000_000, 101), ("cam", "car", 5, 5, 2), ("gps", "person", None, 9, 3)])
def test_sensor_classes_and_sample_intervals_are_the_pandas_reference(rows):
    """read_sensors' per-sensor classes and median sample interval (pyarrow / numpy) against the
    same reductions in pandas: classes as sorted unique (sensor, class) pairs, the interval as the
    median over tracks of more than one sample of (t_end - t_start) / (n_obs - 1), kept if > 0."""
    tracks = pa.table({"sensor": [r[0] for r in rows], "class": [r[1] for r in rows],
                       "t_start_ns": pa.array([r[2] for r in rows], pa.int64()),
                       "t_end_ns": pa.array([r[3] for r in rows], pa.int64()), "n_obs": pa.array([r[4] for r in rows], pa.int64())})
    df = tracks.to_pandas()
    want_classes: dict[str, list[str]] = {}
    for s, c in df[["sensor", "class"]].drop_duplicates().sort_values(["sensor", "class"]).itertuples(index=False):
        want_classes.setdefault(s, []).append(c)
    many = df[df["n_obs"] > 1]
    step = (many["t_end_ns"] - many["t_start_ns"]) / 1e9 / (many["n_obs"] - 1)
    want_interval = {s: float(m) for s, m in step.groupby(many["sensor"]).median().items() if m > 0}
    assert source._sensor_classes(tracks) == want_classes
    assert source._median_intervals(tracks) == pytest.approx(want_interval, rel=1e-12)


def _tracks_equal_the_sql(store, con) -> int:
    """direct.read_tracks against source.read_tracks' SQL over windows and sensor filters; the
    number of comparisons where the files answered."""
    from iu_tracks.replay import direct as D

    whole, _ = source.resolve_window(con, None, None, None, None, None, 0.0)
    third = (whole.end_ns - whole.start_ns) // 3
    answered = 0
    for window in (whole, source.Window(whole.start_ns + third, whole.start_ns + 2 * third),
                   source.Window(whole.end_ns + 1, whole.end_ns + 10**9)):
        for sensors in (None, ("cam",), ("gps",), ("nope",)):
            got = D.read_tracks(store, window.lo_us, window.hi_us, sensors)
            if got is not None:
                want = source.read_tracks(con, window, sensors)
                assert got.equals(want), (window, sensors)
                answered += 1
    return answered


def test_tracks_read_without_sql_are_the_sql_and_defer_to_it(tmp_path):
    """The tracks overlapping a window, read from the tracks' Parquet files minus their delete
    files' positions plus the rows inlined in the catalog (store.files.read_table), are read_tracks'
    SQL answer (rows, order, types): tracks in one file, after a DELETE (a delete file), after an
    UPDATE (a delete file and the new row inlined, its timestamps as the catalog's text), with rows
    inlined beside a file. Rows inlined under two schema versions are left to SQL (None)."""
    from iu_tracks.replay import direct as D

    store = tmp_path / "s"
    init_store(store, Site(48.1, 11.5, 500.0))
    rng = np.random.default_rng(5)
    n = 14  # one Parquet file (DuckLake inlines up to 10 rows), with a null class and a track without times
    t0 = T0_NS + rng.integers(0, 8 * 10**9, n) // 1000 * 1000
    tracks = pd.DataFrame({"track_id": [f"{'cam' if i % 3 else 'gps'}:{i}" for i in range(n)],
                           "sensor": ["cam" if i % 3 else "gps" for i in range(n)],
                           "class": [None if i == 4 else ("car", "person")[i % 2] for i in range(n)],
                           "t_start_ns": t0, "t_end_ns": t0 + rng.integers(0, 4 * 10**9, n) // 1000 * 1000,
                           "n_obs": rng.integers(1, 300, n), "x_min_m": rng.normal(0, 9, n), "x_max_m": rng.normal(20, 9, n),
                           "y_min_m": rng.normal(0, 9, n), "y_max_m": np.where(np.arange(n) == 7, np.nan, rng.normal(20, 9, n))})
    tracks.loc[9, ["t_start_ns", "t_end_ns"]] = None
    with writer(store, "test") as con:
        con.execute("INSERT INTO observations (track_id, sensor, t) VALUES ('cam:1', 'cam', make_timestamptz(?)), "
                    "('cam:1', 'cam', make_timestamptz(?))", [T0_NS // 1000, (T0_NS + 12 * 10**9) // 1000])
        _insert(con, "tracks", tracks.astype({"t_start_ns": "Int64", "t_end_ns": "Int64"}))
    con = connect(store)
    assert _tracks_equal_the_sql(store, con) == 12
    got = D.read_tracks(store, 0, 2**61, None)
    assert got.num_rows == n - 1 and "unknown" in got.column("class").to_pylist()  # the untimed track overlaps nothing
    con.close()
    with writer(store, "test") as con:
        con.execute("UPDATE tracks SET class = NULL, t_end = t_end + INTERVAL 1 SECOND WHERE track_id = 'cam:2'")
        con.execute("DELETE FROM tracks WHERE track_id = 'cam:5'")
    con = connect(store)
    assert _tracks_equal_the_sql(store, con) == 12
    assert D.read_tracks(store, 0, 2**61, None).num_rows == n - 2
    con.close()
    store2 = tmp_path / "s2"
    _scrambled_store(store2)
    _with_ground_tracker(store2)  # 9 more tracks, inlined in the catalog beside the camera's file
    con = connect(store2)
    assert _tracks_equal_the_sql(store2, con) == 12
    con.close()
    with writer(store2, "test") as con:
        con.execute("ALTER TABLE tracks ADD COLUMN note VARCHAR")
        con.execute("INSERT INTO tracks (track_id, sensor, t_start, t_end, n_obs) VALUES ('cam:77', 'cam', now(), now(), 1)")
    assert D.read_tracks(store2, 0, 2**61, None) is None  # inlined rows of two schema versions
    con = connect(store2)
    w = source.Window(0, 2**62)
    assert source.read_tracks(con, w, None, store=store2).equals(source.read_tracks(con, w, None))
    con.close()


_NAMES = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), min_size=1, max_size=12)


@settings(max_examples=12, deadline=None)
@given(st.lists(st.tuples(_NAMES, st.one_of(st.none(), _NAMES),
                          st.one_of(st.none(), st.dictionaries(_NAMES, st.floats(allow_nan=False) | st.integers(-10**15, 10**15), max_size=3)),
                          st.one_of(st.none(), st.integers(0, 2**31 - 1)), st.one_of(st.none(), st.integers(0, 2**31 - 1))),
                min_size=1, max_size=8, unique_by=lambda r: r[0]),
       st.floats(-90, 90), st.floats(-180, 180), st.floats(-500, 9000), st.integers(0, 7))
@example([("o'brien", "cam'era", {"k": "v'"}, 1280, None)], 48.137, 11.575, 519.0, 0)
def test_sensor_and_site_rows_from_the_catalog_are_the_sql(tmp_path_factory, rows, lat, lon, h, drop):
    """The sensors' rows and the site read without SQL from the catalog's inlined rows
    (store.files.read_table) are the SQL's: text (quotes, any Unicode), JSON text, integers,
    nulls, doubles from their stored text; a deleted row is gone from both."""
    import json

    from iu_tracks.store.files import read_table

    store = tmp_path_factory.mktemp("inlined") / "s"
    init_store(store, Site(lat, lon, h))
    with writer(store, "test") as con:
        for name, kind, model, w, hh in rows:
            con.execute("INSERT INTO sensors VALUES (?, ?, ?, ?, ?, now())",
                        [name, kind, None if model is None else json.dumps(model), w, hh])
        con.execute("DELETE FROM sensors WHERE name = ?", [rows[drop % len(rows)][0]])
    con = connect(store)
    want = source.read_sensor_rows(con, None)
    assert source.read_sensor_rows(con, None, store) == want and len(want) == len(rows) - 1
    some = [rows[0][0], "not-a-sensor"]
    assert source.read_sensor_rows(con, some, store) == source.read_sensor_rows(con, some)
    assert source.read_site(con, store) == source.read_site(con) == (lat, lon, h)
    assert read_table(store, "sites", ["lat0_deg", "lon0_deg", "h0_m"]).to_pylist() == [
        {"lat0_deg": lat, "lon0_deg": lon, "h0_m": h}]
    con.close()


def test_sensor_rows_in_a_file_are_the_sql_and_unknown_columns_are_left_to_it(tmp_path):
    """30 sensors: past DuckLake's inlining limit, a Parquet file, read from it as the SQL reads
    them; a column the table has not, or a directory that is not a store: None (SQL answers)."""
    from iu_tracks.store.files import read_table

    store = tmp_path / "s"
    init_store(store, Site(48.0, 11.0, 500.0))
    cols = ["name", "kind", "model_json", "image_width_px", "image_height_px"]
    with writer(store, "test") as con:
        con.execute("INSERT INTO sensors SELECT 's' || i, 'ground', NULL, NULL, NULL, now() FROM range(30) r(i)")
    con = connect(store)
    assert source.read_sensor_rows(con, None, store) == source.read_sensor_rows(con, None) and len(source.read_sensor_rows(con, None)) == 30
    con.close()
    assert read_table(store, "sensors", ["name", "no_such_column"]) is None
    assert read_table(tmp_path / "not-a-store", "sensors", cols) is None
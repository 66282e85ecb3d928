"""The store and the command-line contract: init, sensor add, objects import, ingest, events, exit codes."""

from __future__ import annotations

import json

import pytest

from iu_tracks.errors import LockedError, StoreError
from iu_tracks.store import TABLES, WriterLock, connect, writer

from helpers import run_cli


def test_init_makes_every_contract_table(store):
    con = connect(store)
    tables = {r[0] for r in con.execute("SHOW TABLES").fetchall()}
    assert set(TABLES) <= tables
    contract = {
        "tracks": "track_id sensor class t_start t_end n_obs",
        "observations": "track_id t frame u_px v_px box_left_px box_top_px box_width_px box_height_px "
                        "x_m y_m z_m lat_deg lon_deg h_m speed_mps heading_deg",
        "objects": "name kind geometry geojson",
        "events": "event_id type t_start t_end track_a track_b object members attrs run_id",
        "runs": "run_id kind started finished window_start window_end rules status",
    }
    for table, cols in contract.items():
        have = {r[0] for r in con.execute(f"DESCRIBE {table}").fetchall()}
        assert set(cols.split()) <= have, (table, set(cols.split()) - have)
    assert con.execute("SELECT data_type FROM information_schema.columns WHERE table_name='observations' "
                       "AND column_name='t'").fetchone()[0] == "TIMESTAMP WITH TIME ZONE"
    assert con.execute("SELECT lat0_deg, lon0_deg, h0_m FROM sites").fetchone() == (49.8728, 8.6512, 150.0)


def test_init_refuses_an_existing_store_and_a_bad_origin(store, tmp_path):
    p = run_cli("init", store, "--origin", "1,2,3")
    assert p.returncode == 1 and "already an iu-tracks store" in p.stderr
    p = run_cli("init", tmp_path / "x", "--origin", "91,2,3")
    assert p.returncode == 2 and "latitude" in p.stderr
    p = run_cli("init", tmp_path / "y", "--origin", "north")
    assert p.returncode == 2 and "LAT,LON,H" in p.stderr


def test_init_takes_a_southern_western_origin_as_written(tmp_path):
    """`--origin -33.86,-151.21,10` (a value starting with '-'), not only `--origin=-33.86,...`."""
    p = run_cli("init", tmp_path / "s", "--origin", "-33.86,-151.21,-10")
    assert p.returncode == 0, p.stderr
    con = connect(tmp_path / "s")
    assert con.execute("SELECT lat0_deg, lon0_deg, h0_m FROM sites").fetchone() == (-33.86, -151.21, -10.0)
    con.close()


def test_not_a_store_is_a_clear_error(tmp_path):
    with pytest.raises(StoreError, match="not an iu-tracks store"):
        connect(tmp_path)
    p = run_cli("events", tmp_path, "--format", "csv", "-o", tmp_path / "e.csv")
    assert p.returncode == 1 and "not an iu-tracks store" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("command", ["init", "sensor", "objects", "ingest", "events", "extract", "sql", "demo"])
def test_every_command_has_help_with_an_example(command):
    p = run_cli(command, "--help", check=0)
    assert "Example" in p.stdout and "iu-tracks " in p.stdout


def test_usage_errors_exit_2(store):
    assert run_cli().returncode == 2
    assert run_cli("nonsense").returncode == 2
    p = run_cli("ingest", store, "x.txt", "--sensor", "cam")  # --format missing
    assert p.returncode == 2 and "--format" in p.stderr
    for cmd in (("events", store, "--format", "csv"), ("sql", store, "SELECT 1", "--format", "csv")):  # -o a folder, as other bad -o
        p = run_cli(*cmd, "-o", store.parent)
        assert p.returncode == 2 and "that is a folder; give a file name in it" in p.stderr, p.stderr


def test_ingest_names_a_directory_or_a_missing_file_as_typed(store):
    """The path as the user typed it (the tests run in the repo: `docs` is a folder there)."""
    p = run_cli("ingest", store, "docs", "--sensor", "cam", "--format", "mot", "--fps", "10",
                "--start", "2026-06-01T14:00:00Z", check=2)
    assert "error: input file docs is a directory; give a file" in p.stderr, p.stderr
    p = run_cli("ingest", store, "docs/none.txt", "--sensor", "cam", "--format", "mot", check=2)
    assert "error: input file docs/none.txt does not exist" in p.stderr, p.stderr


def test_second_writer_fails_at_once_naming_the_holder(store):
    with WriterLock(store, "iu-tracks ingest held-by-test"):
        with pytest.raises(LockedError, match=r"pid \d+ \(iu-tracks ingest held-by-test\) since 20"):
            with writer(store, "second"):
                pass
        p = run_cli("sensor", "add", store, "cam2", "--homography", store.parent / "H.txt")
        assert p.returncode == 1 and "held-by-test" in p.stderr
    # readers never wait on the lock
    with WriterLock(store, "holder"):
        assert connect(store).execute("SELECT count(*) FROM sensors").fetchone()[0] == 1


def test_a_failed_write_rolls_back(store):
    before = connect(store).execute("SELECT count(*) FROM runs").fetchone()[0]
    with pytest.raises(RuntimeError):
        with writer(store, "test") as con:
            con.execute("INSERT INTO runs (run_id, kind) VALUES ('r', 'test')")
            raise RuntimeError("boom")
    assert connect(store).execute("SELECT count(*) FROM runs").fetchone()[0] == before


def test_sensor_add_rejects_a_singular_homography(store, tmp_path):
    h = tmp_path / "bad.txt"
    h.write_text("1 2 3\n2 4 6\n0 0 1\n")
    p = run_cli("sensor", "add", store, "cam9", "--homography", h)
    assert p.returncode == 1 and "singular" in p.stderr.lower()
    h.write_text("1 2\n3 4\n")
    p = run_cli("sensor", "add", store, "cam9", "--homography", h)
    assert p.returncode == 1 and "expected 3 numbers per row" in p.stderr


def test_objects_import_converts_lon_lat_to_lvcs(store, tmp_path):
    # a 0.001 deg square north-east of the origin: ~72 m east by ~111 m north at 49.87 N
    lat0, lon0 = 49.8728, 8.6512
    ring = [[lon0, lat0], [lon0 + 0.001, lat0], [lon0 + 0.001, lat0 + 0.001], [lon0, lat0 + 0.001], [lon0, lat0]]
    fc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"name": "lot", "kind": "parking"},
         "geometry": {"type": "Polygon", "coordinates": [ring]}},
        {"type": "Feature", "properties": {"name": "gate"},
         "geometry": {"type": "Point", "coordinates": [lon0, lat0]}},
    ]}
    f = tmp_path / "site.geojson"
    f.write_text(json.dumps(fc))
    run_cli("objects", "import", store, f, check=0)
    con = connect(store)
    rows = dict(con.execute("SELECT name, kind FROM objects").fetchall())
    assert rows == {"lot": "parking", "gate": "point"}
    xmin, ymin, xmax, ymax, area = con.execute(
        "SELECT ST_XMin(geometry), ST_YMin(geometry), ST_XMax(geometry), ST_YMax(geometry), ST_Area(geometry) "
        "FROM objects WHERE name = 'lot'").fetchone()
    assert abs(xmin) < 1e-6 and abs(ymin) < 1e-6
    # metres per degree at this latitude (WGS84): east 111320*cos(lat)... checked to 0.5 %
    assert xmax == pytest.approx(71.8, rel=5e-3) and ymax == pytest.approx(111.2, rel=5e-3)
    assert con.execute("SELECT ST_X(geometry_wgs84) FROM objects WHERE name='gate'").fetchone()[0] == pytest.approx(lon0)
    # re-import replaces by name, it does not duplicate
    run_cli("objects", "import", store, f, check=0)
    assert connect(store).execute("SELECT count(*) FROM objects").fetchone()[0] == 2


@pytest.mark.parametrize("mutate, message", [
    (lambda fc: fc["features"][0]["properties"].pop("name"), "property 'name'"),
    (lambda fc: fc["features"][1]["properties"].update(name="a"), "unique"),
    (lambda fc: fc["features"][0]["geometry"].update(coordinates=[49.0, 200.0]), "lon, lat"),
    (lambda fc: fc.update(type="Topology"), "FeatureCollection"),
])
def test_objects_import_bad_geojson_is_a_clear_error(store, tmp_path, mutate, message):
    fc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"name": "a"}, "geometry": {"type": "Point", "coordinates": [8.65, 49.87]}},
        {"type": "Feature", "properties": {"name": "b"}, "geometry": {"type": "Point", "coordinates": [8.65, 49.87]}},
    ]}
    mutate(fc)
    f = tmp_path / "bad.geojson"
    f.write_text(json.dumps(fc))
    p = run_cli("objects", "import", store, f)
    assert p.returncode == 1 and message in p.stderr, p.stderr
    assert connect(store).execute("SELECT count(*) FROM objects").fetchone()[0] == 0


def test_compact_merges_small_commits_and_keeps_every_row(store):
    """Many small commits (some inlined in the catalog, some a Parquet file each): `compact`
    rewrites them as one file (an ordinary commit) and expires the old snapshots; every row is
    still there, and the files no snapshot uses are deleted."""
    from iu_tracks.commands.compact import file_count

    for k in range(8):
        with writer(store, "test") as con:
            n = 1 if k % 2 else 2000  # 1 row: inlined; 2000: a file
            con.execute("INSERT INTO observations BY NAME SELECT 'cam:' || (i % 7) AS track_id, "
                        "TIMESTAMPTZ '2026-06-01 14:00:00+00' + to_microseconds(i * 1000 + ?) AS t, i * 0.5 AS x_m "
                        "FROM range(?) r(i)", [k, n])
    q = "SELECT count(*), sum(x_m), count(DISTINCT track_id) FROM observations"
    want = connect(store).execute(q).fetchone()
    before = file_count(store)
    snaps = connect(store).execute("SELECT count(*) FROM lake.snapshots()").fetchone()[0]
    run_cli("compact", store, "--keep-snapshots", "0", "--grace-hours", "0", check=0)
    assert connect(store).execute(q).fetchone() == want == (4 * 2000 + 4, want[1], 7)
    assert file_count(store) < before
    assert connect(store).execute("SELECT count(*) FROM lake.snapshots()").fetchone()[0] < snaps
    assert len(list((store / "data").rglob("*.parquet"))) == file_count(store)  # merged-away files deleted


def test_an_unknown_option_is_named_by_its_command(tmp_path):
    p = run_cli("status", tmp_path / "s", "--sensor", "nope", check=2)
    assert p.stderr.splitlines()[-1] == "iu-tracks status: error: unrecognized arguments: --sensor nope", p.stderr
    assert p.stderr.startswith("usage: iu-tracks status ")

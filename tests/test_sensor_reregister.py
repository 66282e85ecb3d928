"""`sensor add` over a sensor with observations: refused, or with --reregister every stored image
point goes through the new model in one commit, giving the rows an ingest through that model gives."""

from __future__ import annotations

import numpy as np
import pytest

from iu_tracks.cli import main
from iu_tracks.store import connect

H1 = "0.05 0 -10\n0 0.05 -5\n0 0 1\n"
H2 = "0.04 0.002 -8\n-0.001 0.06 -6\n0 0.0001 1\n"
COLS = ("x_m", "y_m", "z_m", "lat_deg", "lon_deg", "h_m", "x_smooth_m", "y_smooth_m", "vx_mps", "vy_mps", "speed_mps")


def _store(tmp_path, name: str, h: str, mot) -> object:
    s = tmp_path / name
    assert main(["init", s, "--origin", "49.8728,8.6512,150"]) == 0
    (tmp_path / f"{name}.txt").write_text(h)
    assert main(["sensor", "add", s, "cam", "--homography", tmp_path / f"{name}.txt", "--size", "640x480"]) == 0
    assert main(["ingest", s, mot, "--sensor", "cam", "--format", "mot", "--fps", "10",
                 "--start", "2026-01-01T00:00:00Z"]) == 0
    return s


def _rows(store, sql: str):
    con = connect(store)
    try:
        return con.execute(sql).to_arrow_table().to_pandas()
    finally:
        con.close()


@pytest.fixture
def mot(tmp_path):
    rng = np.random.default_rng(3)
    lines = [f"{f},{i},{100 + 3 * f + 40 * i + rng.normal():.2f},{200 + 2 * f + rng.normal():.2f},30,60,1,-1,-1,-1"
             for f in range(1, 41) for i in range(1, 4)]
    p = tmp_path / "mot.txt"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_replacing_a_sensor_with_observations_is_refused_then_reregistered(tmp_path, mot, capsys):
    s = _store(tmp_path, "a", H1, mot)
    fresh = _store(tmp_path, "b", H2, mot)  # the same file ingested through the new model
    before = _rows(s, "SELECT * FROM observations ORDER BY track_id, t")
    (tmp_path / "new.txt").write_text(H2)
    add = ["sensor", "add", s, "cam", "--homography", tmp_path / "new.txt", "--size", "640x480"]
    assert main(add) == 2
    err = capsys.readouterr().err
    assert "has 120 observations" in err and "--reregister" in err
    assert _rows(s, "SELECT * FROM observations ORDER BY track_id, t").equals(before)  # nothing changed
    assert main(add + ["--reregister"]) == 0
    got = _rows(s, "SELECT * FROM observations ORDER BY track_id, t")
    want = _rows(fresh, "SELECT * FROM observations ORDER BY track_id, t")
    assert len(got) == len(want) == 120
    for c in COLS:
        np.testing.assert_allclose(got[c], want[c], rtol=1e-9, atol=1e-9, err_msg=c)
    for c in ("x_m", "y_m", "x_smooth_m", "y_smooth_m"):
        assert (got[c] - before[c]).abs().max() > 1.0, c  # the rows moved
    tr = "SELECT track_id, x_min_m, x_max_m, y_min_m, y_max_m FROM tracks ORDER BY track_id"
    np.testing.assert_allclose(_rows(s, tr).iloc[:, 1:], _rows(fresh, tr).iloc[:, 1:], rtol=1e-9)
    assert _rows(s, "SELECT count(*) AS n FROM runs WHERE kind = 'sensor'")["n"][0] == 1


def test_reregister_is_all_or_nothing(tmp_path, mot, capsys):
    s = _store(tmp_path, "a", H1, mot)
    before = _rows(s, "SELECT * FROM observations ORDER BY track_id, t")
    model_before = _rows(s, "SELECT model_json FROM sensors")
    # a horizon at v = 250 px: the boxes' feet (v = 260..340) are behind it
    (tmp_path / "sky.txt").write_text("0.05 0 -10\n0 0.05 -5\n0 -0.004 1\n")
    assert main(["sensor", "add", s, "cam", "--homography", tmp_path / "sky.txt", "--front-px", "10,10",
                 "--reregister"]) == 1
    assert "off the ground" in capsys.readouterr().err
    assert _rows(s, "SELECT * FROM observations ORDER BY track_id, t").equals(before)
    assert _rows(s, "SELECT model_json FROM sensors").equals(model_before)


@pytest.mark.parametrize("size", ["0x0", "-640x480", "640x0", "640"])
def test_size_must_be_positive(tmp_path, size, capsys):
    s = tmp_path / "s"
    assert main(["init", s, "--origin", "49.8728,8.6512,150"]) == 0
    (tmp_path / "h.txt").write_text(H1)
    assert main(["sensor", "add", s, "cam", "--homography", tmp_path / "h.txt", f"--size={size}"]) == 2
    assert "--size" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["..", "a..b", "cam\n1", "x" * 5000, "cam/1", "cam:1", "", " cam", ".hidden", "x;y"])
def test_hostile_sensor_names_are_refused(tmp_path, name, capsys):
    s = tmp_path / "s"
    assert main(["init", s, "--origin", "49.8728,8.6512,150"]) == 0
    (tmp_path / "h.txt").write_text(H1)
    assert main(["sensor", "add", s, name, "--homography", tmp_path / "h.txt"]) == 1
    err = capsys.readouterr().err
    assert "sensor name" in err and "Traceback" not in err and len(err) < 400

"""The ingest's two-core pipeline gives the answers of the plain sequential one: Parquet batches
written while the smoother runs, linking while the last files are encoded, the sensor model in
two halves, integer frame columns from the fast parse path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iu_tracks import geo
from iu_tracks.ingest import fields, georegister, motion, pipeline, read_mot, readers, write
from iu_tracks.ingest.pipeline import ingest_file
from iu_tracks.ingest.readers import MotReader, ReadOptions
from iu_tracks.store import CATALOG, Site, connect, init_store, writer

START_NS = 1780322400 * 10**9
OPTS = ReadOptions(fps=25.0, start_ns=START_NS)


def mot_file(path: Path, n_tracks: int = 60, length: int = 80, seed: int = 0) -> Path:
    """Tracks of `length` frames at random starts, sorted by frame (as MOT files are)."""
    rng = np.random.default_rng(seed)
    start = rng.integers(1, 400, n_tracks)
    frame = (start[:, None] + np.arange(length)[None, :]).ravel()
    ident = np.repeat(np.arange(1, n_tracks + 1), length)
    k = np.tile(np.arange(length), n_tracks)
    left = np.round(np.repeat(rng.uniform(0, 1800, n_tracks), length) + np.repeat(rng.normal(0, 2, n_tracks), length) * k
                    + rng.normal(0, 0.5, k.size), 2)
    top = np.round(np.repeat(rng.uniform(0, 1000, n_tracks), length) + rng.normal(0, 0.5, k.size), 2)
    order = np.lexsort((ident, frame))
    n = order.size
    cols = {"frame": frame[order], "id": ident[order], "l": left[order], "t": top[order], "w": np.full(n, 40.0),
            "h": np.full(n, 90.0), "c": np.ones(n, np.int64), "x": -np.ones(n, np.int64), "y": -np.ones(n, np.int64),
            "z": -np.ones(n, np.int64)}
    pacsv.write_csv(pa.table(cols), path, write_options=pacsv.WriteOptions(include_header=False, quoting_style="none"))
    return path


def new_store(path: Path) -> Path:
    init_store(path, Site(49.8728, 8.6512, 150.0))
    d = geo.HomographySensor.from_matrix(np.diag([0.01, 0.01, 1.0])).to_dict()
    with writer(path, "test") as con:
        con.execute("INSERT INTO sensors VALUES ('cam', 'homography', ?, 1920, 1080, now())", [json.dumps(d)])
    return path


def stored(store: Path) -> tuple[pa.Table, pa.Table, int]:
    con = connect(store)
    obs = con.execute("SELECT * EXCLUDE (ingest_id) FROM observations ORDER BY track_id, t").to_arrow_table()
    tracks = con.execute("SELECT * EXCLUDE (ingest_id) FROM tracks ORDER BY track_id").to_arrow_table()
    files = con.execute(f"SELECT count(*) FROM ducklake_list_files('{CATALOG}', 'observations')").fetchone()[0]
    con.close()
    return obs, tracks, files


def test_overlapped_writes_store_what_a_sequential_ingest_stores(tmp_path, monkeypatch):
    """Small smoother chunks and write batches, so that batches go out while the smoother runs
    (from its track order, gathered back to time order): the stored rows, tracks and links equal
    an ingest that queues every batch only once the smoother is done; the motion columns are the
    smoother's on each whole track."""
    mot = mot_file(tmp_path / "cam.txt")
    monkeypatch.setattr(motion, "CHUNK_ROWS", 400)
    monkeypatch.setattr(write, "WRITE_BATCH_ROWS", 500)
    real_smoothed = pipeline.ObservationWriter.smoothed
    queued = []

    def at_the_end(self, code):  # the sequential reference: nothing is written before the end
        if code >= len(self.obs.names):
            real_smoothed(self, code)
    monkeypatch.setattr(pipeline.ObservationWriter, "smoothed", at_the_end)
    base = new_store(tmp_path / "sequential")
    r1 = ingest_file(base, mot, "cam", "mot", OPTS, link=True)

    def spy(self, code):
        before = self.next
        real_smoothed(self, code)
        queued.append((code, self.next - before))
    monkeypatch.setattr(pipeline.ObservationWriter, "smoothed", spy)
    many = new_store(tmp_path / "overlapped")
    r2 = ingest_file(many, mot, "cam", "mot", OPTS, link=True)
    n = r1.n_written
    assert n == r2.n_written == 60 * 80 and r1.n_linked == r2.n_linked
    assert len(queued) > 3 and sum(k for _, k in queued[:-1]) > 0  # batches left between chunks
    obs1, tr1, files1 = stored(base)
    obs2, tr2, files2 = stored(many)
    assert files1 == files2 == -(-n // 500)
    assert obs1.equals(obs2) and tr1.equals(tr2)
    frame = obs2.to_pandas()
    want = motion.add_motion(frame.assign(t_ns=frame["t"].astype("int64") * 1000)[["track_id", "t_ns", "x_m", "y_m"]],
                             pipeline.find_profile("mot", None).smooth)
    for c in motion.MOTION_COLUMNS:
        np.testing.assert_allclose(frame[c].to_numpy(float, na_value=np.nan), want[c].to_numpy(float), rtol=0, atol=1e-9)
    assert ingest_file(many, mot, "cam", "mot", OPTS).already


def test_linking_reads_the_rows_of_its_own_ingest_when_a_fragment_continues(tmp_path, monkeypatch):
    """A file's second half continues the tracks of its first: the linker re-smooths the stored
    ends, which must include the rows this ingest is still writing, so it registers them first.
    The store equals one where the files are registered before linking starts (the sequential
    order)."""
    from iu_tracks.ingest import linking

    mot = mot_file(tmp_path / "all.txt", n_tracks=30, length=60, seed=3)
    lines = mot.read_text().splitlines(keepends=True)
    (tmp_path / "a.txt").write_text("".join(lines[: len(lines) // 2]))
    (tmp_path / "b.txt").write_text("".join(lines[len(lines) // 2:]))

    def ingest_halves(store):
        new_store(store)
        ingest_file(store, tmp_path / "a.txt", "cam", "mot", OPTS, link=True)
        return ingest_file(store, tmp_path / "b.txt", "cam", "mot", OPTS, link=True)
    calls = []
    real_relink, real_register, real_close = linking.relink, pipeline.ObservationWriter.register, \
        pipeline.ObservationWriter.close

    def relink(*a, **k):
        calls.append("relink")
        out = real_relink(*a, **k)
        calls.append("relinked")
        return out

    def register(self):
        calls.append("register" if not self.registered else "again")
        real_register(self)
    with monkeypatch.context() as m:
        m.setattr(linking, "relink", relink)
        m.setattr(pipeline.ObservationWriter, "register", register)
        r = ingest_halves(tmp_path / "overlapped")
    # first half: nothing stored before, the linker reads no observations, the files are
    # registered after it; second half: registered from inside the linker, once
    assert calls[:3] == ["relink", "relinked", "register"]
    assert calls[3:5] == ["relink", "register"] and "relinked" in calls[5:] and calls.count("register") == 2
    assert r.n_written == len(lines) - len(lines) // 2 and r.n_linked > 0
    with monkeypatch.context() as m:
        m.setattr(pipeline.ObservationWriter, "close", lambda self, register=True: real_close(self, True))
        ingest_halves(tmp_path / "sequential")
    obs1, tr1, _ = stored(tmp_path / "overlapped")
    obs2, tr2, _ = stored(tmp_path / "sequential")
    assert obs1.num_rows == len(lines) and obs1.equals(obs2) and tr1.equals(tr2)
    assert any("+" in (lid or "") for lid in tr1.column("linked_id").to_pylist())


def test_the_sensor_model_in_two_halves_gives_the_same_bits(monkeypatch):
    monkeypatch.setattr(georegister, "SPLIT_ROWS", 1000)
    rng = np.random.default_rng(1)
    m = geo.HomographySensor.from_matrix(np.array([[0.011, 0.002, -3.0], [0.0005, 0.013, 2.0], [1e-5, 2e-5, 1.0]]))
    u, v = rng.uniform(0, 1920, 4001), rng.uniform(0, 1080, 4001)
    u[[3, 2500]] = np.nan  # rows that miss the ground stay NaN
    t = np.zeros(4001, np.int64)
    want = m.image_to_ground(np.column_stack([u, v]), t)
    got = np.column_stack(georegister._image_to_ground(m, u, v, t))
    assert np.isnan(want).any() and want.tobytes() == got.tobytes()
    # the model's columns without the (N, 3) array: the same bits
    assert np.column_stack(m.image_to_ground_columns(np.column_stack([u, v]), t)).tobytes() == want.tobytes()


@settings(max_examples=60, deadline=None)
@given(fps=st.sampled_from([25.0, 10.0, 30.0, 29.97, 1.0, 0.5, 8.0, 1e6, 7.0]),
       frames=st.lists(st.integers(-10**6, 10**9), min_size=1, max_size=50), first=st.sampled_from([0, 1]))
def test_integer_frame_times_equal_the_float_path(fps, frames, first):
    o = ReadOptions(fps=fps, start_ns=START_NS + 123_456_789)
    f = np.asarray(frames, np.int64)
    assert np.array_equal(readers.frame_times_ns(f, first, o), readers.frame_times_ns(f.astype(np.float64), first, o))


def test_fast_integer_blocks_mixed_with_checked_blocks(tmp_path, monkeypatch):
    """Small blocks: clean ones parse frame and id as int64, one with bad rows goes line by line
    (float64); the concatenated rows and the reasons equal a read of the file in one block."""
    mot = mot_file(tmp_path / "cam.txt", n_tracks=20, length=50, seed=2)
    lines = mot.read_text().splitlines()
    lines[300] = lines[300].replace(",", ",x", 1)      # text in id
    lines[301] = "0" + lines[301][lines[301].index(","):]  # frame 0
    (tmp_path / "bad.txt").write_text("\n".join(lines) + "\n")
    whole = MotReader().read(tmp_path / "bad.txt", OPTS)
    real = fields.iter_line_blocks
    monkeypatch.setattr(read_mot, "iter_line_blocks", lambda p: real(p, 4096))
    blocks = MotReader().read(tmp_path / "bad.txt", OPTS)
    assert len(list(real(tmp_path / "bad.txt", 4096))) > 5
    assert whole.rejects.messages(mot) == blocks.rejects.messages(mot) and len(whole.rejects.messages(mot)) == 2
    assert whole.rows.equals(blocks.rows) and len(whole.rows) == len(lines) - 2
    assert whole.rows["frame"].dtype == np.int64 and (whole.rows["t_ns"].diff().dropna() >= 0).all()


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__, "-q"])



def test_rows_already_stored_are_counted_and_a_restarted_sequence_is_rejected(tmp_path):
    """Rows the store holds as they are (the same track, time and place) are not written again, and
    counted; the two halves of one file join without a word; another sequence given the same
    sensor (its ids restart over the same times) has rows whose track and time the store holds at
    another place: each is rejected with its line and reason, since that file is not the stored
    one sent again; its other rows land."""
    mot = mot_file(tmp_path / "all.txt", n_tracks=30, length=60, seed=3)
    lines = mot.read_text().splitlines(keepends=True)
    (tmp_path / "a.txt").write_text("".join(lines[: len(lines) // 2]))
    (tmp_path / "b.txt").write_text("".join(lines[len(lines) // 2:]))
    (tmp_path / "again.txt").write_text("".join(lines[len(lines) // 2 - 100:]))  # 100 rows sent twice
    store = new_store(tmp_path / "store")
    ingest_file(store, tmp_path / "a.txt", "cam", "mot", OPTS)
    b = ingest_file(store, tmp_path / "b.txt", "cam", "mot", OPTS)
    assert (b.n_already, b.n_rejected, b.n_written) == (0, 0, len(lines) - len(lines) // 2)
    again = ingest_file(store, tmp_path / "again.txt", "cam", "mot", OPTS)
    assert (again.n_already, again.n_rejected, again.n_written) == (len(lines) - len(lines) // 2 + 100, 0, 0)
    other = ingest_file(store, mot_file(tmp_path / "other.txt", n_tracks=30, length=60, seed=4), "cam", "mot", OPTS)
    con = connect(store)
    held = con.execute("SELECT count(*) FROM observations WHERE ingest_id <> ?", [other.ingest_id]).fetchone()[0]
    con.close()
    assert held == len(lines)  # the stored rows are as they were
    assert other.n_already == 0 and other.n_conflicts == other.n_rejected > 100
    assert other.n_written + other.n_rejected == other.n_rows == 1800 and not other.every_row_rejected
    assert all(":" in m and "the store holds this track at this time" in m and "m away; not written" in m
               for m in other.rejects) and other.rejects[0].startswith(f"{tmp_path / 'other.txt'}:")
    assert other.reject_file is not None and other.reject_file.read_text().count("\n") == other.n_rejected


def test_the_command_names_a_restarted_sequences_rows(tmp_path, capsys):
    from iu_tracks.cli import main as cli_main

    store = new_store(tmp_path / "store")
    args = ["--sensor", "cam", "--format", "mot", "--fps", "25", "--start", "2026-06-01T14:00:00Z"]
    assert cli_main(["ingest", str(store), str(mot_file(tmp_path / "a.txt", 30, 60, 3)), *args]) == 0
    capsys.readouterr()
    assert cli_main(["ingest", str(store), str(mot_file(tmp_path / "b.txt", 30, 60, 4)), *args]) == 3  # rows rejected
    err = capsys.readouterr().err
    assert "b.txt:" in err and "the store holds this track at this time" in err and "a sensor of its own" in err, err
    assert "Traceback" not in err

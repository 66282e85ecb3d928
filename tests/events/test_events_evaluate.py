"""Evaluation: one-to-one matching on type, actors and time; the truth CSV reader."""

from __future__ import annotations

import pandas as pd
import pytest

from iu_tracks.errors import InputError
from iu_tracks.events.evaluate import evaluate, read_truth

S = 1_000_000_000


def ev(*rows):
    return pd.DataFrame(rows, columns=["type", "t_start_ns", "t_end_ns", "track_a", "track_b", "object"])


def test_perfect_and_per_type():
    t = ev(("STOP", 0, 10 * S, "c:1", None, None), ("ENTER", 5 * S, 5 * S, "c:1", None, "gate"))
    r = evaluate(t, t)
    assert r.metrics("STOP")["f1"] == 1.0 and r.metrics("ENTER")["f1"] == 1.0 and r.metrics("ALL")["tp"] == 2


@pytest.mark.parametrize("shift_s, iou, hit", [(3, 0.5, True), (4, 0.5, False), (6, 0.25, True)])
def test_temporal_iou(shift_s, iou, hit):
    t = ev(("STOP", 0, 10 * S, "c:1", None, None))
    p = ev(("STOP", shift_s * S, (10 + shift_s) * S, "c:1", None, None))
    assert evaluate(p, t, iou=iou).metrics("STOP")["tp"] == int(hit)


@pytest.mark.parametrize("dt_s, hit", [(1.9, True), (2.1, False)])
def test_point_tolerance(dt_s, hit):
    t = ev(("ENTER", 0, 0, "c:1", None, "gate"))
    p = ev(("ENTER", int(dt_s * S), int(dt_s * S), "c:1", None, "gate"))
    assert evaluate(p, t, point_tol_s=2.0).metrics("ENTER")["tp"] == int(hit)


def test_one_to_one_and_best_first():
    t = ev(("STOP", 0, 10 * S, "c:1", None, None))
    p = ev(("STOP", 3 * S, 10 * S, "c:1", None, None), ("STOP", 0, 10 * S, "c:1", None, None))
    r = evaluate(p, t)
    m = r.metrics("STOP")
    assert (m["tp"], m["fp"], m["fn"]) == (1, 1, 0)
    assert r.matches["pred"].tolist() == [1]  # the exact one, not the first
    assert len(r.false_alarms) == 1 and r.false_alarms["t_start_ns"].iloc[0] == 3 * S


def test_actors_and_objects_must_agree():
    t = ev(("FOLLOW", 0, 10 * S, "c:2", "c:1", None), ("MEET", 0, 10 * S, "c:3", "c:4", None),
           ("ENTER", 0, 0, "c:1", None, "gate"))
    p = ev(("FOLLOW", 0, 10 * S, "c:1", "c:2", None),   # the wrong way round
           ("MEET", 0, 10 * S, "c:4", "c:3", None),     # MEET is symmetric
           ("ENTER", 0, 0, "c:1", None, "door"))         # another object
    r = evaluate(p, t)
    assert r.metrics("FOLLOW")["tp"] == 0 and r.metrics("MEET")["tp"] == 1 and r.metrics("ENTER")["tp"] == 0


def test_linked_tracks_match_their_fragments():
    t = ev(("STOP", 0, 10 * S, "c:7", None, None))
    p = ev(("STOP", 0, 10 * S, "c:1+c:7", None, None))
    assert evaluate(p, t).metrics("STOP")["tp"] == 1


def test_empty_conventions():
    t = ev(("STOP", 0, 10 * S, "c:1", None, None))
    r = evaluate(ev(), t)
    m = r.metrics("STOP")
    assert m["precision"] == 1.0 and m["recall"] == 0.0 and m["f1"] == 0.0
    assert "misses: 1" in r.format()


def test_read_truth_csv(tmp_path):
    p = tmp_path / "truth.csv"
    p.write_text("event_id,type,t_start,t_end,track_a,track_b,object,members\n"
                 "e1,stop,2026-01-01T00:00:00Z,2026-01-01T00:00:10.5Z,cam:1,,,cam:1\n"
                 ",FOLLOW,2026-01-01T00:01:00Z,2026-01-01T00:01:30Z,cam:2,cam:1,,cam:2;cam:1\n"
                 ",ENTER,2026-01-01T00:02:00Z,,cam:3,,gate,cam:3\n")
    t = read_truth(p)
    assert t["type"].tolist() == ["STOP", "FOLLOW", "ENTER"]
    assert t["t_end_ns"].iloc[0] - t["t_start_ns"].iloc[0] == int(10.5 * S)
    assert t["track_b"].iloc[1] == "cam:1" and t["track_b"].iloc[0] is None
    assert t["t_end_ns"].iloc[2] == t["t_start_ns"].iloc[2] and t["object"].iloc[2] == "gate"


@pytest.mark.parametrize("body, match", [
    ("type,t_start,t_end,track_a\nSTOP,yesterday,,cam:1\n", "line 2: t_start 'yesterday' is not an ISO 8601 time"),
    ("type,t_start,t_end,track_a\nSTOP,2026-01-01T00:00:10Z,2026-01-01T00:00:00Z,cam:1\n", "line 2: t_end .* is before"),
    ("type,t_start,track_b\nSTOP,2026-01-01T00:00:00Z,\n", "no column 'track_a'"),
    ("type,t_start,t_end,track_a\nSTOP,2026-01-01T00:00:00Z,,\n", "line 2: empty track_a"),
])
def test_bad_truth_is_named(tmp_path, body, match):
    p = tmp_path / "t.csv"
    p.write_text(body)
    with pytest.raises(InputError, match=match) as exc:
        read_truth(p)
    assert str(p) in str(exc.value)

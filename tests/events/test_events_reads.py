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

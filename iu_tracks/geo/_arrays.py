"""Array plumbing shared by the transforms: input checks, read-only copies, cache-sized chunks."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from iu_tracks.errors import InputError

# Rows per chunk in the hot loops: 2**15 rows x 3 float64 columns stays inside a 2 MB L2, which
# keeps the dozen temporaries of a homography or geodetic formula out of main memory.
CHUNK_ROWS = 1 << 15


def as_points(points: object, dim: int, what: str) -> np.ndarray:
    """Return `points` as a float64 (N, dim) array without copying if it already is one.

    The result may be the caller's own array: transforms only read it. NaN rows are allowed
    (they come out as NaN rows); +-inf is rejected so that no infinity can leak into outputs.
    """
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: expected an (N, {dim}) array of numbers, got {type(points).__name__}: {exc}") from None
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise InputError(f"{what}: expected an (N, {dim}) array of points, got shape {arr.shape}")
    if np.isinf(arr).any():
        row = int(np.flatnonzero(np.isinf(arr).any(axis=1))[0])
        raise InputError(f"{what}: row {row} is {arr[row].tolist()}: infinite coordinates are not points (use NaN for missing)")
    return arr


def frozen_array(values: object, shape: tuple[int, ...], what: str) -> np.ndarray:
    """A private, read-only float64 copy of `values` with the given shape; finite or InputError."""
    try:
        arr = np.array(values, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: expected numbers of shape {shape}: {exc}") from None
    if arr.shape != shape:
        if arr.size == int(np.prod(shape)):
            arr = arr.reshape(shape)
        else:
            raise InputError(f"{what}: expected shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{what}: every entry must be finite, got {arr.tolist()}")
    arr.flags.writeable = False
    return arr


def chunked(
    func: Callable[[np.ndarray, np.ndarray], None], points: np.ndarray, dim_out: int, rows: int = CHUNK_ROWS
) -> np.ndarray:
    """Run `func(points_chunk, out_chunk)` over cache-sized row blocks into a new (N, dim_out) array."""
    n = points.shape[0]
    out = np.empty((n, dim_out), dtype=np.float64)
    for start in range(0, n, rows):
        func(points[start : start + rows], out[start : start + rows])
    return out


def finite_rows(arr: np.ndarray) -> np.ndarray:
    """Boolean (N,) mask of rows whose every coordinate is finite."""
    return np.isfinite(arr).all(axis=1)

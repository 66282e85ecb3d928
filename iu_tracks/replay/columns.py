"""Arrow arrays in the exact layouts rerun's components use, built from numpy without a row loop.

`send_columns` takes one ComponentColumn per component: a flat batch of instances plus the
offsets that cut it into one sub-batch per row (time). Building the flat batches here, straight
from numpy buffers, skips the SDK's per-archetype converters (which accept Python objects and
pay for it); the types are rerun 0.41's, checked against the archetypes in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import rerun as rr

F32 = pa.float32()
F64 = pa.float64()


def _fsl(child: pa.DataType, n: int) -> pa.DataType:
    return pa.list_(pa.field("item", child, nullable=False), n)


VEC2_F32 = _fsl(F32, 2)
VEC3_F32 = _fsl(F32, 3)
VEC2_F64 = _fsl(F64, 2)
STRIP2_F32 = pa.list_(pa.field("item", VEC2_F32, nullable=False))
STRIP2_F64 = pa.list_(pa.field("item", VEC2_F64, nullable=False))
BLOB = pa.list_(pa.field("item", pa.uint8(), nullable=False))


@dataclass(frozen=True)
class Batch:
    """A prebuilt Arrow array standing in for a rerun component batch (`as_arrow_array` only)."""

    array: pa.Array

    def as_arrow_array(self) -> pa.Array:
        return self.array


def column(descriptor: rr.ComponentDescriptor, array: pa.Array, offsets: np.ndarray) -> rr.ComponentColumn:
    """A component column: `array` cut into rows at `offsets` (int32, leading 0, one more than rows)."""
    return rr.ComponentColumn(descriptor, Batch(array), offsets=offsets)


def offsets_from_lengths(lengths: np.ndarray) -> np.ndarray:
    out = np.zeros(len(lengths) + 1, dtype=np.int32)
    np.cumsum(lengths, out=out[1:])
    return out


def vec2(x: np.ndarray, y: np.ndarray, dtype=np.float32) -> pa.Array:
    """(x, y) columns -> FixedSizeList<2> array (float32 for image/LVCS, float64 for lat/lon)."""
    xy = np.empty((len(x), 2), dtype=dtype)
    xy[:, 0] = x
    xy[:, 1] = y
    child = F32 if dtype == np.float32 else F64
    return pa.FixedSizeListArray.from_arrays(pa.array(xy.ravel(), type=child), type=_fsl(child, 2))


def box_pairs(left: np.ndarray, top: np.ndarray, width: np.ndarray, height: np.ndarray,
              out: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """XYWH boxes -> (centers, half sizes) as (n, 2) float32 arrays (each value rounded to
    float32 once, from a float64 temporary per axis); written into `out` if given."""
    n = len(left)
    c, h = out if out is not None else (np.empty((n, 2), dtype=np.float32), np.empty((n, 2), dtype=np.float32))
    for k, (lo, size) in enumerate(((left, width), (top, height))):
        half = np.multiply(size, 0.5)
        h[:, k] = half
        np.add(lo, half, out=c[:, k], casting="same_kind")
    return c, h


def pack(pairs: np.ndarray) -> np.ndarray:
    """An (n, 2) float32 / float64 array as n packed items (uint64 / complex128 of the same bytes):
    a gather or a mask then copies one item per pair. Only copied, never computed with: the bits
    stay the float pairs' (NaN included)."""
    pairs = np.ascontiguousarray(pairs)
    return pairs.view(np.uint64 if pairs.dtype == np.float32 else np.complex128).reshape(-1)


def _unpack(packed: np.ndarray) -> tuple[np.ndarray, pa.DataType]:
    """Packed pairs -> (their floats, flat, contiguous; the float type)."""
    packed = np.ascontiguousarray(packed)
    if packed.dtype == np.uint64:
        return packed.view(np.float32), F32
    return packed.view(np.float64), F64


def fsl2(pairs: np.ndarray) -> pa.Array:
    """Pairs, packed (pack) or (n, 2) float32 / float64 -> FixedSizeList<2> (no copy when contiguous)."""
    if pairs.ndim == 2:
        pairs = pack(pairs)
    flat, child = _unpack(pairs)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat, type=child), type=_fsl(child, 2))


def segment_pairs(p0: np.ndarray, p1: np.ndarray) -> pa.Array:
    """One two-point line strip per row, from start and end points: packed (pack) or (n, 2)."""
    if p0.ndim == 2:
        p0, p1 = pack(p0), pack(p1)
    n = len(p0)
    pts = np.empty((n, 2), dtype=p0.dtype)
    pts[:, 0] = p0
    pts[:, 1] = p1
    flat, child = _unpack(pts.reshape(-1))
    points = pa.FixedSizeListArray.from_arrays(pa.array(flat, type=child), type=_fsl(child, 2))
    offs = pa.array(np.arange(0, 2 * n + 1, 2, dtype=np.int32))
    return pa.ListArray.from_arrays(offs, points, type=STRIP2_F32 if child == F32 else STRIP2_F64)


def all_finite(*arrays: np.ndarray) -> bool:
    """Whether every value of the float arrays is finite: a sum per array (NaN and inf propagate),
    checked element-wise only if a sum is not finite (which an overflow alone could also cause)."""
    with np.errstate(over="ignore", invalid="ignore"):
        if all(np.isfinite(np.add.reduce(a, dtype=np.float64)) for a in arrays):
            return True
    return all(bool(np.isfinite(a).all()) for a in arrays)


def vec3(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> pa.Array:
    xyz = np.empty((len(x), 3), dtype=np.float32)
    xyz[:, 0] = x
    xyz[:, 1] = y
    xyz[:, 2] = z
    return pa.FixedSizeListArray.from_arrays(pa.array(xyz.ravel(), type=F32), type=VEC3_F32)


def strips(x: np.ndarray, y: np.ndarray, lengths: np.ndarray, dtype=np.float32) -> pa.Array:
    """Line strips of `lengths[i]` consecutive points each."""
    flat = vec2(x, y, dtype=dtype)
    offs = pa.array(offsets_from_lengths(np.asarray(lengths)))
    return pa.ListArray.from_arrays(offs, flat, type=STRIP2_F32 if dtype == np.float32 else STRIP2_F64)


def blobs(binary: pa.Array) -> pa.Array:
    """An Arrow binary array -> rerun's blob layout (list<uint8>), sharing the bytes (no copy)."""
    if isinstance(binary, pa.ChunkedArray):
        binary = binary.combine_chunks()
    n = len(binary)
    wide = pa.types.is_large_binary(binary.type)
    # the offsets as they are (a sliced array starts past 0): the bytes are shared, not copied
    offs = np.frombuffer(binary.buffers()[1], dtype=np.int64 if wide else np.int32, count=n + 1,
                         offset=binary.offset * (8 if wide else 4))
    start = int(offs[0])
    if int(offs[-1]) - start >= 2**31:
        raise ValueError("more than 2 GiB of images in one window; lower replay.window_rows")
    values = pa.Array.from_buffers(pa.uint8(), int(offs[-1]) - start, [None, binary.buffers()[2]], offset=start)
    return pa.ListArray.from_arrays(pa.array((offs - start).astype(np.int32)), values, type=BLOB)


def strings(values) -> pa.Array:
    arr = values if isinstance(values, (pa.Array, pa.ChunkedArray)) else pa.array(values, type=pa.utf8())
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    return pc.cast(arr, pa.utf8())


def time_columns(t_ns: np.ndarray, frame: np.ndarray | None = None) -> list:
    """The `time` timeline (UTC timestamps) and, where known, the camera `frame` sequence."""
    cols = [rr.TimeColumn("time", timestamp=np.asarray(t_ns, dtype=np.int64).view("datetime64[ns]"))]
    if frame is not None:
        cols.append(rr.TimeColumn("frame", sequence=np.asarray(frame, dtype=np.int64)))
    return cols


def group_starts(t_ns: np.ndarray) -> np.ndarray:
    """Start index of each run of equal times in a time-sorted array."""
    if len(t_ns) == 0:
        return np.zeros(0, dtype=np.int64)
    change = np.empty(len(t_ns), dtype=bool)
    change[0] = True
    np.not_equal(t_ns[1:], t_ns[:-1], out=change[1:])
    return np.flatnonzero(change)


def counts_per_group(mask: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """How many rows of each time group pass `mask` (groups may end up empty)."""
    if len(starts) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.add.reduceat(mask.astype(np.int64), starts)

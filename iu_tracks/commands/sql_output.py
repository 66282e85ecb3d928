"""Results of `iu-tracks sql` and `iu-tracks query` as text or files: table, CSV, JSON, Parquet,
converted per Arrow column (times as ISO 8601 UTC, geometries as WKT, BLOBs as base64 or their size)."""

from __future__ import annotations

import base64
import contextlib
import json
import math
import os
import sys
from datetime import date, datetime, time, timedelta
from decimal import Decimal
from pathlib import Path

from ..errors import EnvironmentFault, UsageError
from ..timetext import iso_arrow, iso_datetime
from ._util import make_parent

FORMATS = ("table", "csv", "json", "parquet")
_EXT_FORMAT = {".csv": "csv", ".json": "json", ".parquet": "parquet", ".pq": "parquet"}


def _is_geometry(field) -> bool:
    md = field.metadata or {}
    return md.get(b"ARROW:extension:name", b"") in (b"geoarrow.wkb", b"ogc.wkb")


def _storage(arr):
    import pyarrow as pa

    if isinstance(arr.type, pa.ExtensionType):
        return arr.storage
    return arr


def _json_default(v):
    if isinstance(v, (datetime, date, time)):
        return iso_datetime(v)
    if isinstance(v, timedelta):
        return v.total_seconds()
    if isinstance(v, Decimal):
        return float(v)
    if isinstance(v, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(v)).decode("ascii")
    return str(v)


def _finite(v):
    """JSON has no NaN or infinity: they are written as null (documented in docs/sql.md)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, list):
        return [_finite(x) for x in v]
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    return v


def _text_column(arr, field, duck_type: str, blob: str):
    """One result column as strings (None for NULL): ISO 8601 UTC times, lists joined by ';', WKT
    for geometry; BLOBs as base64 (blob='base64') or their size (blob='size')."""
    import pyarrow as pa
    import pyarrow.compute as pc

    arr = _storage(arr)
    t = arr.type
    if pa.types.is_timestamp(t):
        return iso_arrow(arr)
    if (pa.types.is_binary(t) or pa.types.is_large_binary(t)) and (_is_geometry(field) or duck_type == "GEOMETRY"):
        import shapely

        wkb = arr.to_numpy(zero_copy_only=False)
        return pa.array(shapely.to_wkt(shapely.from_wkb(wkb)), pa.string())
    if pa.types.is_binary(t) or pa.types.is_large_binary(t) or pa.types.is_fixed_size_binary(t):
        if blob == "size":
            n = pc.binary_length(arr)
            return pc.binary_join_element_wise("<", pc.cast(n, pa.string()), " bytes>", "")
        return pa.array([None if b is None else base64.b64encode(b).decode("ascii") for b in arr.to_pylist()], pa.string())
    if (pa.types.is_list(t) or pa.types.is_large_list(t)) and pa.types.is_string(_storage_type(t.value_type)):
        return pc.binary_join(arr, ";")
    if pa.types.is_nested(t) or pa.types.is_duration(t) or pa.types.is_interval(t):
        return pa.array(
            [None if v is None else json.dumps(_finite(v), default=_json_default) for v in arr.to_pylist()],
            pa.string(),
        )
    if pa.types.is_string(t) or pa.types.is_large_string(t):
        return arr
    try:
        return pc.cast(arr, pa.string())
    except pa.ArrowNotImplementedError:
        return pa.array([None if v is None else str(v) for v in arr.to_pylist()], pa.string())


def _storage_type(t):
    import pyarrow as pa

    return t.storage_type if isinstance(t, pa.ExtensionType) else t


def _is_plain_number(t) -> bool:
    import pyarrow as pa

    return pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t)


def _text_batch(batch, types, blob: str, keep_numbers: bool = False):
    """`batch` with every column as text (numbers, decimals (DuckDB's DECIMAL and HUGEINT) and
    booleans kept as they are if `keep_numbers`: the CSV writer leaves them unquoted)."""
    import pyarrow as pa

    cols = []
    for i in range(batch.num_columns):
        col = batch.column(i)
        if keep_numbers and (_is_plain_number(col.type) or pa.types.is_decimal(col.type)):  # CSV: unquoted
            cols.append(col)
        else:
            cols.append(_text_column(col, batch.schema.field(i), types[i], blob))
    return pa.RecordBatch.from_arrays(cols, names=[f.name for f in batch.schema])


def _json_rows(batch, types):
    """Rows of `batch` as JSON-ready dicts: JSON columns embedded as values, times as ISO 8601 UTC."""
    import pyarrow as pa

    cols = []
    for i, field in enumerate(batch.schema):
        arr = _storage(batch.column(i))
        t = arr.type
        if pa.types.is_timestamp(t):
            cols.append(iso_arrow(arr).to_pylist())
        elif types[i] == "JSON":
            cols.append([None if v is None else json.loads(v) for v in arr.to_pylist()])
        elif pa.types.is_binary(t) or pa.types.is_large_binary(t):
            cols.append(_text_column(arr, field, types[i], "base64").to_pylist())
        else:
            cols.append(arr.to_pylist())
    names = _unique([f.name for f in batch.schema])
    for values in zip(*cols):
        yield {n: _finite(v) for n, v in zip(names, values)}


def _unique(names: list[str]) -> list[str]:
    """Column names as JSON keys: a repeated name gets a suffix (_2, _3, ...) rather than hiding a column."""
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}_{seen[n]}")
    return out


class _Output:
    """Where a result goes: stdout, or FILE (written beside it, moved into place when complete)."""

    def __init__(self, path: Path | None, binary: bool):
        self.path = Path(path) if path else None
        self.binary = binary
        self.tmp = None
        self.fh = None

    def __enter__(self):
        if self.path is None:
            self.fh = sys.stdout.buffer if self.binary else sys.stdout
            return self.fh
        if not self.path.parent.is_dir():
            raise UsageError(f"-o {self.path}: the folder {self.path.parent} does not exist")
        if self.path.exists() and not self.path.is_file():
            # a device, a pipe (/dev/stdout, a FIFO): written in place; a rename would replace it
            self.fh = open(self.path, "wb" if self.binary else "w", encoding=None if self.binary else "utf-8",
                           newline="" if not self.binary else None)
            return self.fh
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.part")
        try:
            self.fh = open(self.tmp, "wb" if self.binary else "w", encoding=None if self.binary else "utf-8",
                           newline="" if not self.binary else None)
        except OSError as e:  # named by the path given, not by the temporary file beside it
            raise EnvironmentFault(f"-o {self.path}: cannot write there: {e.strerror or e}") from None
        return self.fh

    def __exit__(self, exc_type, *_):
        if self.path is None:
            self.fh.flush()
            return
        self.fh.close()
        if self.tmp is None:
            return
        if exc_type is None:
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)


def write_result(result, fmt: str, out: Path | None = None, max_rows: int = 1000, stream=None) -> int:
    """Write one statement's result (names, types, batches) in `fmt`; returns the number of rows."""
    names, types, batches = result.names, result.types, result.batches
    if fmt == "table":
        return _write_table(names, types, batches, out, max_rows, stream)
    if fmt == "csv":
        return _write_csv(names, types, batches, out, stream)
    if fmt == "json":
        return _write_json(names, types, batches, out, stream)
    if fmt == "parquet":
        return _write_parquet(result.schema, batches, out)
    raise UsageError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")


def _write_table(names, types, batches, out, max_rows, stream=None) -> int:
    rows: list[list[str]] = []
    total = 0
    for batch in batches:
        total += batch.num_rows
        if len(rows) < max_rows:
            tb = _text_batch(batch.slice(0, max_rows - len(rows)), types, "size")
            cols = [c.to_pylist() for c in tb.columns]
            rows.extend([("NULL" if v is None else v) for v in r] for r in zip(*cols))
    widths = [max([len(n)] + [len(r[i]) for r in rows]) for i, n in enumerate(names)]
    lines = [" | ".join(n.ljust(w) for n, w in zip(names, widths)),
             "-+-".join("-" * w for w in widths)]
    lines += [" | ".join(v.ljust(w) for v, w in zip(r, widths)).rstrip() for r in rows]
    more = f"; showing the first {len(rows)} (--max-rows; --format csv -o FILE writes all)" if total > len(rows) else ""
    lines.append(f"({total} row{'s' if total != 1 else ''}{more})")
    text = "\n".join(lines) + "\n"
    if stream is not None:
        stream.write(text)
        return total
    with _Output(out, binary=False) as fh:
        fh.write(text)
    return total


def _write_csv(names, types, batches, out, stream=None) -> int:
    import io

    import pyarrow as pa
    import pyarrow.csv as pacsv

    total = 0
    schema = None
    with (contextlib.nullcontext(stream) if stream is not None else _Output(out, binary=False)) as fh:
        buf = io.BytesIO()
        writer = None
        wrote_any = False
        for batch in batches:
            total += batch.num_rows
            tb = _text_batch(batch, types, "base64", keep_numbers=True)
            if writer is None:
                schema = tb.schema
                writer = pacsv.CSVWriter(buf, schema)
            writer.write_batch(pa.RecordBatch.from_arrays(tb.columns, schema=schema))
            fh.write(buf.getvalue().decode("utf-8"))
            buf.seek(0)
            buf.truncate()
            wrote_any = True
        if writer is not None:
            writer.close()
        rest = buf.getvalue().decode("utf-8")
        if not wrote_any and not rest:
            rest = ",".join(json.dumps(n) for n in names) + "\n"
        fh.write(rest)
    return total


def _write_json(names, types, batches, out, stream=None) -> int:
    """A JSON array of objects, one per row, streamed one line per row."""
    total = 0
    with (contextlib.nullcontext(stream) if stream is not None else _Output(out, binary=False)) as fh:
        fh.write("[")
        for batch in batches:
            for row in _json_rows(batch, types):
                fh.write(("\n" if total == 0 else ",\n") + json.dumps(row, default=_json_default, allow_nan=False))
                total += 1
        fh.write("\n]\n" if total else "]\n")
    return total


def _write_parquet(schema, batches, out) -> int:
    import pyarrow.parquet as pq

    if out is None:
        raise UsageError("--format parquet writes a file: give -o FILE.parquet")
    total = 0
    with _Output(out, binary=True) as fh:
        writer = pq.ParquetWriter(fh, schema)
        try:
            for batch in batches:
                writer.write_batch(batch)
                total += batch.num_rows
        finally:
            writer.close()
    return total


def resolve_format(fmt: str | None, out: Path | None) -> str:
    """--format, else from -o's extension, else table; UsageError for parquet on a terminal."""
    if fmt is None:
        if out is None:
            fmt = "table"
        else:
            fmt = _EXT_FORMAT.get(out.suffix.lower())
            if fmt is None:
                raise UsageError(f"-o {out}: say which format with --format {'|'.join(FORMATS)}")
    if fmt == "parquet" and out is None:
        raise UsageError("--format parquet writes a file: give -o FILE.parquet")
    if out is not None:
        make_parent(Path(out))
    return fmt

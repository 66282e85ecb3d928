"""Columnar parsing of delimited text with per-line validation (Arrow compute, no per-row Python).

A file is read as one string per line, keeping blank lines so that row i is line i + 1. Each check
yields a boolean mask of bad rows and a reason; the first failing check of a row is its reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

# a decimal number, no nan/inf (those get their own reason)
NUMBER_RE = r"^\s*[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?\s*$"
INTEGER_RE = r"^\s*[-+]?\d+(\.0*)?\s*$"
NONFINITE_RE = r"^\s*[-+]?(nan|inf|infinity)\s*$"


def read_lines(path: Path) -> pa.StringArray:
    """Every line of a text file as an Arrow string array (line numbers are index + 1)."""
    opts = pacsv.ReadOptions(column_names=["line"], block_size=1 << 24)
    # \x01 does not occur in these text formats: the whole line is one field
    parse = pacsv.ParseOptions(delimiter="\x01", quote_char=False, escape_char=False,
                               ignore_empty_lines=False, newlines_in_values=False)
    conv = pacsv.ConvertOptions(column_types={"line": pa.string()}, strings_can_be_null=False,
                                quoted_strings_can_be_null=False)
    table = pacsv.read_csv(path, read_options=opts, parse_options=parse, convert_options=conv)
    lines = table.column("line").combine_chunks()
    if len(lines) and pc.equal(lines[len(lines) - 1], "").as_py():
        lines = lines[: len(lines) - 1]  # a final newline is not an empty last line
    return lines


@dataclass
class Rejects:
    """Rejected rows of one file: line numbers and reasons, first reason per line wins."""

    n: int
    reason: np.ndarray = field(init=False)

    def __post_init__(self):
        self.reason = np.full(self.n, None, dtype=object)
        self.blank = np.zeros(self.n, dtype=bool)  # blank lines hold no row: neither data nor rejects

    def add(self, bad: np.ndarray, reason) -> None:
        """Mark rows where `bad` is true (and not already rejected) with `reason` (str or array)."""
        bad = np.asarray(bad, dtype=bool) & self.ok
        if np.isscalar(reason) or isinstance(reason, str):
            self.reason[bad] = reason
        else:
            self.reason[bad] = np.asarray(reason, dtype=object)[bad]

    @property
    def ok(self) -> np.ndarray:
        """Rows that are data and not rejected."""
        return (self.reason == None) & ~self.blank  # noqa: E711 (object array)

    @property
    def rejected(self) -> np.ndarray:
        return self.reason != None  # noqa: E711

    @property
    def n_data(self) -> int:
        """Rows that hold data, valid or not (blank lines excluded)."""
        return int(self.n - self.blank.sum())

    def messages(self, file: Path) -> list[str]:
        idx = np.flatnonzero(self.rejected)
        return [f"{file}:{i + 1}: {self.reason[i]}" for i in idx]


def split_fields(lines: pa.StringArray, sep: str | None, ncols: tuple[int, ...], rejects: Rejects):
    """Split each line on `sep` (None: runs of whitespace); rows whose field count is not in
    `ncols` are rejected. Returns (k, list of k field arrays padded with '') for the most common
    accepted count k."""
    stripped = pc.utf8_trim_whitespace(lines)
    blank = pc.equal(stripped, "").to_numpy(zero_copy_only=False)
    rejects.blank = blank
    if sep is None:
        parts = pc.split_pattern_regex(stripped, r"\s+")
    else:
        parts = pc.split_pattern(lines, sep)
    counts = pc.list_value_length(parts).to_numpy(zero_copy_only=False)
    ok_count = np.isin(counts, ncols) & ~blank
    if ok_count.any():
        k = int(np.bincount(counts[ok_count]).argmax())
    else:
        k = max(ncols)
    bad = ~blank & (counts != k)
    rejects.add(bad, _count_reasons(counts, bad, k))
    # every row padded to k fields so the matrix is rectangular; rejected rows are never read
    safe = pc.if_else(pa.array(counts == k), parts, pa.scalar([""] * k, pa.list_(pa.string())))
    flat = pc.list_flatten(safe)
    idx = np.arange(len(lines), dtype=np.int64) * k
    cols = [pc.utf8_trim_whitespace(pc.take(flat, pa.array(idx + j))) for j in range(k)]
    return k, cols


def _count_reasons(counts: np.ndarray, bad: np.ndarray, k: int) -> np.ndarray:
    """Reasons for the rows with a wrong field count (built for those rows only)."""
    out = np.full(len(counts), None, dtype=object)
    for i in np.flatnonzero(bad):
        what = "too few" if counts[i] < k else "too many"
        out[i] = f"{what} columns: {counts[i]} (expected {k}, as the rest of the file)"
    return out


def number(col: pa.StringArray, name: str, rejects: Rejects, integer: bool = False) -> np.ndarray:
    """Parse a field as float64 (NaN where rejected). Text, empty, nan and inf are rejected with
    a reason naming the column and the value."""
    pattern = INTEGER_RE if integer else NUMBER_RE
    good = pc.match_substring_regex(col, pattern).to_numpy(zero_copy_only=False)
    nonfinite = pc.match_substring_regex(col, NONFINITE_RE, ignore_case=True).to_numpy(zero_copy_only=False)
    _reject_values(col, nonfinite & ~good, rejects, f"{name} is not a finite number")
    _reject_values(col, ~good & ~nonfinite, rejects,
                   f"{name} is not {'an integer' if integer else 'a number'}")
    safe = pc.if_else(pa.array(good), col, "0")
    values = pc.cast(safe, pa.float64()).to_numpy(zero_copy_only=False).copy()
    values[~good] = np.nan
    return values


def _reject_values(col, bad: np.ndarray, rejects: Rejects, what: str) -> None:
    idx = np.flatnonzero(bad & rejects.ok)
    if idx.size == 0:
        return
    reason = np.full(len(bad), None, dtype=object)
    vals = pc.take(col, pa.array(idx)).to_pylist()  # only the bad rows
    reason[idx] = [f"{what}: {v!r}" for v in vals]
    rejects.add(bad, reason)


def require(bad: np.ndarray, rejects: Rejects, name: str, values: np.ndarray, expected: str) -> None:
    """Reject rows where `bad`, naming the column, its value and what was expected."""
    idx = np.flatnonzero(bad & rejects.ok)
    if idx.size == 0:
        return
    reason = np.full(len(bad), None, dtype=object)
    reason[idx] = [f"{name} = {_fmt(v)} (expected {expected})" for v in values[idx]]
    rejects.add(bad, reason)


def _fmt(v) -> str:
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v)

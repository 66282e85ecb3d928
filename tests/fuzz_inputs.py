"""The input fuzz shared by tests/test_fuzz_inputs.py (a few hundred cases) and bench/bench_fuzz.py
(>= 10,000): hypothesis strategies for every registered reader (each shipped ingest profile) and
every TOML loader (profiles, rule sets, layouts), and the checks one case must pass.

A reader case is a file of valid rows (drawn from what the format says a row is) with bad lines
mixed in (random bytes, and valid rows with a field replaced by an edge value, dropped or doubled,
or a byte flipped). The first data line is valid (it fixes the column count) and a header is left
intact. The reader must return (no exception: a file-level error would lose the valid rows),
account for every line once (a row, a reject, a blank or a skip), keep every valid row, and keep
only finite, in-range values. A TOML case is a shipped file with one to three keys replaced by a
value of any type, deleted or added: the loader must load it or raise an iu-tracks error.
"""

from __future__ import annotations

import json
import math
import shutil
import traceback
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np
from hypothesis import strategies as st

from iu_tracks.errors import IuTracksError
from iu_tracks.ingest.duplicates import PolicyReader
from iu_tracks.ingest.profile import Profile, load_profile, shipped_profiles
from iu_tracks.ingest.readers import MOT_CLASSES, ReadOptions, reader_for
from iu_tracks.resources import folder

START_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z
OPTS = ReadOptions(fps=25.0, start_ns=START_NS)
EDGE = [b"", b" ", b"nan", b"NaN", b"inf", b"-inf", b"1e400", b"-1e400", b"1e-400", b"99999999999999999999",
        b"9223372036854775808", b"-9223372036854775809", b"1e15", b"1.2e29", b"-1", b"0", b"1.5", b"abc", b"\x00",
        b"caf\xe9", b"\xff\xfe", b"\xc3", b'"', b'""', b'"a,b"', b"+", b"-", b".", b"1e", b"0x10", b"1_000", b"\t",
        "é".encode(), b"\x7f", b"1" * 400, b"2262-04-12T00:00:00Z", b"9999-12-31", b"01/01/1500 00:00"]
NOT_LINE = bytes.maketrans(b"\n\r", b"??")


@dataclass
class Tally:
    """Cases run and what they found: kinds 'traceback', 'refused' (a typed error for a file with
    valid rows), 'lost' (a valid row not kept), 'unaccounted' (a line neither row, reject, blank nor
    skip) and 'bad value' (a kept row with a non-finite or out-of-range value)."""

    cases: int = 0
    found: dict = field(default_factory=dict)  # kind -> count
    first: dict = field(default_factory=dict)  # (kind, target) -> detail of its first case

    def add(self, target: str, result) -> None:
        self.cases += 1
        if result is not None:
            kind, detail = result
            self.found[kind] = self.found.get(kind, 0) + 1
            self.first.setdefault((kind, target), detail)


# -- valid rows, per format -----------------------------------------------------------------------

def _num(lo: float, hi: float):
    """A finite decimal in [lo, hi], written as Python, fixed or exponent notation (one draw)."""
    def text(v: float) -> bytes:
        fmt = int(abs(v) * 1000) % 3
        return (repr(v) if fmt == 0 else f"{v:.3f}" if fmt == 1 else f"{v:e}").encode()
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False).map(text)


def _int(lo: int, hi: int):
    return st.integers(lo, hi).map(lambda v: str(v).encode())


WORD = st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_", min_size=1, max_size=6)


def _mot_line(gt: bool):
    box = st.tuples(_num(-1e3, 1e4), _num(-1e3, 1e4), _num(0.5, 1e3), _num(0.5, 1e3))
    tail = st.tuples(_int(0, 1), st.sampled_from(sorted(MOT_CLASSES)).map(lambda c: str(c).encode()),
                     _num(0, 1)) if gt else st.tuples(_num(0, 1)).map(lambda t: t + (b"-1", b"-1", b"-1"))
    return st.tuples(_int(1, 10**6), _int(0, 10**6), box, tail).map(
        lambda p: b",".join([p[0], p[1], *p[2], *p[3]]))


def _virat_line():
    box = st.tuples(_num(-1e3, 1e4), _num(-1e3, 1e4), _num(0.5, 1e3), _num(0.5, 1e3))
    return st.tuples(_int(0, 10**6), _int(1, 10**4), _int(0, 10**6), box, _int(1, 5)).map(
        lambda p: b" ".join([p[0], p[1], p[2], *p[3], p[4]]))


def _time_value(profile: Profile):
    t = profile.time
    when = st.datetimes(datetime(2000, 1, 1), datetime(2100, 1, 1)).map(lambda d: d.replace(microsecond=0))
    if t.base.startswith("epoch_"):
        scale = {"epoch_s": 1, "epoch_ms": 10**3, "epoch_us": 10**6, "epoch_ns": 10**9}[t.base]
        return st.integers(946_684_800, 4_102_444_800).map(lambda s: str(s * scale).encode())
    if t.base == "iso":
        return st.tuples(when, st.sampled_from(["T", " "]), st.sampled_from(["", "Z", "+02:00"])).map(
            lambda p: (p[0].isoformat(sep=p[1]) + p[2]).encode())
    return when.map(lambda d: d.strftime(t.format).encode())


def _field_value(profile: Profile, key: str):
    """A valid value of the profile's target field `key`."""
    if key == "id":
        return WORD.map(str.encode)
    if key == "frame":
        return _int(profile.time.first_frame, profile.time.first_frame + 10**6)
    if key == "time":
        return _time_value(profile)
    ranges = {"lat_deg": (-89.0, 89.0), "lon_deg": (-179.0, 179.0), "h_m": (-100.0, 1e3), "quality": (0.0, 1.0),
              "box_width_px": (0.5, 1e3), "box_height_px": (0.5, 1e3)}
    if key == "class":
        cl = profile.classes
        return st.sampled_from(sorted(cl.map)).map(str.encode) if cl.map and cl.unknown == "reject" else WORD.map(str.encode)
    lo, hi = ranges.get(key, (-1e4, 1e4))
    return _num(lo, hi)


@st.composite
def _table_line(draw, profile: Profile, layout: list):
    """One valid row of a table profile: layout[j] says what source column j holds."""
    vals: dict[str, bytes] = {}
    out = []
    for what in layout:
        if what is None:
            out.append(b"0")
        elif what[0] == "skip":
            rule = profile.skip[what[1]]
            out.append(next(v for v in (b"0", b"no", b"x") if v.decode() not in rule.equals))
        else:
            key = what[0]
            if key in ("box_right_px", "box_bottom_px"):
                base = "box_left_px" if key == "box_right_px" else "box_top_px"
                size = draw(st.floats(0.5, 1e3))
                vals[key] = repr(float(vals[base]) + size).encode() if base in vals else b"1e3"
            else:
                vals[key] = draw(_field_value(profile, key))
            out.append(vals[key])
    if profile.source.kind == "csv":
        out = [b'"' + v + b'"' if draw(st.booleans()) else v for v in out]
    return out


def _layout(profile: Profile) -> tuple[list, list[str] | None]:
    """What each source column holds (field key, ('skip', i) or None), and the header's names."""
    cols = dict(profile.columns.refs)
    refs = [(key, r) for key, rs in cols.items() for r in rs] + [(("skip", i), s.column) for i, s in enumerate(profile.skip)]
    if profile.source.header:
        names = list(dict.fromkeys(r for _, r in refs))
        layout = [next((k if isinstance(k, tuple) else (k,)) for k, r in refs if r == n) for n in names]
        return layout, names
    width = max(r for _, r in refs)
    layout = [None] * width
    for k, r in refs:
        layout[r - 1] = k if isinstance(k, tuple) else (k,)
    return layout, None


@dataclass
class Target:
    """One registered reader as fuzzed: its reader, a valid-line strategy, the file's frame."""

    name: str
    reader: object
    line: st.SearchStrategy
    sep: bytes | None              # field separator (None: whitespace)
    header: bytes | None = None
    filename: str = "input.txt"
    structured: bool = False       # vsp / virat-events: files of their own grammar


def _table_target(name: str, profile: Profile) -> Target:
    layout, names = _layout(profile)
    d = profile.source.delimiter
    sep = None if d == "whitespace" else d.encode()
    joiner = b" " if sep is None else sep
    line = _table_line(profile, layout).map(joiner.join)
    header = joiner.join(n.encode() for n in names) if names else None
    return Target(name, reader_for(profile), line, sep, header, "input.csv")


def reader_targets() -> dict[str, Target]:
    """Every shipped profile's reader (and MOT's ground-truth form)."""
    out = {}
    for name, path in shipped_profiles().items():
        prof = load_profile(path)
        rd = reader_for(prof)
        if prof.reader == "mot":
            out["mot"] = Target("mot", rd, _mot_line(False), b",")
            out["mot-gt"] = Target("mot-gt", rd, _mot_line(True), b",")
        elif prof.reader == "virat":
            out[name] = Target(name, rd, _virat_line(), None)
        elif prof.reader == "vsp":
            out[name] = Target(name, rd, st.nothing(), None, structured=True)
        elif prof.reader == "virat-events":
            out[name] = Target(name, rd, st.nothing(), None, filename="VIRAT_S_000001_00_000000_000100.viratdata.events.txt",
                               structured=True)
        else:
            out[name] = _table_target(name, prof)
    return out


# -- bad lines and whole files ------------------------------------------------------------------------

def _split(line: bytes, sep: bytes | None) -> list[bytes]:
    return line.split() if sep is None else line.split(sep)


@st.composite
def bad_line(draw, valid: bytes, sep: bytes | None) -> bytes:
    kind = draw(st.sampled_from(["bytes", "edge", "edge", "drop", "double", "flip", "blank"]))
    if kind == "bytes":
        return draw(st.binary(max_size=80)).translate(NOT_LINE)
    if kind == "blank":
        return draw(st.sampled_from([b"", b" ", b"\t", b"  \t "]))
    parts = _split(valid, sep)
    if not parts:
        return draw(st.binary(max_size=80)).translate(NOT_LINE)
    j = draw(st.integers(0, len(parts) - 1))
    if kind == "edge":
        parts[j] = draw(st.sampled_from(EDGE))
    elif kind == "drop":
        del parts[j]
    elif kind == "double":
        parts.insert(j, parts[j])
    else:
        raw = bytearray((sep or b" ").join(parts))
        k = draw(st.integers(0, max(len(raw) - 1, 0)))
        raw[k:k + 1] = bytes([draw(st.integers(0, 255))])
        return bytes(raw).translate(NOT_LINE)
    return (sep or b" ").join(parts).translate(NOT_LINE)


@st.composite
def table_file(draw, target: Target) -> tuple[bytes, list[int]]:
    """(file bytes, 1-based line numbers of the valid rows)."""
    n_bad = draw(st.integers(0, 6))
    # more valid rows than bad ones: a reader without a header takes the most common column count
    valid = draw(st.lists(target.line, min_size=n_bad + 1, max_size=n_bad + 6))
    bad = [draw(bad_line(draw(st.sampled_from(valid)), target.sep)) for _ in range(n_bad)]
    lines: list[tuple[bytes, bool]] = [(valid[0], True)] + [(v, True) for v in valid[1:]]
    for b in bad:  # after the first valid row, which fixes the column count
        lines.insert(draw(st.integers(1, len(lines))), (b, False))
    if target.header is not None:
        lines.insert(0, (target.header, False))
    nl = draw(st.sampled_from([b"\n", b"\r\n"]))
    data = nl.join(t for t, _ in lines) + (nl if draw(st.booleans()) else b"")
    if draw(st.booleans()):
        data = b"\xef\xbb\xbf" + data
    return data, [i + 1 for i, (_, ok) in enumerate(lines) if ok]


@st.composite
def vsp_file(draw) -> tuple[bytes, list[int]]:
    splines = draw(st.lists(st.lists(st.tuples(_num(-500, 500), _num(-500, 500), _int(0, 10**5), _num(-180, 180)),
                                     min_size=1, max_size=5), min_size=1, max_size=3))
    lines = [(f"{len(splines)} - the number of splines".encode(), False)]
    for pts in splines:
        lines.append((f"{len(pts)} - Num of control points".encode(), False))
        lines += [(b" ".join(p) + b" - (2D point, m_id)", True) for p in pts]
    for _ in range(draw(st.integers(0, 6))):
        line = draw(bad_line(draw(st.sampled_from([t for t, _ in lines])), None))
        lines.insert(draw(st.integers(1, len(lines))), (line, None))  # may break its spline's count
    data = b"\n".join(t for t, _ in lines) + b"\n"
    return data, [] if any(ok is None for _, ok in lines) else [i + 1 for i, (_, ok) in enumerate(lines) if ok]


@st.composite
def virat_events_file(draw) -> tuple[bytes, list[str]]:
    """Events of 1..4 lines each (one event id, type, start, end); returns the valid event ids."""
    events = draw(st.lists(st.tuples(st.integers(0, 10**6), st.integers(1, 12), st.integers(0, 10**5),
                                     st.integers(0, 100)), min_size=1, max_size=4, unique_by=lambda e: e[0]))
    lines = []
    for eid, typ, start, dur in events:
        for k in range(draw(st.integers(1, 4))):
            cur = start + min(k, dur)
            box = b" ".join(draw(st.tuples(_num(0, 1e3), _num(0, 1e3), _num(1, 100), _num(1, 100))))
            lines.append(f"{eid} {typ} {dur + 1} {start} {start + dur} {cur} ".encode() + box)
    bad = [draw(bad_line(draw(st.sampled_from(lines)), None)) for _ in range(draw(st.integers(0, 6)))]
    out = list(lines)
    for b in bad:  # a bad line of an event that comes first could speak for it: after the valid ones
        out.append(b)
    return b"\n".join(out) + b"\n", [str(e[0]) for e in events]


def file_strategy(target: Target):
    """The files of `target`: (bytes, what must land: valid line numbers, or event ids)."""
    if target.name == "vsp":
        return vsp_file()
    if target.name == "virat-events":
        return virat_events_file()
    return table_file(target)


# -- the checks --------------------------------------------------------------------------------------

def check_reader(target: Target, data: bytes, valid, tmp: Path):
    """None if the reader did what it must with this file; else (kind, detail)."""
    path = tmp / target.filename
    path.write_bytes(data)
    try:
        parsed = target.reader.read(path, OPTS)
    except IuTracksError as exc:
        return ("refused", f"{type(exc).__name__}: {exc}"[:500])
    except Exception:  # noqa: BLE001 - the point: any other exception is a traceback
        return ("traceback", traceback.format_exc()[-3000:])
    if target.name == "virat-events":
        missing = sorted(set(valid) - set(parsed.rows["source_id"]))
        return ("lost", f"events {missing}") if missing else None
    rj, rows = parsed.rejects, parsed.rows
    body = data[3:] if data.startswith(b"\xef\xbb\xbf") else data
    n_lines = body.count(b"\n") + (0 if body.endswith(b"\n") or not body else 1)
    if rj.n != n_lines:
        return ("unaccounted", f"{rj.n} lines in the rejects, the file has {n_lines}")
    landed = np.zeros(rj.n, dtype=bool)
    landed[rows["line"].to_numpy() - 1] = True
    states = np.stack([landed, rj.bad, rj.blank & ~rj.bad, rj.skipped & ~rj.bad])
    if not (states.sum(axis=0) == 1).all():
        i = int(np.flatnonzero(states.sum(axis=0) != 1)[0])
        return ("unaccounted", f"line {i + 1}: row/rejected/blank/skipped = {states[:, i].tolist()}")
    kept = landed | (rj.skipped if isinstance(target.reader, PolicyReader) else False)
    lost = [ln for ln in valid if not kept[ln - 1]]
    if lost:
        reasons = [rj.reason[ln - 1] for ln in lost]
        return ("lost", f"valid lines {lost[:5]} not kept: {reasons[:5]}")
    return _check_values(rows)


def _check_values(rows):
    t = rows["t_ns"].to_numpy()
    if t.dtype != np.int64:
        return ("bad value", f"t_ns dtype {t.dtype}")
    for c in rows.columns:
        if c in ("line", "source_id", "class", "t_ns", "quality"):
            continue
        v = rows[c].to_numpy()
        if v.dtype.kind == "f" and not np.isfinite(v).all():
            return ("bad value", f"{c} has non-finite values")
        if c == "frame" and len(v) and v.min() < 0:
            return ("bad value", f"frame {v.min()}")
    return None


# -- TOML loaders ---------------------------------------------------------------------------------------

def toml_targets() -> dict[str, tuple[Path, Callable]]:
    """Every shipped TOML file with its loader."""
    from iu_tracks.events.rules import load_rules
    from iu_tracks.replay.layout import load_layout

    out = {}
    for name, p in shipped_profiles().items():
        out[f"profile:{name}"] = (p, load_profile)
    for p in sorted(folder("events").glob("*.toml")):
        out[f"rules:{p.stem}"] = (p, load_rules)
    for p in sorted(folder("replay").glob("*.toml")):
        out[f"layout:{p.stem}"] = (p, load_layout)
    return out


def _toml_key(k: str) -> str:
    return json.dumps(k, ensure_ascii=False)


def to_toml(doc: dict) -> str:
    """Any dict of TOML-able values as TOML (inline tables; a value TOML cannot hold is a string)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        if isinstance(v, dict):
            return "{" + ", ".join(f"{_toml_key(k)} = {val(x)}" for k, x in v.items()) + "}"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, datetime):
            return v.isoformat()
        return json.dumps(str(v), ensure_ascii=False)
    return "\n".join(f"{_toml_key(k)} = {val(v)}" for k, v in doc.items()) + "\n"


TEXT = st.characters(codec="utf-8")  # no lone surrogates: the document is written as UTF-8
ANY_VALUE = st.recursive(
    st.one_of(st.text(TEXT, max_size=12), st.integers(-(2**70), 2**70), st.floats(), st.booleans(),
              st.sampled_from(["", "reject", "mean", "frame", "iso", "image", "lvcs", "wgs84", "csv", "mot",
                               "%d/%m/%Y", "+02:00", "whitespace", ",", "stop", "#ff0000"]),
              st.datetimes(datetime(1, 1, 1), datetime(9999, 1, 1), timezones=st.just(timezone.utc))),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(TEXT, max_size=6), inner, max_size=3)),
    max_leaves=6)


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


@st.composite
def mutated_doc(draw, doc: dict) -> dict:
    import copy

    doc = copy.deepcopy(doc)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(doc) if p]
        op = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if not paths or op == "add":
            at = draw(st.sampled_from([p for p in _paths(doc) if isinstance(_get(doc, p), dict)]))
            _get(doc, at)[draw(st.text(TEXT, min_size=1, max_size=8))] = draw(ANY_VALUE)
            continue
        p = draw(st.sampled_from(paths))
        parent = _get(doc, p[:-1])
        if op == "delete":
            del parent[p[-1]]
        else:
            parent[p[-1]] = draw(ANY_VALUE)
    return doc


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def check_toml(path: Path, loader: Callable, doc: dict, tmp: Path):
    """None if `loader` loads the mutated document or raises an iu-tracks error; else a traceback."""
    for sib in path.parent.glob("*.toml"):  # includes resolve beside the file
        if not (tmp / sib.name).exists():
            shutil.copy(sib, tmp / sib.name)
    f = tmp / f"fuzz-{path.name}"
    f.write_text(to_toml(doc), encoding="utf-8")
    try:
        loader(f)
    except IuTracksError:
        return None
    except Exception:  # noqa: BLE001
        return ("traceback", traceback.format_exc()[-3000:])
    return None


def load_doc(path: Path) -> dict:
    import tomllib

    return tomllib.loads(path.read_text(encoding="utf-8"))


__all__ = ["Tally", "Target", "check_reader", "check_toml", "file_strategy", "load_doc", "mutated_doc",
           "reader_targets", "toml_targets"]

"""Where the user-editable folders (`ingest/`, `events/`, `replay/`, `queries/`) are, and the one
resolver of an option that takes a file of one of them (`--rules sim`, `--layout review`,
`--profile mot`): a path to a file, or the name of a shipped file.

In a source checkout they are the top-level folders beside `iu_tracks/`; in an installed wheel
they ship as `iu_tracks/_shipped/<folder>`.
"""

from __future__ import annotations

from pathlib import Path

FOLDERS = ("ingest", "events", "replay", "queries")
# what each folder's files are called in messages, and the files in it that are not one (an
# included file is read only through the file that includes it)
KINDS = {"ingest": "ingest profile", "events": "rule set", "replay": "layout", "queries": "query"}
NOT_SHIPPED_AS_ONE = {"events": ("composites",)}


def folder(name: str) -> Path:
    """The directory of the shipped folder `name` (one of FOLDERS)."""
    if name not in FOLDERS:
        raise ValueError(f"unknown folder {name!r}; expected one of {FOLDERS}")
    here = Path(__file__).resolve().parent
    shipped = here / "_shipped" / name
    if shipped.is_dir():
        return shipped
    checkout = here.parent / name
    if checkout.is_dir():
        return checkout
    raise FileNotFoundError(f"the {name}/ folder is missing from this installation ({shipped} or {checkout})")


def default_file(name: str, filename: str) -> Path:
    return folder(name) / filename


def shipped(name: str) -> dict[str, Path]:
    """The shipped files of folder `name` by their name (`events` -> {"default": .../default.toml, ...})."""
    suffix = ".sql" if name == "queries" else ".toml"
    try:
        files = sorted(folder(name).glob(f"*{suffix}"))
    except FileNotFoundError:
        return {}
    return {p.stem: p for p in files if p.stem not in NOT_SHIPPED_AS_ONE.get(name, ())}


def resolve(name: str, value: str | Path | None, default: str = "default") -> Path:
    """The file an option of folder `name` means: an existing file as given, else the shipped file
    of that name (`sim` or `sim.toml` -> events/sim.toml); None is the shipped `default`. A path
    with a folder in it is returned as given (its loader says why it cannot be read); a bare name
    that is neither is a ConfigError naming the shipped ones."""
    from .errors import ConfigError

    if value is None:
        value = default
    p = Path(value)
    if p.is_file() or p.parent != Path("."):
        return p
    known = shipped(name)
    stem = p.stem if p.suffix == ".toml" else p.name
    if stem in known:
        return known[stem]
    kind = KINDS[name]
    raise ConfigError(f"{kind} {str(value)!r} is neither a file nor a shipped {kind} "
                      f"(shipped: {', '.join(known) or 'none'})")

"""Names that enter the store from users: sensors, sites, site objects.

One rule for all of them, checked at the one place each enters (the command line, a GeoJSON
file): letters, digits, '_', '.' and '-', at most MAX_NAME_LEN characters, no '..' and no leading
'.' or '-'. A name is used in track ids ('SENSOR:ID'), file names and SQL literals, so a newline,
a path separator or a 5,000-character name is refused rather than escaped everywhere it goes.
"""

from __future__ import annotations

import re

from .errors import InputError

MAX_NAME_LEN = 64
NAME_RE = re.compile(r"[A-Za-z0-9_.\-]+")


def check_name(name, what: str = "name") -> str:
    """`name` if it is a valid name of `what` ('sensor', 'site', 'object'); else InputError saying why."""
    if not isinstance(name, str):
        raise InputError(f"{what} name {name!r}: expected text, got {type(name).__name__}")
    shown = repr(name if len(name) <= 80 else name[:80] + "...")
    if not name:
        raise InputError(f"{what} name '': expected a non-empty name")
    if len(name) > MAX_NAME_LEN:
        raise InputError(f"{what} name {shown}: {len(name)} characters, expected at most {MAX_NAME_LEN}")
    if not NAME_RE.fullmatch(name):
        bad = sorted({c for c in name if not NAME_RE.fullmatch(c)})
        raise InputError(f"{what} name {shown}: {', '.join(map(repr, bad[:5]))} not allowed; expected letters, "
                         "digits, '_', '.' and '-' only")
    if ".." in name:
        raise InputError(f"{what} name {shown}: '..' not allowed")
    if name[0] in ".-":
        raise InputError(f"{what} name {shown}: must not start with {name[0]!r}")
    return name

"""Type II events (track x track): MEET and FOLLOW."""

from __future__ import annotations


def extract(b, out) -> None:
    return None

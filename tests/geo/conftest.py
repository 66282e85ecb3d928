"""Shared fixtures for the georegistration tests: the read-only shared data directory."""

from __future__ import annotations

from pathlib import Path

import pytest

# The corpus lives beside the project root and is read in place, never copied into the repo.
SHARED_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """/work/shared/data (or wherever `shared/` sits beside the checkout); skips if absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data directory {SHARED_DATA} is not present")
    return SHARED_DATA

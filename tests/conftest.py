"""Shared fixtures: the real data beside the repo, CLI runners, small stores."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import IDENTITY_H, need_shared, run_cli


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data beside the project root (helpers.SHARED_DATA); skips with a reason if absent."""
    return need_shared()


@pytest.fixture
def cli():
    return run_cli


@pytest.fixture
def store(tmp_path) -> Path:
    """An empty store with one sensor 'cam' whose homography is the identity (pixels = metres)."""
    s = tmp_path / "store"
    run_cli("init", s, "--origin", "49.8728,8.6512,150", check=0)
    h = tmp_path / "H.txt"
    h.write_text(IDENTITY_H)
    run_cli("sensor", "add", s, "cam", "--homography", h, check=0)
    return s

"""Fixtures shared by every test package."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"


@pytest.fixture
def repo_root() -> Path:
    """The project's root folder."""
    return REPO_ROOT


@pytest.fixture
def shared_data() -> Path:
    """`../shared/data` beside the project; tests that need real data fail loudly when it is absent."""
    assert SHARED_DATA.is_dir(), f"{SHARED_DATA} is missing: the Swan data must sit in ../shared/data"
    return SHARED_DATA

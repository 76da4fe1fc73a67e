"""Shared test fixtures: the public gait recordings beside the checkout, and fixed seeds."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def _shared_data_dir() -> Path:
    env = os.environ.get("EXOCTRL_SHARED_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (or $EXOCTRL_SHARED_DATA); tests that need it skip when it is absent."""
    path = _shared_data_dir()
    if not path.is_dir():
        pytest.skip(f"public gait recordings not found at {path} (set EXOCTRL_SHARED_DATA)")
    return path

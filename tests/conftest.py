"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_dir() -> Path | None:
    """`../shared` beside the checkout (or $PUSHPICK_SHARED), when present."""
    cand = Path(os.environ.get("PUSHPICK_SHARED", REPO.parent / "shared"))
    return cand if cand.is_dir() else None


@pytest.fixture(scope="session")
def mit_push_dir() -> Path:
    base = shared_dir()
    d = base / "data" / "mit_push" if base else None
    if d is None or not d.is_dir():
        pytest.skip("../shared/data/mit_push is not present on this machine")
    return d

"""Shared fixtures. Tests that need ``../shared`` (the paper's maps, upstream reference data) skip
with a printed reason when it is absent, as in a user's fresh clone."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def shared_path(*parts: str) -> Path:
    """Path inside ``../shared``; skips the calling test (with the reason) if it is missing."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"needs {p} (the shared reference material beside the checkout); not present")
    return p


@pytest.fixture(scope="session")
def general1_map():
    from megadagger.tracks import OccupancyMap

    return OccupancyMap.from_yaml(shared_path("tracks", "General1", "General1_map.yaml"))

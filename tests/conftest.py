"""Shared fixtures. Tests that need ``../shared`` (the paper's maps, upstream reference data) skip
with a printed reason when it is absent, as in a user's fresh clone."""

from __future__ import annotations

import os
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


@pytest.fixture(autouse=True)
def _restore_process_state():
    """After each test: ``os.environ`` and PyTorch's thread count as they were before it.

    A test that changes the process environment (a numerics mode, ``MEGADAGGER_SGEMM``) or the
    thread count must not leak it into later tests, nor into the subprocesses they start.
    """
    import torch

    env = dict(os.environ)
    threads = torch.get_num_threads()
    yield
    if dict(os.environ) != env:
        os.environ.clear()
        os.environ.update(env)
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)

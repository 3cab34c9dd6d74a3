"""Shared test settings and fixtures: one thread (two OpenMP threads on two shared cores can
stall); the read-only shared maps; the expensive reference runs, computed once."""

from pathlib import Path

import pytest
import torch

from helpers import mixed_host_run as _mixed_host_run

torch.set_num_threads(1)

SHARED_MAPS = Path(__file__).resolve().parents[2] / "shared" / "maps"


@pytest.fixture
def shared_maps() -> Path:
    """The read-only Moving AI maps beside the checkout (skips where absent)."""
    if not SHARED_MAPS.is_dir():
        pytest.skip("../shared/maps is not present")
    return SHARED_MAPS


@pytest.fixture(scope="session")
def mixed_host_run():
    """:func:`helpers.mixed_host_run`, run once for the whole session (test_fast_path and
    test_capture both compare against it); tests only read it."""
    return _mixed_host_run()

"""Shared test settings: one thread (two OpenMP threads on two shared cores can stall)."""

from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

SHARED_MAPS = Path(__file__).resolve().parents[2] / "shared" / "maps"


@pytest.fixture
def shared_maps() -> Path:
    """The read-only Moving AI maps beside the checkout (skips where absent)."""
    if not SHARED_MAPS.is_dir():
        pytest.skip("../shared/maps is not present")
    return SHARED_MAPS

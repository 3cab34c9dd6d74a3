"""Checks of input shared by the world's modules.

Example:
    >>> _as_cell(torch.tensor([2, 1]), "goal")
    (2, 1)
"""

from __future__ import annotations

import torch

__all__: list[str] = []

Cell = tuple[int, int]


def _as_cell(value: object, what: str) -> Cell:
    """Convert ``value`` to an ``(x, y)`` tuple of Python ints (ValueError otherwise)."""
    if isinstance(value, torch.Tensor):
        value = value.tolist()
    try:
        x, y = value  # type: ignore[misc]
        xi, yi = int(x), int(y)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be an (x, y) pair of integers, got {value!r}") from None
    if xi != x or yi != y:
        raise ValueError(f"{what} must be an (x, y) pair of integers, got {value!r}")
    return (xi, yi)

"""Checks of user input shared by the world's modules and the TorchRL env (torch and numpy).

:func:`is_int` tells an integer (Python, numpy or a 0-d integer tensor, never a bool) from
anything else; :func:`parse_per_env` turns a scalar, a sequence or a tensor into a 1-D
per-env tensor with errors that name the argument.

Example:
    >>> is_int(3), is_int(3.0), is_int(True)
    (True, False, False)
    >>> parse_per_env([0.0, 0.5], "slip_prob", torch.float32, "cpu").tolist()
    [0.0, 0.5]
"""

from __future__ import annotations

import numbers

import numpy as np
import torch

__all__ = ["is_int", "parse_per_env"]

Cell = tuple[int, int]
#: the range of an int64 tensor entry
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


def is_int(v) -> bool:
    """True for an integer: a Python or numpy integer, or a 0-d integer tensor (never a bool).

    Example:
        >>> is_int(np.int64(2)), is_int(torch.tensor(2)), is_int(torch.tensor([2])), is_int(np.bool_(1))
        (True, True, False, False)
    """
    if isinstance(v, torch.Tensor):
        return v.dim() == 0 and not v.dtype.is_floating_point and not v.dtype.is_complex and v.dtype != torch.bool
    return isinstance(v, (numbers.Integral, np.integer)) and not isinstance(v, (bool, np.bool_))


def parse_per_env(value, name: str, dtype: torch.dtype, device) -> torch.Tensor:
    """A 1-D tensor ``[n]`` of ``dtype`` on ``device`` from a scalar (n = 1), a sequence or a tensor.

    With ``dtype=torch.int64`` every entry must be an integer (:func:`is_int`; integer
    tensors only), otherwise a real number (no bools). TypeError for a wrong type or
    dtype, ValueError for an empty list or a tensor of more than one dimension; the
    message names ``name``.

    Example:
        >>> parse_per_env(7, "max_steps", torch.int64, "cpu").tolist()
        [7]
        >>> parse_per_env(np.array([1, 2]), "seeds", torch.int64, "cpu").tolist()
        [1, 2]
        >>> parse_per_env([1.5], "max_steps", torch.int64, "cpu")
        Traceback (most recent call last):
        ...
        TypeError: max_steps must be an integer or a list/tensor of them, got 1.5
    """
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(value.copy())
    if isinstance(value, torch.Tensor):
        if dtype == torch.int64:
            _check_int_tensor(value, name)
        elif value.dtype == torch.bool or value.dtype.is_complex:
            raise TypeError(f"{name} must hold real numbers, got dtype {value.dtype}")
        t = value.to(device=device, dtype=dtype).reshape(-1) if value.dim() <= 1 else None
        if t is None or t.numel() == 0:
            raise ValueError(f"{name} must be a scalar or a 1-D tensor [B], got shape {tuple(value.shape)}")
        return t
    items = list(value) if isinstance(value, (list, tuple)) else [value]
    if not items:
        raise ValueError(f"{name}: got an empty list")
    for v in items:
        ok = is_int(v) if dtype == torch.int64 else (isinstance(v, (numbers.Real, np.number)) and not isinstance(v, (bool, np.bool_)))
        if not ok:
            kind = "an integer" if dtype == torch.int64 else "a number"
            raise TypeError(f"{name} must be {kind} or a list/tensor of them, got {v!r}")
        if dtype == torch.int64 and not INT64_MIN <= int(v) <= INT64_MAX:
            raise ValueError(f"{name} must fit in int64, got {int(v)}")
    return torch.tensor([float(v) if dtype != torch.int64 else int(v) for v in items], dtype=dtype, device=device)


def _check_int_tensor(t: torch.Tensor, name: str) -> None:
    """TypeError unless ``t`` holds integers (not floats, complex numbers or bools)."""
    if t.dtype.is_floating_point or t.dtype.is_complex or t.dtype == torch.bool:
        raise TypeError(f"{name} must hold integers, got dtype {t.dtype}")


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

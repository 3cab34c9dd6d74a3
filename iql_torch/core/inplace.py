"""One scattered in-place write, fast when eager and copy-free under ``torch.compile``.

The step writes into large state tensors at one position per env (a Q entry, a chain
slot, a visit count, a history cell). Eager torch is fastest writing through the flat
view with a precomputed flat index (``t.view(-1)[flat] = v``: 2-3x faster on the CPU than
multi-dimensional advanced indexing). Under ``torch.compile`` a write through a *view* of
a graph input makes inductor copy the whole tensor in and out of the graph (two passes
over a 21 GB Q-table at B = 2^20), while the same write with a multi-dimensional index on
the tensor itself is done in place. :func:`put_` picks the form; both write the same
values to the same places.

Example:
    >>> import torch
    >>> t = torch.zeros(2, 3)
    >>> rows, cols = torch.tensor([0, 1]), torch.tensor([2, 0])
    >>> put_(t, (rows, cols), torch.tensor([5.0, 7.0]), flat=rows * 3 + cols)
    >>> t.tolist()
    [[0.0, 0.0, 5.0], [7.0, 0.0, 0.0]]
"""

from __future__ import annotations

import torch

__all__ = ["put_"]


def put_(t: torch.Tensor, index: tuple, value: torch.Tensor, flat: torch.Tensor | None = None) -> None:
    """``t[index] = value`` in place; ``flat``, the same positions in ``t.view(-1)``, if known.

    ``index`` holds one int64 tensor per dimension of ``t`` (no duplicate positions).
    Eager with ``flat`` and a contiguous ``t``: written through the flat view; otherwise
    (``torch.compile`` tracing, or no ``flat``): ``t.index_put_(index, value)``.

    Example:
        >>> t = torch.zeros(4)
        >>> put_(t, (torch.tensor([3]),), torch.tensor([1.0])); t.tolist()
        [0.0, 0.0, 0.0, 1.0]
    """
    if flat is not None and t.is_contiguous() and not torch.compiler.is_compiling():
        t.view(-1)[flat] = value
    else:
        t.index_put_(index, value.to(t.dtype))

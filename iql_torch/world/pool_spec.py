"""A random map pool's spec, ``random:HxW:DENSITY``, read and checked (no torch, so the command line checks
``--pool`` before it imports torch).

Example:
    >>> random_pool_spec("random:16x12:0.25")
    (16, 12, 0.25)
"""

from __future__ import annotations

from iql_torch.core.numeric import ascii_float, ascii_int

__all__ = ["random_pool_spec"]


def random_pool_spec(spec: str) -> tuple[int, int, float]:
    """``(height, width, density)`` of a ``random:HxW:DENSITY`` pool spec; ValueError naming the spec
    where it is malformed or its maps would hold too few free neighbour pairs to draw a start and a goal.

    Example:
        >>> random_pool_spec("random:16:0.2")
        Traceback (most recent call last):
        ...
        ValueError: pool spec 'random:16:0.2': expected random:HxW:DENSITY (e.g. random:16x16:0.2), with H, W integers >= 1 and DENSITY in [0, 1)
    """
    bad = ValueError(f"pool spec {spec!r}: expected random:HxW:DENSITY (e.g. random:16x16:0.2), with H, W integers "
                     f">= 1 and DENSITY in [0, 1)")
    parts = spec.split(":")
    if len(parts) != 3 or parts[0] != "random" or parts[1].count("x") != 1:
        raise bad
    h, w = parts[1].split("x")
    try:
        height, width, density = ascii_int(h), ascii_int(w), ascii_float(parts[2])
    except ValueError:
        raise bad from None
    if height < 1 or width < 1 or not 0.0 <= density < 1.0:
        raise bad
    pairs = (height * (width - 1) + width * (height - 1)) * (1.0 - density) ** 2
    if pairs < 1.0:  # then most draws have no start and goal; at >= 1, 16 failed draws in a row are ~1e-7
        raise ValueError(f"pool spec {spec!r}: at density {density:g} a {height}x{width} map has {pairs:.2g} pairs "
                         f"of free neighbour cells on average, too few to draw a start and a goal; lower the "
                         f"density")
    return height, width, density

"""Action sets as bit masks: the fused trainer's fast form of legal-move and candidate masks.

A set of at most 8 actions is one uint8 (bit ``a`` set = action ``a`` in the set). Small
lookup tables then replace the [B, A] boolean work of the general code with one gather
per env, which matters on the CPU, where reductions over a trailing dimension of 8 and
boolean ``where`` on [B, A] tensors are slow:

* :func:`choose_bits` is :func:`~iql_torch.core.rng.choose_index` on the set, with the
  empty set read as "all A actions" (the fallback every caller applies);
* :meth:`BitTables.neg` gives an additive mask (``-0.0`` for members, ``-inf`` else),
  so a masked max or argmax is ``(q + neg).amax(-1)``: adding ``-0.0`` leaves every
  float, signed zeros included, unchanged, so the values are exactly those of
  ``q.masked_fill(~legal, -inf)``.

Every function here gives exactly the numbers of its boolean counterpart; the tests check
all 256 sets.

Example:
    >>> import torch
    >>> legal = torch.tensor([[False, True, True, False, False, False, False, False]])
    >>> b = pack(legal)
    >>> b.tolist(), choose_bits(b, torch.tensor([0.9]), 8).tolist()
    ([6], [2])
"""

from __future__ import annotations

import torch

from .rng import choose_index  # noqa: F401 -- the doctests compare with it

__all__ = ["MAX_ACTIONS", "pack", "unpack", "BitTables", "bit_tables", "choose_bits"]

#: the most actions a uint8 set holds
MAX_ACTIONS = 8

_TABLES: dict = {}


def pack(mask: torch.Tensor) -> torch.Tensor:
    """uint8 [...] bit sets from a bool mask [..., A] (A <= 8).

    Example:
        >>> pack(torch.tensor([[True, False, True, False]])).tolist()
        [5]
    """
    a = mask.shape[-1]
    if a > MAX_ACTIONS:
        raise ValueError(f"bit sets hold at most {MAX_ACTIONS} actions, got {a}")
    w = torch.tensor([1 << i for i in range(a)], dtype=torch.int32, device=mask.device)
    return (mask.to(torch.int32) * w).sum(-1).to(torch.uint8)


def unpack(bits: torch.Tensor, n_actions: int) -> torch.Tensor:
    """bool [..., A] masks from uint8 bit sets.

    Example:
        >>> unpack(torch.tensor([5], dtype=torch.uint8), 4).tolist()
        [[True, False, True, False]]
    """
    shifts = torch.arange(n_actions, dtype=torch.int32, device=bits.device)
    return ((bits.to(torch.int32).unsqueeze(-1) >> shifts) & 1).to(torch.bool)


class BitTables:
    """Lookup tables over all 256 sets, for ``n_actions`` actions on one device.

    Attributes (indexed by the set, an int64 or uint8 value):
        members: bool [256, A], the set as a mask, the empty set read as all actions.
        count: int64 [256], the size of ``members``.
        kth: int64 [256 * 8], ``kth[8 * s + k]`` is the k-th action of ``members[s]``.
        neg_table: float32 [256, A], ``-0.0`` for members, ``-inf`` else.
    """

    def __init__(self, n_actions: int, device=None):
        if not 1 <= n_actions <= MAX_ACTIONS:
            raise ValueError(f"bit sets hold 1 to {MAX_ACTIONS} actions, got {n_actions}")
        self.n_actions = n_actions
        sets = torch.arange(256, dtype=torch.int64)
        m = unpack(sets, n_actions)
        m = m | ~m.any(-1, keepdim=True)  # the empty set (and bits >= A only) means all actions
        self.members = m.to(device)
        self.count = m.sum(-1).to(device)
        kth = torch.zeros(256, MAX_ACTIONS, dtype=torch.int64)
        for s in range(256):
            idx = m[s].nonzero().flatten()
            kth[s, : idx.numel()] = idx
        self.kth = kth.flatten().to(device)
        self.neg_table = torch.where(m, -0.0, float("-inf")).to(torch.float32).to(device)

    def neg(self, bits: torch.Tensor) -> torch.Tensor:
        """float32 [B, A] additive masks of sets [B]."""
        return self.neg_table.index_select(0, bits.to(torch.int64))


def bit_tables(n_actions: int, device=None) -> BitTables:
    """The cached :class:`BitTables` for ``n_actions`` on ``device``.

    Example:
        >>> bit_tables(8).count[0b1011].item()
        3
    """
    key = (str(torch.device(device) if device is not None else torch.device("cpu")), n_actions)
    t = _TABLES.get(key)
    if t is None:
        t = _TABLES[key] = BitTables(n_actions, device)
    return t


def choose_bits(bits: torch.Tensor, u: torch.Tensor, n_actions: int) -> torch.Tensor:
    """The ``floor(u * n)``-th action of each set (int64 [B]); an empty set means all actions.

    Exactly ``choose_index(mask | ~mask.any(-1), u)`` for the sets' masks.

    Example:
        >>> m = torch.tensor([[False, True, True, False]])
        >>> u = torch.tensor([0.6])
        >>> choose_bits(pack(m), u, 4).item() == choose_index(m, u).item() == 2
        True
    """
    t = bit_tables(n_actions, bits.device)
    b = bits.to(torch.int64)
    n = t.count[b]
    k = (u * n).long().clamp_max((n - 1).clamp_min(0))
    return t.kth[b * MAX_ACTIONS + k]


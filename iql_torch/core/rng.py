"""Counter-based random numbers, one independent stream per env.

Every random draw in the library is ``uniform(seed, counter, lane)``: a hash of the env's
seed, the env's own step counter and a *lane* naming what the draw is for, so an env's
numbers do not depend on its batch, the device or the driver (docs/design.md's random-number
protocol).

The hash is three rounds of a 32-bit integer mixer evaluated in int64 arithmetic with
multipliers below 2**31, so no intermediate product overflows. Outputs are multiples of
2**-24 in [0, 1), exactly representable in float32. Seeds are folded to 32 bits
(``seed ^ (seed >> 32)``), so use seeds in [0, 2**32): two seeds that fold to the same
value share a stream (0 and 2**32 + 1, for instance).

Example:
    >>> import torch
    >>> seed = torch.tensor([0, 1]); counter = torch.tensor([5, 5])
    >>> u = uniform(seed, counter, Lane.EXPLORE)
    >>> bool(((u >= 0) & (u < 1)).all()), bool(u[0] != u[1])
    (True, True)
"""

from __future__ import annotations

import enum

import torch

__all__ = ["Lane", "uniform", "uniform_scalar", "choose_index"]

_M32 = 0xFFFFFFFF
_MUL = 0x45D9F3B  # < 2**31: products of a 32-bit value stay below 2**63
_GOLD = 0x9E3779B


class Lane(enum.IntEnum):
    """What a random draw is used for; each lane is an independent stream per env.

    Example:
        >>> int(Lane.SLIP)
        2
    """

    EXPLORE = 0  #: the epsilon coin of action selection
    CHOICE = 1  #: which random action among the candidates
    SLIP = 2  #: whether a stochastic move slips
    SLIP_DIR = 3  #: to which neighbouring heading it slips
    START = 4  #: a random start cell at reset
    PAIR = 5  #: a (start, goal) pair of a pool at reset (the goal, for all-pairs pools)
    PAIR_START = 6  #: the start in the drawn goal's component (all-pairs pools)
    SPLIT = 7  #: the hash ranking pairs in world.split_pairs (keyed by the pair, not a step)
    MAP_CELL = 8  #: whether a cell of a random map is blocked (world.pools: keyed by the reset's counter and the cell)
    MAP_GOAL = 9  #: the goal on a freshly drawn random map (world.pools)
    MAP_START = 10  #: the start in the goal's component on a freshly drawn random map (world.pools)
    MAP_ROW = 11  #: which (map, start, goal) row of a map-file pool a reset plays (world.pools)
    PLAN = 12  #: Dyna-Q's visited pair of a planning step (core.planning: keyed by counter * N + j)


def _mix32(x: torch.Tensor) -> torch.Tensor:
    x = x ^ (x >> 16)
    x = (x * _MUL) & _M32
    x = x ^ (x >> 16)
    x = (x * _MUL) & _M32
    return x ^ (x >> 16)


def uniform(seed: torch.Tensor, counter: torch.Tensor, lane) -> torch.Tensor:
    """Uniform floats in [0, 1), one per element, from (seed, counter, lane).

    Args:
        seed: int64 tensor of per-env seeds.
        counter: int64 tensor (broadcastable with ``seed``) of per-env step counters.
        lane: a :class:`Lane` (or small int) naming the purpose of the draw, or an int64
            tensor of lanes broadcastable with seed and counter (several lanes in one
            call: ``uniform(seed[:, None], counter[:, None], lanes)`` gives [B, L]).

    Returns:
        float32 tensor on ``seed``'s device.

    Example:
        >>> u = uniform(torch.tensor([3]), torch.tensor([0]), Lane.CHOICE)
        >>> u.dtype, u.shape
        (torch.float32, torch.Size([1]))
        >>> both = uniform(torch.tensor([[3]]), torch.tensor([[0]]), torch.tensor([int(Lane.EXPLORE), int(Lane.CHOICE)]))
        >>> bool(both[0, 1] == u[0])
        True
    """
    if seed.dtype != torch.int64 or counter.dtype != torch.int64:
        raise TypeError(
            f"uniform() needs int64 seed and counter, got {seed.dtype} and {counter.dtype}"
        )
    seed = (seed ^ (seed >> 32)) & _M32
    lane = lane + 1 if isinstance(lane, torch.Tensor) else int(lane) + 1
    k = _mix32(((counter >> 32) + lane * _GOLD) & _M32)
    h = _mix32((counter & _M32) ^ k)
    h = _mix32(h ^ seed)
    return (h >> 8).to(torch.float32) * (1.0 / (1 << 24))


def _mix32_int(x: int) -> int:
    x ^= x >> 16
    x = (x * _MUL) & _M32
    x ^= x >> 16
    x = (x * _MUL) & _M32
    return x ^ (x >> 16)


def uniform_scalar(seed: int, counter: int, lane: int) -> float:
    """The same draw as :func:`uniform` for one env, in plain Python (for references).

    Example:
        >>> uniform_scalar(3, 0, Lane.CHOICE) == float(uniform(torch.tensor([3]), torch.tensor([0]), Lane.CHOICE))
        True
    """
    seed = (seed ^ (seed >> 32)) & _M32
    k = _mix32_int(((counter >> 32) + (int(lane) + 1) * _GOLD) & _M32)
    h = _mix32_int((counter & _M32) ^ k)
    h = _mix32_int(h ^ seed)
    return (h >> 8) / float(1 << 24)


def choose_index(candidates: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Pick the ``floor(u * n)``-th True entry of each row of a bool mask.

    Rows with no True entry return 0. This is the one way the library turns a uniform
    number into a choice among candidate actions or cells.

    Args:
        candidates: bool [..., K].
        u: float [...] in [0, 1).

    Example:
        >>> m = torch.tensor([[False, True, True, False]])
        >>> choose_index(m, torch.tensor([0.0])).item(), choose_index(m, torch.tensor([0.99])).item()
        (1, 2)
    """
    n = candidates.sum(-1)
    k = (u * n).long().clamp_max((n - 1).clamp_min(0))
    csum = candidates.cumsum(-1)
    # first position whose running count exceeds k and that is a candidate
    hit = candidates & (csum == (k + 1).unsqueeze(-1))
    return hit.to(torch.int8).argmax(-1)

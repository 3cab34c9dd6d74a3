"""Model-based planning updates: Dyna-Q (Sutton 1990) and prioritized sweeping (Moore &
Atkeson 1993), batched over envs, as pure functions on a :class:`PlanModel`.

Each env learns a deterministic model of the transitions it has taken (flat index
``k = s * A + a``): ``next[b, k]`` (-1 unknown), ``reward[b, k]`` and ``terminal[b, k]``.
A planning update of ``k`` is the Q-learning backup on the model in the float32 op order of
:mod:`~iql_torch.core.td`; docs/large-maps.md gives the Dyna-Q draw and the prioritized
sweeping queue. Nothing here syncs with the host: every choice is a masked tensor op.

Example:
    >>> m = PlanModel.empty(1, 3, 1)
    >>> q = torch.zeros(1, 3, 1); legal = torch.ones(1, 3, 1, dtype=torch.bool); on = torch.tensor([True])
    >>> for s in (0, 1):   # 0 -> 1 -> 2 (the goal), reward -1
    ...     record(m, on, torch.tensor([s]), torch.tensor([s + 1]), torch.tensor([-1.0]), torch.tensor([s == 1]))
    >>> push(m, on, torch.tensor([1]), torch.tensor([1.0]), torch.tensor([0.0]))
    >>> for _ in range(2):
    ...     plan_step(q, m, on, legal, torch.tensor([0]), 3, torch.tensor([1.0]), torch.tensor([1.0]),
    ...               torch.tensor([0.0]))
    >>> q.flatten().tolist(), m.count.tolist()
    ([-2.0, -1.0, 0.0], [2])
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .rng import Lane, uniform
from .td import masked_max, td_update

__all__ = ["PlanModel", "record", "push", "random_pairs", "plan_step"]


@dataclass
class PlanModel:
    """The learned model, the visited list and the priorities of B envs (``K = S * A`` pairs).

    Attributes:
        next: int64 [B, K] the next cell of each pair (-1: never taken).
        reward: float32 [B, K] the last reward observed.
        terminal: bool [B, K] whether the next cell was the goal.
        visited: int64 [B, K] the pairs taken, in first-visit order (the first ``count``).
        count: int64 [B] how many pairs each env has taken.
        priority: float32 [B, K] prioritized sweeping's queue (0: not queued).

    Memory: ``B * K * 25`` bytes.

    Example:
        >>> PlanModel.empty(2, 4, 8).next.shape
        torch.Size([2, 32])
    """

    next: torch.Tensor
    reward: torch.Tensor
    terminal: torch.Tensor
    visited: torch.Tensor
    count: torch.Tensor
    priority: torch.Tensor

    @classmethod
    def empty(cls, batch: int, n_cells: int, n_actions: int, device=None) -> "PlanModel":
        """An empty model (nothing taken, nothing queued).

        Example:
            >>> int(PlanModel.empty(1, 2, 4).next.min())
            -1
        """
        k = n_cells * n_actions
        return cls(
            next=torch.full((batch, k), -1, dtype=torch.int64, device=device),
            reward=torch.zeros(batch, k, dtype=torch.float32, device=device),
            terminal=torch.zeros(batch, k, dtype=torch.bool, device=device),
            visited=torch.zeros(batch, k, dtype=torch.int64, device=device),
            count=torch.zeros(batch, dtype=torch.int64, device=device),
            priority=torch.zeros(batch, k, dtype=torch.float32, device=device),
        )


def _col(t: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    return t.gather(1, k.unsqueeze(1)).squeeze(1)


def _set(t: torch.Tensor, k: torch.Tensor, mask: torch.Tensor, value: torch.Tensor) -> None:
    """``t[b, k[b]] = value[b]`` where ``mask`` (in place)."""
    k = k.unsqueeze(1)
    t.scatter_(1, k, torch.where(mask, value.to(t.dtype), t.gather(1, k).squeeze(1)).unsqueeze(1))


def record(model: PlanModel, mask, k, next_cell, reward, terminated) -> None:
    """Learn the transition ``k -> next_cell`` of the ``mask`` envs (appending ``k`` to the
    visited list on its first visit).

    Example:
        >>> m = PlanModel.empty(1, 2, 2)
        >>> record(m, torch.tensor([True]), torch.tensor([3]), torch.tensor([0]), torch.tensor([-1.0]),
        ...        torch.tensor([False]))
        >>> m.next.tolist(), m.visited[0, :1].tolist(), m.count.tolist()
        ([[-1, -1, -1, 0]], [3], [1])
    """
    new = mask & (_col(model.next, k) < 0)
    slot = model.count.clamp_max(model.visited.shape[1] - 1)
    _set(model.visited, slot, new, k)
    model.count += new.to(torch.int64)
    _set(model.next, k, mask, next_cell)
    _set(model.reward, k, mask, reward)
    _set(model.terminal, k, mask, terminated)


def push(model: PlanModel, mask, k, p, theta) -> None:
    """Queue pair ``k`` with priority ``P = max(P, p)`` where ``mask`` and ``p > theta``.

    Example:
        >>> m = PlanModel.empty(1, 1, 2); on = torch.tensor([True])
        >>> push(m, on, torch.tensor([1]), torch.tensor([0.5]), torch.tensor([0.1]))
        >>> push(m, on, torch.tensor([1]), torch.tensor([0.3]), torch.tensor([0.1]))
        >>> m.priority.tolist()
        [[0.0, 0.5]]
    """
    ok = mask & (p > theta)
    _set(model.priority, k, ok, torch.maximum(_col(model.priority, k), p))


def random_pairs(model: PlanModel, seed, key) -> torch.Tensor:
    """Dyna-Q's draw: ``visited[b, floor(u * count)]`` (clamped), ``u = uniform(seed, key, Lane.PLAN)``.

    Example:
        >>> m = PlanModel.empty(1, 2, 1); m.visited[0, :2] = torch.tensor([1, 0]); m.count += 2
        >>> int(random_pairs(m, torch.tensor([0]), torch.tensor([7]))) in (0, 1)
        True
    """
    u = uniform(seed, key, Lane.PLAN)
    n = model.count
    i = (u * n).long().clamp_max((n - 1).clamp_min(0))
    return _col(model.visited, i)


def _legal_rows(legal, map_index, cells):
    return legal[map_index, cells]  # [B, A]


def _value(q, legal, map_index, cells):
    """``max_{legal b} Q(cell, b)`` per env."""
    rows = q[torch.arange(q.shape[0], device=q.device), cells]
    return masked_max(rows, _legal_rows(legal, map_index, cells))


def _target(model, k, value, gamma):
    r = _col(model.reward, k)
    term = _col(model.terminal, k)
    return r + torch.where(term, torch.zeros_like(value), gamma * value)


def plan_step(q, model: PlanModel, mask, legal, map_index, width: int, alpha, gamma, theta,
              k: torch.Tensor | None = None) -> None:
    """One planning update of the ``mask`` envs, in place.

    ``k`` given (Dyna-Q: :func:`random_pairs`): back up those pairs. ``k`` None
    (prioritized sweeping): pop each env's largest priority, back it up and queue its
    model predecessors (``p > theta``). Envs with nothing known or queued do nothing.
    ``legal``: bool [M, S, A]; ``map_index``: int64 [B]; ``alpha``, ``gamma``, ``theta``:
    float [B] (``theta`` unused by Dyna-Q).

    Example:
        >>> m = PlanModel.empty(1, 2, 1); on = torch.tensor([True])
        >>> record(m, on, torch.tensor([0]), torch.tensor([1]), torch.tensor([-1.0]), torch.tensor([True]))
        >>> q = torch.zeros(1, 2, 1); legal = torch.ones(1, 2, 1, dtype=torch.bool)
        >>> plan_step(q, m, on, legal, torch.tensor([0]), 2, torch.tensor([0.5]), torch.tensor([1.0]),
        ...           torch.tensor([0.0]), k=torch.tensor([0]))
        >>> q.flatten().tolist()
        [-0.5, 0.0]
    """
    b, s_n, a_n = q.shape
    qf = q.view(b, s_n * a_n) if q.is_contiguous() else None
    prioritized = k is None
    if prioritized:
        k = model.priority.argmax(1)  # the first maximum: ties to the smallest index
        mask = mask & (_col(model.priority, k) > 0)
        _set(model.priority, k, mask, torch.zeros_like(alpha))
    else:
        mask = mask & (model.count > 0)
    nxt = _col(model.next, k)
    mask = mask & (nxt >= 0)
    nxt = nxt.clamp_min(0)
    target = _target(model, k, _value(q, legal, map_index, nxt), gamma)
    rows = torch.arange(b, device=q.device)
    s, a = k // a_n, k % a_n
    old = q[rows, s, a]
    new = torch.where(mask, td_update(old, target, alpha), old)
    if qf is not None:
        qf.scatter_(1, k.unsqueeze(1), new.unsqueeze(1))
    else:
        q[rows, s, a] = new
    if not prioritized:
        return
    # predecessors of s: cells within Chebyshev distance 1 (s included), every action
    y, x = s // width, s % width
    height = s_n // width
    d = torch.tensor([-1, 0, 1], device=q.device)
    py = (y.unsqueeze(1) + d.repeat_interleave(3).unsqueeze(0))  # [B, 9]
    px = (x.unsqueeze(1) + d.repeat(3).unsqueeze(0))
    inside = (py >= 0) & (py < height) & (px >= 0) & (px < width)
    pc = torch.where(inside, py * width + px, torch.zeros_like(py))
    pk = (pc.unsqueeze(2) * a_n + torch.arange(a_n, device=q.device)).reshape(b, -1)  # [B, 9A]
    ok = mask.unsqueeze(1) & inside.repeat_interleave(a_n, 1) & (model.next.gather(1, pk) == s.unsqueeze(1))
    v = _value(q, legal, map_index, s).unsqueeze(1)  # Q(s, .) after the update
    r = model.reward.gather(1, pk)
    term = model.terminal.gather(1, pk)
    t = r + torch.where(term, torch.zeros_like(r), gamma.unsqueeze(1) * v)
    qp = (qf if qf is not None else q.reshape(b, -1)).gather(1, pk)
    p = (t - qp).abs()
    ok &= p > theta.unsqueeze(1)
    model.priority.scatter_reduce_(1, pk, torch.where(ok, p, torch.zeros_like(p)), "amax")


"""The backtracking update: the memory matrix M and the batched reverse sweep.

Each env keeps the chain of its episode's transitions ``(s_t, a_t, r_t)`` in row ``b``
of three [B, L] buffers (``s_{t+1}`` is the next row entry, and the goal after the last
one). When an env reaches the goal its chain is swept in reverse, last transition first,
with the Q-learning update; each step bootstraps from the already-updated next state, so
the goal's reward reaches the start in one sweep (the paper's Alg. 2). The memory is then
cleared.

Sweeps are batched: :func:`reverse_steps` walks all selected chains in lockstep, one
chain position per iteration, masking chains that are shorter. That is exact per env,
because within one env the positions are visited strictly in reverse and different envs
never touch each other's Q-table. A neural learner uses :func:`reverse_steps` directly to
get reverse-ordered transitions and computes its own targets.

Example:
    >>> import torch
    >>> mem = ChainMemory.empty(batch=1, capacity=4)
    >>> for s, a in [(0, 0), (1, 0), (2, 0)]:  # a 4-cell corridor 0 -> 1 -> 2 -> 3 (goal)
    ...     mem.append(torch.tensor([True]), torch.tensor([s]), torch.tensor([a]), torch.tensor([-1.0]))
    >>> q = torch.zeros(1, 4, 1)
    >>> legal = torch.ones(1, 4, 1, dtype=torch.bool)
    >>> reverse_sweep(q, mem, torch.tensor([0]), legal, torch.tensor([0]), 0.5, 1.0)
    >>> q[0, :3, 0].tolist()   # the goal's information reached the start in one sweep
    [-0.875, -0.75, -0.5]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, NamedTuple

import torch

from .td import masked_max, td_update

__all__ = ["ChainMemory", "ReverseStep", "reverse_steps", "reverse_sweep"]


@dataclass
class ChainMemory:
    """Per-env transition chains (the paper's memory matrix M), [B, L] buffers.

    Attributes:
        states: int64 [B, L] cells s_t.
        actions: int64 [B, L] actions a_t.
        rewards: float32 [B, L] rewards r_{t+1}.
        length: int64 [B] number of stored transitions.

    Example:
        >>> m = ChainMemory.empty(2, 3)
        >>> m.append(torch.tensor([True, False]), torch.tensor([4, 5]), torch.tensor([1, 1]), torch.tensor([-1.0, -1.0]))
        >>> m.length.tolist()
        [1, 0]
    """

    states: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    length: torch.Tensor

    @classmethod
    def empty(cls, batch: int, capacity: int, device=None) -> "ChainMemory":
        """Zeroed memory for ``batch`` envs and chains of up to ``capacity`` transitions."""
        if capacity < 1:
            raise ValueError(f"memory capacity must be >= 1, got {capacity}")
        return cls(
            torch.zeros(batch, capacity, dtype=torch.int64, device=device),
            torch.zeros(batch, capacity, dtype=torch.int64, device=device),
            torch.zeros(batch, capacity, dtype=torch.float32, device=device),
            torch.zeros(batch, dtype=torch.int64, device=device),
        )

    @property
    def capacity(self) -> int:
        return self.states.shape[1]

    def append(self, mask: torch.Tensor, state, action, reward) -> None:
        """Store one transition for the envs where ``mask`` is True (in place).

        Raises if a chain would exceed the capacity (the step cap bounds an episode).
        """
        rows = torch.arange(self.length.shape[0], device=self.length.device)
        pos = self.length.clamp_max(self.capacity - 1)
        keep = ~mask
        self.states[rows, pos] = torch.where(keep, self.states[rows, pos], state)
        self.actions[rows, pos] = torch.where(keep, self.actions[rows, pos], action)
        self.rewards[rows, pos] = torch.where(keep, self.rewards[rows, pos], reward.to(self.rewards.dtype))
        self.length += mask.to(self.length.dtype)

    def clear(self, mask: torch.Tensor) -> None:
        """Forget the chains of the envs where ``mask`` is True."""
        self.length.masked_fill_(mask, 0)


class ReverseStep(NamedTuple):
    """One lockstep position of a reverse sweep, for the selected envs (all [N]).

    ``active`` marks chains long enough to have this position; ``last`` marks the final
    transition of a chain (whose next state is the goal: terminal, no bootstrap).
    """

    rows: torch.Tensor
    active: torch.Tensor
    state: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_state: torch.Tensor
    last: torch.Tensor


def reverse_steps(memory: ChainMemory, rows: torch.Tensor) -> Iterator[ReverseStep]:
    """Walk the chains of envs ``rows`` backwards, last transition first.

    Yields one :class:`ReverseStep` per chain position, from the longest chain's end to
    position 0. Inactive entries hold junk and must be masked by ``active``.

    Example:
        >>> m = ChainMemory.empty(1, 4)
        >>> for s in (7, 8):
        ...     m.append(torch.tensor([True]), torch.tensor([s]), torch.tensor([0]), torch.tensor([0.0]))
        >>> [(st.state.item(), st.last.item()) for st in reverse_steps(m, torch.tensor([0]))]
        [(8, True), (7, False)]
    """
    if rows.numel() == 0:
        return
    lengths = memory.length[rows]
    longest = int(lengths.max())
    cap = memory.capacity
    for k in range(longest - 1, -1, -1):
        kn = min(k + 1, cap - 1)
        yield ReverseStep(
            rows,
            k < lengths,
            memory.states[rows, k],
            memory.actions[rows, k],
            memory.rewards[rows, k],
            memory.states[rows, kn],
            lengths == k + 1,
        )


def reverse_sweep(
    q: torch.Tensor,
    memory: ChainMemory,
    rows: torch.Tensor,
    legal: torch.Tensor,
    map_index: torch.Tensor,
    alpha,
    gamma,
) -> None:
    """Backtracking update of the tabular Q [B, S, A] over the chains of envs ``rows``.

    Args:
        q: the batched Q-table, updated in place.
        memory: the chains; not cleared here (call ``memory.clear``).
        rows: int64 [N] env indices to sweep (each a chain that ended at the goal).
        legal: bool [M, S, A] legal-move table (``GridTables.legal``).
        map_index: int64 [B] each env's map.
        alpha, gamma: floats or per-env float [B] tensors.
    """
    if rows.numel() == 0:
        return
    alpha = torch.as_tensor(alpha, dtype=q.dtype, device=q.device).expand(q.shape[0])[rows]
    gamma = torch.as_tensor(gamma, dtype=q.dtype, device=q.device).expand(q.shape[0])[rows]
    maps = map_index[rows]
    for st in reverse_steps(memory, rows):
        next_q = q[rows, st.next_state]
        target = st.reward + torch.where(
            st.last, torch.zeros_like(st.reward), gamma * masked_max(next_q, legal[maps, st.next_state])
        )
        old = q[rows, st.state, st.action]
        q[rows, st.state, st.action] = torch.where(st.active, td_update(old, target, alpha), old)

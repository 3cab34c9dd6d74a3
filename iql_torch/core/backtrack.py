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

from .bits import MAX_ACTIONS, bit_tables, pack
from .inplace import put_
from .td import masked_max, td_update

__all__ = ["ChainMemory", "ReverseStep", "reverse_steps", "reverse_sweep", "sweep_position"]


@dataclass
class ChainMemory:
    """Per-env transition chains (the paper's memory matrix M), [B, L + 1] buffers.

    Attributes:
        states: [B, L + 1] cells s_t, int16 when the grid has at most 32767 cells (pass
            ``n_cells``), else int32.
        actions: int8 [B, L + 1] actions a_t.
        rewards: float32 [B, L + 1] rewards r_{t+1}.
        length: int64 [B] number of stored transitions.

    Column L is scratch: :meth:`append` sends the writes of masked-out envs there, so an
    append is three scatters and nothing else. Compact dtypes matter at scale: with
    B = 65536 and L = 2500 the chains take 1.1 GB instead of 3.3 GB in int64.
    :func:`reverse_steps` hands out int64 states and actions.

    Example:
        >>> m = ChainMemory.empty(2, 3)
        >>> m.append(torch.tensor([True, False]), torch.tensor([4, 5]), torch.tensor([1, 1]), torch.tensor([-1.0, -1.0]))
        >>> m.length.tolist(), m.capacity, m.states[0, 0].item()
        ([1, 0], 3, 4)
    """

    states: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    length: torch.Tensor

    @classmethod
    def empty(cls, batch: int, capacity: int, device=None, n_cells: int | None = None) -> "ChainMemory":
        """Zeroed memory for ``batch`` envs and chains of up to ``capacity`` transitions."""
        if capacity < 1:
            raise ValueError(f"memory capacity must be >= 1, got {capacity}")
        small = n_cells is not None and n_cells <= torch.iinfo(torch.int16).max
        shape = (batch, capacity + 1)
        return cls(
            torch.zeros(shape, dtype=torch.int16 if small else torch.int32, device=device),
            torch.zeros(shape, dtype=torch.int8, device=device),
            torch.zeros(shape, dtype=torch.float32, device=device),
            torch.zeros(batch, dtype=torch.int64, device=device),
        )

    @property
    def capacity(self) -> int:
        return self.states.shape[1] - 1

    def append(self, mask: torch.Tensor, state, action, reward) -> None:
        """Store one transition for the envs where ``mask`` is True (in place).

        A chain never exceeds the capacity (the step cap bounds an episode); a longer
        one would keep overwriting its last entry.
        """
        width = self.states.shape[1]
        rows = torch.arange(self.length.shape[0], device=self.length.device)
        pos = torch.where(mask, self.length.clamp_max(width - 2), width - 1)
        flat = rows * width + pos
        put_(self.states, (rows, pos), state.to(self.states.dtype), flat)
        put_(self.actions, (rows, pos), action.to(self.actions.dtype), flat)
        put_(self.rewards, (rows, pos), reward.to(self.rewards.dtype), flat)
        self.length += mask.to(self.length.dtype)

    def clear(self, mask: torch.Tensor) -> None:
        """Forget the chains of the envs where ``mask`` is True."""
        self.length.masked_fill_(mask, 0)


class ReverseStep(NamedTuple):
    """One lockstep position of a reverse sweep, for the selected envs (all [N]).

    ``active`` marks chains long enough to have this position; ``last`` marks the final
    transition of a chain (whose next state is the goal: terminal, no bootstrap).

    Example:
        >>> m = ChainMemory.empty(1, 4)
        >>> m.append(torch.tensor([True]), torch.tensor([5]), torch.tensor([2]), torch.tensor([-1.0]))
        >>> st = next(reverse_steps(m, torch.tensor([0])))
        >>> st.state.tolist(), st.action.tolist(), st.last.tolist()
        ([5], [2], [True])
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
    for k in range(longest - 1, -1, -1):
        yield ReverseStep(
            rows,
            k < lengths,
            memory.states[rows, k].long(),
            memory.actions[rows, k].long(),
            memory.rewards[rows, k],
            memory.states[rows, k + 1].long(),  # column L is scratch: always a valid index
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

    The chains are sorted longest first, so that at chain position k the chains still
    active are a prefix: each position updates only those (the work is the total length
    of the chains, not N times the longest). One host sync per call reads the lengths.

    Example:
        >>> m = ChainMemory.empty(2, 4)
        >>> m.append(torch.tensor([True, True]), torch.tensor([0, 1]), torch.tensor([0, 0]), torch.tensor([-1.0, -2.0]))
        >>> q = torch.zeros(2, 2, 1)
        >>> reverse_sweep(q, m, torch.tensor([1]), torch.ones(1, 2, 1, dtype=torch.bool), torch.zeros(2, dtype=torch.long), 0.5, 0.9)
        >>> q[:, :, 0].tolist()      # only env 1's chain was swept: Q(1, 0) = 0.5 * -2
        [[0.0, 0.0], [0.0, -1.0]]
    """
    if rows.numel() == 0:
        return
    n_actions = q.shape[-1]
    lengths = memory.length[rows]
    order = torch.argsort(lengths, descending=True, stable=True)
    rows, lengths = rows[order], lengths[order]
    host = lengths.tolist()
    longest = host[0]
    if longest == 0:
        return
    alpha = torch.as_tensor(alpha, dtype=q.dtype, device=q.device).expand(q.shape[0])[rows]
    gamma = torch.as_tensor(gamma, dtype=q.dtype, device=q.device).expand(q.shape[0])[rows]
    maps = map_index[rows]
    states = memory.states[rows, : longest + 1]  # the chains, compact, [N, longest + 1]
    actions = memory.actions[rows, :longest]
    rewards = memory.rewards[rows, :longest]
    flat_q = q.view(-1) if q.is_contiguous() else None
    if n_actions <= MAX_ACTIONS:  # [M * S] bit sets: a masked max is then a gather and an add
        legal_bits, bt = pack(legal).view(-1), bit_tables(n_actions, q.device)
    else:
        legal2 = legal.reshape(-1, n_actions)
    q_row = rows * q.shape[1]
    m_row = maps * legal.shape[1]
    n, total = 0, len(host)
    for k in range(longest - 1, -1, -1):
        while n < total and host[n] > k:  # the chains long enough to have position k: a prefix
            n += 1
        s = states[:n, k].long()
        a = actions[:n, k].long()
        nxt = states[:n, k + 1].long()
        r = rewards[:n, k]
        last = lengths[:n] == k + 1
        if flat_q is not None and n_actions <= MAX_ACTIONS:
            _chain_update(q, rows[:n], q_row[:n], s, a, r, nxt, last, legal_bits[m_row[:n] + nxt], bt,
                          alpha[:n], gamma[:n])
            continue
        next_q = flat_q.view(-1, n_actions).index_select(0, q_row[:n] + nxt) if flat_q is not None else q[rows[:n], nxt]
        if n_actions <= MAX_ACTIONS:
            best = (next_q + bt.neg(legal_bits[m_row[:n] + nxt])).amax(-1)  # masked_max, exactly
        else:
            best = masked_max(next_q, legal2.index_select(0, m_row[:n] + nxt))
        target = r + torch.where(last, torch.zeros_like(r), gamma[:n] * best)
        if flat_q is not None:
            sa = (q_row[:n] + s) * n_actions + a
            flat_q[sa] = td_update(flat_q[sa], target, alpha[:n])
        else:
            q[rows[:n], s, a] = td_update(q[rows[:n], s, a], target, alpha[:n])


def _chain_update(q, rows, q_row, s, a, r, nxt, last, next_bits, bt, alpha, gamma, active=None) -> None:
    """One backtracking update per env: ``Q(s, a) += alpha (r + gamma max_legal Q(s', .) - Q(s, a))``.

    The rule shared by :func:`reverse_sweep` and :func:`sweep_position`. ``q`` is the
    contiguous Q-table [B, S, A], ``rows`` the envs updated and ``q_row`` = ``rows * S``,
    ``last`` marks the chain's final transition (no bootstrap), ``next_bits`` the legal
    moves at ``s'`` as bit sets. With ``active``, inactive envs write their own
    ``Q(s, a)`` back unchanged.
    """
    n_actions = q.shape[-1]
    flat_q = q.view(-1)
    next_q = flat_q.view(-1, n_actions).index_select(0, q_row + nxt)
    best = (next_q + bt.neg(next_bits)).amax(-1)  # masked_max, exactly (see core.bits)
    target = r + torch.where(last, torch.zeros_like(r), gamma * best)
    sa = (q_row + s) * n_actions + a
    old = flat_q[sa]
    new = td_update(old, target, alpha)
    put_(q, (rows, s, a), new if active is None else torch.where(active, new, old), sa)


def sweep_position(
    q: torch.Tensor,
    memory: ChainMemory,
    pos: torch.Tensor,
    active: torch.Tensor,
    legal_bits: torch.Tensor,
    map_row: torch.Tensor | None,
    alpha: torch.Tensor,
    gamma: torch.Tensor,
) -> None:
    """One position of every env's reverse sweep at once, each env at its own ``pos`` (in place).

    The sync-free form of :func:`reverse_sweep`: an env that sweeps calls this with
    ``pos`` = its chain length - 1, then - 2, ... down to 0, one call per lockstep step,
    while the other envs of the batch act; the updates are exactly those of
    :func:`reverse_sweep`. Shapes never depend on the data and nothing is read on the
    host, so the call can be captured in a CUDA graph or compiled.

    Args:
        q: the contiguous batched Q-table [B, S, A] (A <= 8), updated in place.
        memory: the chains.
        pos: int64 [B] chain position of each env (any valid column where inactive).
        active: bool [B] envs that sweep now (the others leave Q unchanged).
        legal_bits: uint8 [M * S] legal moves as bit sets (:func:`~iql_torch.core.bits.pack`).
        map_row: int64 [B] ``map_index * S``, or None for a single map.
        alpha, gamma: float [B].

    Example:
        >>> m = ChainMemory.empty(1, 4)
        >>> for s in (0, 1, 2):   # the corridor 0 -> 1 -> 2 -> 3 (goal) of the module example
        ...     m.append(torch.tensor([True]), torch.tensor([s]), torch.tensor([0]), torch.tensor([-1.0]))
        >>> q, bits = torch.zeros(1, 4, 1), pack(torch.ones(1, 4, 1, dtype=torch.bool)).view(-1)
        >>> for k in (2, 1, 0):
        ...     sweep_position(q, m, torch.tensor([k]), torch.tensor([True]), bits, None,
        ...                    torch.tensor([0.5]), torch.tensor([1.0]))
        >>> q[0, :3, 0].tolist()
        [-0.875, -0.75, -0.5]
    """
    if not q.is_contiguous() or q.shape[-1] > MAX_ACTIONS:
        raise ValueError(f"sweep_position needs a contiguous Q-table with at most {MAX_ACTIONS} actions")
    n_actions, width = q.shape[-1], memory.states.shape[1]
    rows = torch.arange(q.shape[0], device=q.device)
    flat = rows * width + pos
    s = memory.states.view(-1)[flat].long()
    nxt = memory.states.view(-1)[flat + 1].long()  # column L is scratch: always a valid index
    a = memory.actions.view(-1)[flat].long()
    r = memory.rewards.view(-1)[flat]
    bits = legal_bits[nxt if map_row is None else map_row + nxt]
    _chain_update(q, rows, rows * q.shape[1], s, a, r, nxt, memory.length == pos + 1, bits,
                  bit_tables(n_actions, q.device), alpha, gamma, active)

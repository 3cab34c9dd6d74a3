"""Episodic Backward Update (EBU) targets over padded episodes, as one pure batched function.

EBU (Lee, Choi, Chung, NeurIPS 2019, Alg. 1) forms a whole episode's targets from the end
backwards through ``Qtilde``, a temporary copy of the target net's values at every next state
(``next_q``, [E, L, A]); docs/neural.md writes the recursion out and its tabular special case
(``beta = alpha``: the backtracking sweep, :func:`iql_torch.core.backtrack.reverse_sweep`).

Revisited states: as in the paper, only the copy of the next state *at position k+1*
(column k of ``Qtilde``) is modified. An episode that visits a cell twice therefore
differs from the tabular sweep, which writes the table itself, so an earlier visit of the
same cell also sees the later visit's update. The paper's choice keeps every target a
function of the target net and of later targets of the same episode only (no aliasing
through a lookup that a function approximator does not have), and it is what makes the
recursion a plain loop over positions vectorised over episodes.

The blend is computed as ``q + beta * (y - q)`` (:func:`iql_torch.core.td.td_update`,
the tabular update's own arithmetic), the max over legal actions is
:func:`iql_torch.core.td.masked_max`.

Example:
    >>> import torch
    >>> # one episode of 2 steps, 1 action: r = -1, -1; the goal is reached at the end
    >>> y = ebu_targets(torch.zeros(1, 2, 1), torch.zeros(1, 2, dtype=torch.long), -torch.ones(1, 2),
    ...                 torch.ones(1, 2, 1, dtype=torch.bool), torch.tensor([[False, True]]),
    ...                 torch.ones(1, 2, dtype=torch.bool), gamma=1.0, beta=1.0)
    >>> y.tolist()          # y_1 = -1; y_0 = -1 + 1 * (1 * -1 + 0 * 0) = -2
    [[-2.0, -1.0]]
"""

from __future__ import annotations

import torch

from .td import masked_max, td_update

__all__ = ["ebu_targets"]


def _per_episode(value, e: int, like: torch.Tensor, name: str) -> torch.Tensor:
    v = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if v.dim() == 0:
        return v.expand(e)
    if v.shape != (e,):
        raise ValueError(f"ebu_targets: {name} must be a float or a tensor [E] = [{e}], got shape {tuple(v.shape)}")
    return v


def ebu_targets(
    next_q: torch.Tensor,
    action: torch.Tensor,
    reward: torch.Tensor,
    next_legal: torch.Tensor,
    next_terminated: torch.Tensor,
    mask: torch.Tensor,
    gamma,
    beta,
) -> torch.Tensor:
    """EBU targets y [E, L] for E padded episodes of up to L transitions (0 at padding).

    Args:
        next_q: float [E, L, A] target-net values at the next states ``s_{k+1}``.
        action: int [E, L] the actions ``a_k`` taken, in ``[0, A)`` on real transitions
            (those at padding are ignored; one out of range is a ``ValueError``).
        reward: float [E, L] the rewards ``r_k``.
        next_legal: bool [E, L, A] legal actions at ``s_{k+1}`` (a row with none legal
            takes the max over all actions, as :func:`~iql_torch.core.td.masked_max`).
        next_terminated: bool [E, L] ``s_{k+1}`` is terminal (the goal): no bootstrap. A
            truncated last transition is not terminated and bootstraps from ``next_q``.
        mask: bool [E, L] real transitions; each row a prefix (``k < length``).
        gamma, beta: floats or float [E] (per episode).

    The inputs are read, never written; call it under ``torch.no_grad()`` (or pass
    detached values) for a target.

    Example:
        >>> q = torch.tensor([[[5.0, 1.0], [0.0, 0.0]]])      # values at s_1, s_2
        >>> y = ebu_targets(q, torch.tensor([[0, 1]]), torch.tensor([[0.0, -1.0]]),
        ...                 torch.tensor([[[False, True], [True, True]]]), torch.tensor([[False, True]]),
        ...                 torch.ones(1, 2, dtype=torch.bool), gamma=0.5, beta=0.5)
        >>> y.tolist()   # y_1 = -1; Q~(s_1, a_1=1) = 1 + 0.5 (-1 - 1) = 0; y_0 = 0.5 * max_legal(., 0) = 0
        [[0.0, -1.0]]
    """
    if next_q.dim() != 3 or not next_q.is_floating_point():
        raise ValueError(f"ebu_targets: next_q must be a float tensor [E, L, A], got {next_q.dtype} {tuple(next_q.shape)}")
    e, length, n_actions = next_q.shape
    for name, t in (("action", action), ("reward", reward), ("next_terminated", next_terminated), ("mask", mask)):
        if t.shape != (e, length):
            raise ValueError(f"ebu_targets: {name} must have shape [E, L] = [{e}, {length}], got {tuple(t.shape)}")
    if next_legal.shape != next_q.shape or next_legal.dtype != torch.bool:
        raise ValueError(f"ebu_targets: next_legal must be bool {tuple(next_q.shape)}, got {next_legal.dtype} "
                         f"{tuple(next_legal.shape)}")
    if mask.dtype != torch.bool or next_terminated.dtype != torch.bool:
        raise ValueError("ebu_targets: mask and next_terminated must be bool tensors")
    if action.is_floating_point() or action.dtype == torch.bool:
        raise ValueError(f"ebu_targets: action must be an integer tensor [E, L], got {action.dtype}")
    off = mask & ((action < 0) | (action >= n_actions))
    if bool(off.any()):  # a clamp below would silently pick another action's value
        i, j = (int(v) for v in off.nonzero()[0])
        raise ValueError(f"ebu_targets: action[{i}, {j}] = {int(action[i, j])} is not an action index in "
                         f"[0, {n_actions}) (A = next_q.shape[-1])")
    gamma = _per_episode(gamma, e, next_q, "gamma")
    beta = _per_episode(beta, e, next_q, "beta")
    reward = reward.to(next_q.dtype)
    action = action.long().clamp(0, n_actions - 1)  # padding holds junk actions
    out = torch.zeros(e, length, dtype=next_q.dtype, device=next_q.device)
    y_next = torch.zeros(e, dtype=next_q.dtype, device=next_q.device)
    for k in range(length - 1, -1, -1):
        qt = next_q[:, k]
        if k + 1 < length:
            a1 = action[:, k + 1 : k + 2]
            q_a = qt.gather(1, a1).squeeze(1)
            blended = td_update(q_a, y_next, beta)
            # only where the episode goes on at k + 1 is there a later target to blend in
            qt = qt.scatter(1, a1, torch.where(mask[:, k + 1], blended, q_a).unsqueeze(1))
        best = masked_max(qt, next_legal[:, k])
        y = reward[:, k] + torch.where(next_terminated[:, k], torch.zeros_like(best), gamma * best)
        y = torch.where(mask[:, k], y, torch.zeros_like(y))
        out[:, k] = y
        y_next = y
    return out

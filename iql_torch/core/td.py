"""Temporal-difference targets and updates as pure batched functions.

Conventions: ``reward``, ``gamma`` and ``alpha`` are float [B] (per-env values allowed);
``terminated`` is bool [B]. A *termination* (reaching the goal) never bootstraps; a
*truncation* (the step cap) does, because the state it stops in is not terminal: pass
``terminated`` only, never ``done``.

All maxima are over the **legal** actions of the next state. With an optimistic initial
Q the never-taken illegal moves keep their initial value, and a plain max would
bootstrap from them.

Example:
    >>> import torch
    >>> q_next = torch.tensor([[0.0, -2.0], [5.0, 1.0]])
    >>> legal = torch.tensor([[False, True], [True, True]])
    >>> q_learning_target(torch.tensor([-1.0, -1.0]), q_next, legal, torch.tensor([0.5, 0.5]),
    ...                   torch.tensor([False, True])).tolist()
    [-2.0, -1.0]
"""

from __future__ import annotations

import torch

__all__ = [
    "masked_max",
    "q_learning_target",
    "sarsa_target",
    "expected_sarsa_target",
    "td_update",
]


def masked_max(q: torch.Tensor, legal: torch.Tensor) -> torch.Tensor:
    """Max over legal actions of [B, A] values; rows with no legal action use all actions.

    Example:
        >>> masked_max(torch.tensor([[3.0, 1.0]]), torch.tensor([[False, True]])).item()
        1.0
    """
    m = legal | ~legal.any(-1, keepdim=True)
    return q.masked_fill(~m, float("-inf")).amax(-1)


def _bootstrap(reward, value, gamma, terminated):
    return reward + torch.where(terminated, torch.zeros_like(value), gamma * value)


def q_learning_target(reward, next_q, next_legal, gamma, terminated) -> torch.Tensor:
    """``r + gamma * max_a' Q(s', a')`` (no bootstrap where terminated).

    Example:
        >>> q_learning_target(torch.tensor([-1.0]), torch.tensor([[2.0, 4.0]]),
        ...     torch.ones(1, 2, dtype=torch.bool), torch.tensor([0.5]), torch.tensor([False])).item()
        1.0
    """
    return _bootstrap(reward, masked_max(next_q, next_legal), gamma, terminated)


def sarsa_target(reward, next_q_sa, gamma, terminated) -> torch.Tensor:
    """``r + gamma * Q(s', a')`` for the next action actually chosen.

    Example:
        >>> sarsa_target(torch.tensor([-1.0]), torch.tensor([2.0]), torch.tensor([0.5]),
        ...              torch.tensor([False])).item()
        0.0
    """
    return _bootstrap(reward, next_q_sa, gamma, terminated)


def expected_sarsa_target(reward, next_q, next_legal, eps, gamma, terminated) -> torch.Tensor:
    """``r + gamma * E_pi Q(s', .)`` under epsilon-greedy over the legal actions.

    The greedy action has probability ``1 - eps + eps / n_legal``, every other legal
    action ``eps / n_legal``.

    Example:
        >>> expected_sarsa_target(torch.tensor([0.0]), torch.tensor([[4.0, 0.0]]),
        ...     torch.ones(1, 2, dtype=torch.bool), torch.tensor([0.5]), torch.tensor([1.0]),
        ...     torch.tensor([False])).item()
        3.0
    """
    # The expectation is formed in float64, where a sum of a few float32 values is exact
    # whatever the summation order (as long as their magnitudes lie within ~2**29 of each
    # other, always the case for Q-values here), so every device and a sequential
    # reference agree.
    m = next_legal | ~next_legal.any(-1, keepdim=True)
    q64 = next_q.to(torch.float64)
    mean = q64.masked_fill(~m, 0.0).sum(-1) / m.sum(-1)
    e64 = torch.as_tensor(eps, device=next_q.device).to(torch.float64)
    value = ((1.0 - e64) * masked_max(q64, m) + e64 * mean).to(next_q.dtype)
    return _bootstrap(reward, value, gamma, terminated)


def td_update(q_sa: torch.Tensor, target: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """``Q(s, a) + alpha * (target - Q(s, a))``.

    Example:
        >>> td_update(torch.tensor([0.0]), torch.tensor([-1.0]), torch.tensor([0.1])).item()
        -0.10000000149011612
    """
    return q_sa + alpha * (target - q_sa)

"""Potential-based reward shaping: ``AlgoConfig(shaping="octile")`` and ``shaping="exact"``.

A shaping learner learns from ``r' = r + gamma * Phi(s') - Phi(s)`` (Ng, Harada & Russell
1999; ``Phi = 0`` at the goal) instead of the env's reward; the env, its rewards and every
metric stay unshaped. The potential is the value bound U of :mod:`iql_torch.learn.qinit`,
built in float64 per distinct (map, goal, rewards, gamma, kind) and rounded to float32
(:func:`potential_table`). docs/large-maps.md shows why shaping from Q0 is learning from
``Q0 + Phi(s)`` (Wiewiora 2003) and how it differs from ``q_init="octile"``.

Example:
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
    >>> potential_table(p, [AlgoConfig(shaping="octile", gamma=1.0)]).tolist()
    [[-2.0, -1.0, -0.0]]
"""

from __future__ import annotations

from typing import Sequence

import torch

from .algos import Q_HEURISTICS, AlgoConfig
from .vectors import per_env
from .qinit import goal_distances, heuristic_envs, value_bound

__all__ = ["potential_table", "has_shaping", "shaped_reward"]


def has_shaping(configs: Sequence[AlgoConfig]) -> bool:
    """Whether any config shapes its reward (``shaping`` not None).

    Example:
        >>> has_shaping([AlgoConfig(), AlgoConfig(shaping="exact")]), has_shaping([AlgoConfig()])
        (True, False)
    """
    return any(c.shaping is not None for c in configs)


def potential_table(problem, configs: Sequence[AlgoConfig], device=None) -> torch.Tensor:
    """float32 [B, S]: each env's shaping potential Phi (0 for the envs of a config without ``shaping``).

    One float64 bound (:func:`~iql_torch.learn.qinit.value_bound`) per distinct (map,
    goal, rewards, gamma, kind), rounded to float32. Raises a ``ValueError`` on a problem
    whose goals are drawn per episode (no one goal to aim the potential at) and for
    rewards the bound cannot handle (positive step rewards, a rewarded bump).

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(1, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 0), batch_size=2)
        >>> potential_table(p, [AlgoConfig(), AlgoConfig(shaping="octile", gamma=0.5)]).tolist()
        [[0.0, 0.0], [-1.0, -0.0]]
    """
    configs, kinds, on = heuristic_envs(problem, configs, "shaping", "potential", "shaping=None")
    dev = problem.device if device is None else device
    phi = torch.zeros(problem.batch, problem.n_cells, dtype=torch.float32)
    if on.numel():
        gamma = per_env(configs, lambda c: c.gamma, torch.float64, None)
        key = torch.stack([problem.map_index.cpu().double(), problem.goal_cell.cpu().double(), gamma,
                           kinds.double()], dim=1)
        key = torch.cat([key, problem.reward.cpu().double()], dim=1)[on]
        uniq, inverse = torch.unique(key, dim=0, return_inverse=True)
        rows = uniq.tolist()
        dists = goal_distances(problem, [(int(r[0]), int(r[1])) for r in rows if Q_HEURISTICS[int(r[3])] == "exact"])
        for k, r in enumerate(rows):
            m, gc, kind = int(r[0]), int(r[1]), Q_HEURISTICS[int(r[3])]
            u = value_bound(problem.tables, gc, r[4:8], r[2], kind, dists.get((m, gc)), option="shaping")
            phi[on[inverse == k]] = u.to(torch.float32)
    return phi.to(dev)


def shaped_reward(reward: torch.Tensor, phi_here: torch.Tensor, phi_next: torch.Tensor, gamma: torch.Tensor,
                  terminated: torch.Tensor) -> torch.Tensor:
    """``(r + gamma * Phi(s')) - Phi(s)`` in float32, in this order, with ``Phi(s') = 0`` where terminated
    (the native loop computes the same ops).

    Example:
        >>> t = torch.tensor
        >>> shaped_reward(t([-1.0, 9.0]), t([-2.0, -1.0]), t([-1.0, 5.0]), t([0.5, 0.5]), t([False, True])).tolist()
        [0.5, 10.0]
    """
    nxt = torch.where(terminated, torch.zeros_like(phi_next), phi_next)
    return (reward + gamma * nxt) - phi_here

"""Greedy evaluation on (start, goal) pairs through ``env.rollout``: :func:`evaluate_greedy`, :func:`random_success_rate`.

A batched :class:`~iql_torch.rl.GridWorldEnv` with one env per pair (fixed start and
goal) runs one episode each (``break_when_all_done``): an env succeeds when its episode
terminates at the goal within ``max_steps``; its path length is the sum of its moves
(``"moved"``: 1 straight, sqrt(2) diagonal, 0 on a bump) until then, and the gap is
``length / optimum - 1`` against the exact planner (:func:`iql_torch.world.shortest_path_lengths`).

Example:
    >>> import torch
    >>> from iql_torch.world import GridMap
    >>> m = GridMap.from_ascii("....\\n....")
    >>> pairs = torch.tensor([[[0, 0], [3, 0]], [[0, 1], [2, 1]]])
    >>> east = lambda td: td.set("action", torch.zeros(td.shape, dtype=torch.int64))
    >>> ev = evaluate_greedy(m, pairs, east, max_steps=5)
    >>> ev.success, ev.gap, ev.reached.tolist(), ev.length.tolist()
    (1.0, 0.0, [True, True], [3.0, 2.0])
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from iql_torch.world import shortest_path_lengths

from .env import GridWorldEnv

__all__ = ["Evaluation", "evaluate_greedy", "random_success_rate", "random_policy"]


@dataclass
class Evaluation:
    """The outcome of :func:`evaluate_greedy` over E pairs.

    ``success``: the fraction that reached the goal; ``gap``: the mean of
    ``length / optimum - 1`` over those (nan when none did); ``reached`` bool [E],
    ``length`` float64 [E] (nan where not reached), ``optimum`` float64 [E].

    Example:
        >>> Evaluation(0.5, 0.25, torch.tensor([True, False]), torch.tensor([2.5, float("nan")]),
        ...            torch.tensor([2.0, 1.0])).success
        0.5
    """

    success: float
    gap: float
    reached: torch.Tensor
    length: torch.Tensor
    optimum: torch.Tensor


def _check_pairs(pairs) -> torch.Tensor:
    pairs = torch.as_tensor(pairs, dtype=torch.int64)
    if pairs.dim() != 3 or pairs.shape[1:] != (2, 2) or pairs.shape[0] < 1:
        raise ValueError(f"pairs must be an int tensor [E, 2, 2] of ((x, y) start, (x, y) goal), E >= 1, "
                         f"got shape {tuple(pairs.shape)}")
    return pairs


def evaluate_greedy(grid_map, pairs, policy, *, max_steps: int, n_actions: int = 8, corner_cutting: bool = False,
                    reward="octile", device=None, exploration_type=ExplorationType.DETERMINISTIC,
                    optimum: torch.Tensor | None = None) -> Evaluation:
    """Run ``policy`` once from every (start, goal) pair and score the episodes (see the module docstring).

    Args:
        grid_map: the map (a :class:`~iql_torch.world.GridMap` or bool [H, W]).
        pairs: int [E, 2, 2] of (start (x, y), goal (x, y)), e.g. the held-out pairs of
            :func:`iql_torch.world.split_pairs`.
        policy: a TensorDict module or callable writing ``"action"`` (e.g. a Q network
            followed by an exploration module: under ``exploration_type``, by default
            ``DETERMINISTIC``, ours act greedily among the legal moves).
        max_steps: the step cap of each evaluation episode.
        n_actions, corner_cutting, reward, device: the env's rules (as in training).
        optimum: the pairs' shortest path lengths if known (float64 [E]); default: the planner's.

    Example:
        >>> from iql_torch.world import GridMap
        >>> still = lambda td: td.set("action", torch.full(td.shape, 2))   # north: a bump on row 0
        >>> evaluate_greedy(GridMap.from_ascii("..."), torch.tensor([[[0, 0], [2, 0]]]), still, max_steps=3).success
        0.0
    """
    pairs = _check_pairs(pairs)
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
    e = pairs.shape[0]
    env = GridWorldEnv(grid_map, starts=pairs[:, 0], goals=pairs[:, 1], batch_size=e, n_actions=n_actions,
                       corner_cutting=corner_cutting, reward=reward, max_steps=max_steps, device=device)
    with torch.no_grad(), set_exploration_type(exploration_type):
        td = env.rollout(max_steps, policy, break_when_all_done=True, break_when_any_done=False)
    nxt = td["next"]
    done = nxt["done"].reshape(e, -1)
    before = (done.cumsum(1) - done.to(torch.int64)) == 0  # steps of the first episode (the later ones are copies)
    reached = (nxt["terminated"].reshape(e, -1) & before).any(1).cpu()
    moved = nxt["moved"].reshape(e, -1).to(torch.float64)
    length = torch.where(before, moved, 0.0).sum(1).cpu()
    if optimum is None:
        optimum = shortest_path_lengths(grid_map, pairs[:, 0], pairs[:, 1], diagonal=n_actions == 8,
                                        corner_cutting=corner_cutting)
    optimum = torch.as_tensor(optimum, dtype=torch.float64).cpu()
    length = torch.where(reached, length, float("nan"))
    gap = (length / optimum - 1.0)[reached]
    return Evaluation(float(reached.to(torch.float64).mean()), float(gap.mean()) if gap.numel() else float("nan"),
                      reached, length, optimum)


def random_policy(seed: int = 0):
    """A policy drawing a uniformly random legal move per env (from its own ``torch.Generator``).

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"action_mask": torch.tensor([[False, True, False]])}, [1])
        >>> random_policy(0)(td)["action"].tolist()
        [1]
    """
    gen = torch.Generator().manual_seed(int(seed))

    def policy(td):
        legal = td["action_mask"]
        u = torch.rand(legal.shape, generator=gen).to(legal.device)
        return td.set("action", torch.where(legal, u, -1.0).argmax(-1))

    return policy


def random_success_rate(grid_map, pairs, *, max_steps: int, seed: int = 0, repeats: int = 1, **env_kwargs) -> float:
    """The success rate of uniformly random legal moves on ``pairs`` (``repeats`` episodes per pair).

    The baseline a learned greedy policy must beat (same pairs, same step cap).

    Example:
        >>> from iql_torch.world import GridMap
        >>> pairs = torch.tensor([[[0, 0], [1, 0]]])          # the goal is next door: often hit
        >>> 0.0 < random_success_rate(GridMap.from_ascii(".."), pairs, max_steps=20, repeats=20) <= 1.0
        True
    """
    pairs = _check_pairs(pairs)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an int >= 1, got {repeats!r}")
    ev = evaluate_greedy(grid_map, pairs.repeat(repeats, 1, 1), random_policy(seed), max_steps=max_steps,
                         exploration_type=ExplorationType.RANDOM, **env_kwargs)
    return ev.success

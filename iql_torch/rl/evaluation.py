"""Greedy evaluation through ``env.rollout``: :func:`evaluate_greedy` (pairs on one map),
:func:`evaluate_pool_greedy` (freshly drawn maps of a pool), :func:`random_success_rate`.

A batched :class:`~iql_torch.rl.GridWorldEnv` with one env per pair (fixed start and
goal) runs one episode each (``break_when_all_done``): an env succeeds when its episode
terminates at the goal within ``max_steps``; its path length is the sum of its moves
(from the positions: 1 straight, sqrt(2) diagonal, 0 on a bump) until then, and the gap is
``length / optimum - 1`` against the exact planner (:func:`iql_torch.world.shortest_path_lengths`).
:func:`path_gaps` is that rule, the one implementation (``iql_torch.experiments.evaluate_policy``
uses it too): the length is counted in float64 from the straight and diagonal moves.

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

import math
from dataclasses import dataclass

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from iql_torch.world import row_path_lengths, shortest_path_lengths

from .env import GridWorldEnv
from .pool_env import MapPoolEnv

__all__ = ["Evaluation", "evaluate_greedy", "evaluate_pool_greedy", "random_success_rate", "random_policy",
           "path_gaps", "pool_optimum", "EVAL_SEED_OFFSET"]

#: held-out pool draws: evaluation env i of a run seeded s is seeded ``s + EVAL_SEED_OFFSET + i`` (map
#: counter 0); training env b is seeded ``s + b``: the streams are disjoint while B < 2**40
EVAL_SEED_OFFSET = 1 << 40


def path_gaps(straight, diagonal, optimum) -> tuple[torch.Tensor, torch.Tensor]:
    """(length, gap) float64 [E] of paths of ``straight`` + ``diagonal`` moves against ``optimum``.

    The one rule of the optimality gap: ``length = straight + sqrt(2) * diagonal`` (float64),
    ``gap = length / optimum - 1``, with ``|gap| < 1e-12`` (two float64 sums rounding
    apart) set to 0.

    Example:
        >>> length, gap = path_gaps([2, 3], [1, 0], [2 + 2 ** 0.5, 2.0])
        >>> [round(v, 4) for v in length.tolist()], gap.tolist()
        ([3.4142, 3.0], [0.0, 0.5])
    """
    straight = torch.as_tensor(straight, dtype=torch.float64)
    diagonal = torch.as_tensor(diagonal, dtype=torch.float64)
    length = straight + math.sqrt(2.0) * diagonal
    gap = length / torch.as_tensor(optimum, dtype=torch.float64) - 1.0
    return length, torch.where(gap.abs() < 1e-12, 0.0, gap)


def _score(td, e: int, optimum: torch.Tensor) -> Evaluation:
    """Score the first episode of each of ``e`` envs of a rollout ``td`` [E, T] against ``optimum``."""
    nxt = td["next"]
    done = nxt["done"].reshape(e, -1)
    before = (done.cumsum(1) - done.to(torch.int64)) == 0  # steps of the first episode (the later ones are copies)
    reached = (nxt["terminated"].reshape(e, -1) & before).any(1).cpu()
    step = (nxt["position"] - td["position"]).abs().sum(-1).reshape(e, -1)  # 1 straight, 2 diagonal, 0 a bump
    straight = (before & (step == 1)).sum(1).cpu()
    diagonal = (before & (step == 2)).sum(1).cpu()
    optimum = torch.as_tensor(optimum, dtype=torch.float64).cpu()
    length, gap = path_gaps(straight, diagonal, optimum)
    length = torch.where(reached, length, float("nan"))
    gap = gap[reached]
    return Evaluation(float(reached.to(torch.float64).mean()), float(gap.mean()) if gap.numel() else float("nan"),
                      reached, length, optimum)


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
    env = GridWorldEnv(grid_map, starts=pairs[:, 0], goals=pairs[:, 1], batch_size=e, n_actions=n_actions, seed=0,
                       corner_cutting=corner_cutting, reward=reward, max_steps=max_steps, device=device)
    with torch.no_grad(), set_exploration_type(exploration_type):
        td = env.rollout(max_steps, policy, break_when_all_done=True, break_when_any_done=False)
    if optimum is None:
        optimum = shortest_path_lengths(grid_map, pairs[:, 0], pairs[:, 1], diagonal=n_actions == 8,
                                        corner_cutting=corner_cutting)
    return _score(td, e, optimum)


def _optimum(env: MapPoolEnv) -> torch.Tensor:
    """float64 [B]: the planner's shortest path length of each env's current map, start and goal."""
    p, w = env.problem, env.width
    xy = lambda c: (int(c) % w, int(c) // w)  # noqa: E731
    return row_path_lengths(p.obstacles.cpu(), [xy(c) for c in env.state.cell.cpu()],
                            [xy(c) for c in env.state.goal.cpu()], diagonal=p.n_actions == 8,
                            corner_cutting=p.tables.corner_cutting)


def pool_optimum(pool, *, episodes: int, seed) -> torch.Tensor:
    """float64 [episodes]: the shortest path lengths of the draws :func:`evaluate_pool_greedy` plays.

    Example:
        >>> pool_optimum("random:4x4:0.0", episodes=2, seed=0).dtype
        torch.float64
    """
    return _optimum(MapPoolEnv(pool, episodes, seed=seed))


def evaluate_pool_greedy(pool, policy, *, episodes: int, seed, max_steps: int, reward="octile", device=None,
                         exploration_type=ExplorationType.DETERMINISTIC,
                         optimum: torch.Tensor | None = None) -> Evaluation:
    """Run ``policy`` once on each of ``episodes`` fresh draws of a map pool; score as :func:`evaluate_greedy`.

    Env i of a :class:`~iql_torch.rl.MapPoolEnv` seeded ``seed`` (an int: env i seeded
    ``seed + i``; or ``episodes`` seeds) plays the map, start and goal it draws at counter 0.
    ``optimum``: the draws' shortest path lengths if known (:attr:`Evaluation.optimum` of an
    earlier call with the same pool and seeds); default: the planner's, map by map.

    Example:
        >>> from iql_torch.rl import VINQ, masked_q_actor
        >>> planner = masked_q_actor(VINQ.planner(8, k=40))       # exact value iteration, greedy
        >>> ev = evaluate_pool_greedy("random:6x6:0.2", planner, episodes=4, seed=0, max_steps=40)
        >>> ev.success, ev.gap, ev.optimum.shape
        (1.0, 0.0, torch.Size([4]))
    """
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    env = MapPoolEnv(pool, episodes, reward=reward, max_steps=max_steps, seed=seed, device=device)
    if optimum is None:
        optimum = _optimum(env)
    with torch.no_grad(), set_exploration_type(exploration_type):
        td = env.rollout(max_steps, policy, break_when_all_done=True, break_when_any_done=False)
    return _score(td, episodes, optimum)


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

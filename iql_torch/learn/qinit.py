"""Heuristic initial Q-tables: ``AlgoConfig(q_init="octile")`` and ``q_init="exact"``.

A heuristic initialisation sets ``Q0(s, a) = r(s, a) + gamma * U(s')`` (``U(goal) = 0``),
with ``r(s, a)`` the move's own reward and ``U`` (:func:`value_bound`) an upper bound on the
optimal value built from the octile (``"octile"``) or the planner's (``"exact"``) distance, so
every Q0 is an optimistic upper bound on Q*. docs/large-maps.md derives the bound (the
undiscounted octile bound D, the discounted form, the goal reward and slips). ``U`` is also
the potential of reward shaping (:mod:`iql_torch.learn.shaping`). The tables are built in
float64, one per distinct (map, goal, rewards, gamma, kind, slips), and rounded up to float32.

Example:
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
    >>> q = heuristic_q(p, [AlgoConfig(q_init="octile", gamma=1.0)])
    >>> q[0, 0, 0].item(), q[0, 1, 0].item(), q[0, 0, 4].item()   # east, east at the goal, a bump west
    (-2.0, -1.0, -8.0)
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from iql_torch.world import distance_to_goal

from .algos import ALGOS, Q_HEURISTICS, AlgoConfig
from .vectors import distinct_configs, per_env, per_env_field

__all__ = ["init_q", "has_heuristic_init", "heuristic_q", "discounted_steps", "illegal_slots", "value_bound",
           "goal_distances", "heuristic_envs"]

SQRT2 = math.sqrt(2.0)


def discounted_steps(x: torch.Tensor, gamma: float) -> torch.Tensor:
    """``[x] = (1 - gamma^x) / (1 - gamma)``, the discounted count of x unit steps (``x`` at gamma = 1).

    Example:
        >>> discounted_steps(torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64), 0.5).tolist()
        [0.0, 1.0, 1.5]
    """
    if gamma == 1.0:
        return x.clone()
    return (1.0 - torch.pow(torch.as_tensor(gamma, dtype=x.dtype), x)) / (1.0 - gamma)


def _costs(rp: list[float], n_actions: int, q_init: str, option: str = "q_init") -> tuple[float, float, float, float]:
    """(cs, cd, bump cost, goal reward) of a reward row, checked for a heuristic init (or ``option``)."""
    g, straight, diagonal, bump = rp
    cs, cd, cb = -straight, -diagonal, -bump
    if not (cs > 0 and (n_actions == 4 or cd > 0)):
        raise ValueError(f"{option}={q_init!r} needs negative step rewards (straight {straight}, diagonal {diagonal}): "
                         "the heuristic bounds the cost to go by the cheapest step")
    if cb < 0:
        raise ValueError(f"{option}={q_init!r} needs a bump reward <= 0, got {bump}: a rewarded bump makes "
                         "the distance to the goal no bound on the return")
    return cs, cd, cb, g


def value_bound(tables, goal: int, rp: list[float], gamma: float, kind: str, dist: torch.Tensor | None,
                option: str = "q_init") -> torch.Tensor:
    """float64 [S]: the upper bound U(s) on the optimal value V* of one (map, goal, rewards, gamma,
    kind) (see the module; ``tables`` a GridTables, ``rp`` the reward row (goal, straight,
    diagonal, bump), ``dist`` the planner's distances [S] for ``kind="exact"``). ``option``
    names the setting in the error for rewards the bound cannot handle.

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
        >>> value_bound(p.tables, 2, [0.0, -1.0, -1.5, -1.0], 1.0, "octile", None).tolist()
        [-2.0, -1.0, -0.0]
    """
    A, W, S = tables.n_actions, tables.width, tables.n_cells
    cs, cd, cb, g = _costs(rp, A, kind, option)
    cell = torch.arange(S, dtype=torch.int64)
    dx = (cell % W - goal % W).abs().double()
    dy = (cell // W - goal // W).abs().double()
    if A == 8:
        big, small = torch.maximum(dx, dy), torch.minimum(dx, dy)
        d = torch.minimum(torch.minimum(cs * (big - small) + cd * small, cd * big), cs * (big + small))
        k_moves, c_min = big, min(cs, cd)
    else:
        d = cs * (dx + dy)
        k_moves, c_min = dx + dy, cs
    if kind == "exact":
        k = min(cs, cd / SQRT2) if A == 8 else cs
        d = torch.where(torch.isfinite(dist), torch.maximum(d, k * dist), d)
    u = -c_min * discounted_steps(d / c_min, gamma)
    if g > 0:
        u = u + torch.pow(torch.tensor(gamma, dtype=torch.float64), (k_moves - 1).clamp(min=0)) * g
    return u


def _table(tables, m: int, goal: int, rp: list[float], gamma: float, kind: str, slips: bool,
           dist: torch.Tensor | None) -> torch.Tensor:
    """float64 [S, A]: the initial Q of one (map, goal, rewards, gamma, kind, slips)."""
    A = tables.n_actions
    u = value_bound(tables, goal, rp, gamma, kind, dist)
    cs, cd, cb, g = _costs(rp, A, kind)
    nxt = tables.next_cell[m].cpu()
    legal = tables.legal[m].cpu()
    lengths = tables.lengths.cpu()
    step = torch.where(lengths > 1.0, -cd, -cs).double() if A == 8 else torch.full((A,), -cs, dtype=torch.float64)
    r = step.view(1, A) - cb * (~legal).double()
    at_goal = nxt == goal
    q = r + torch.where(at_goal, torch.full_like(r, g), gamma * u[nxt])
    if slips:
        q = torch.maximum(q, torch.maximum(torch.roll(q, 1, dims=1), torch.roll(q, -1, dims=1)))
    return q


def goal_distances(problem, pairs) -> dict:
    """``{(map, goal cell): float64 [S] planner distances}`` for the (map, goal) ``pairs`` of ``problem``
    (``q_init="exact"`` and ``shaping="exact"`` read them; inf where the goal is unreachable).

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
        >>> goal_distances(p, [(0, 2)])[(0, 2)].tolist()
        [2.0, 1.0, 0.0]
    """
    dists: dict = {}
    exact = sorted(set(pairs))
    for m in sorted({mm for mm, _ in exact}):
        goals = [gc for mm, gc in exact if mm == m]
        xy = [(gc % problem.width, gc // problem.width) for gc in goals]
        field = distance_to_goal(problem.obstacles[m].cpu(), xy, diagonal=problem.n_actions == 8,
                                 corner_cutting=problem.tables.corner_cutting)
        for gc, f in zip(goals, field):
            dists[(m, gc)] = f.reshape(-1)
    return dists


def _round_up(q: torch.Tensor) -> torch.Tensor:
    """float64 -> float32, never below the float64 value."""
    q32 = q.to(torch.float32)
    return torch.where(q32.double() < q, torch.nextafter(q32, torch.tensor(math.inf)), q32)


def heuristic_envs(problem, configs: Sequence[AlgoConfig], field: str, noun: str,
                   instead: str) -> tuple[list, torch.Tensor, torch.Tensor]:
    """``(configs, kinds, envs)``: the configs as a list (one per env, checked), each env's index
    into :data:`~iql_torch.learn.Q_HEURISTICS` of its config's ``field`` (``q_init`` or
    ``shaping``; -1 where it names none) and the int64 indices of the envs that name one. A
    problem that draws every episode's goal is refused for them (the ``noun`` built towards a
    fixed goal; ``instead``: what to use).

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(1, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 0), batch_size=2)
        >>> _, kinds, envs = heuristic_envs(p, [AlgoConfig(), AlgoConfig(q_init="exact")], "q_init", "table", "0")
        >>> kinds.tolist(), envs.tolist()
        ([-1, 1], [1])
    """
    configs = list(configs)
    if len(configs) != problem.batch:
        raise ValueError(f"got {len(configs)} algorithm configs for a batch of {problem.batch}")

    def kind(c):
        v = getattr(c, field)
        return Q_HEURISTICS.index(v) if isinstance(v, str) else -1

    kinds = per_env(configs, kind, torch.int64, None)
    envs = (kinds >= 0).nonzero().flatten()
    if envs.numel() and problem.random_goal:
        e = int(envs[0])
        raise ValueError(f"{field}={getattr(configs[e], field)!r} (env {e}) builds a {noun} towards each env's fixed "
                         f"goal, but this problem draws every episode's goal (a pool of pairs or maps): use {instead}")
    return configs, kinds, envs


def heuristic_q(problem, configs: Sequence[AlgoConfig], device=None) -> torch.Tensor:
    """float32 [B, S, A] initial Q-tables of ``problem`` (a GridProblem): each config's scalar
    ``q_init``, or the heuristic table of ``q_init="octile"`` / ``"exact"`` (see the module).

    Raises a ``ValueError`` for a heuristic ``q_init`` on a problem whose goals are drawn
    per episode (``problem.random_goal``: there is no one goal to aim the table at).

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1), batch_size=2)
        >>> q = heuristic_q(p, [AlgoConfig(q_init=-3.0), AlgoConfig(q_init="exact", gamma=1.0)])
        >>> q[0, 0].unique().tolist(), round(q[1, 0, 7].item(), 4)   # the diagonal into the goal
        ([-3.0], -1.4142)
    """
    configs, kinds, heur = heuristic_envs(problem, configs, "q_init", "table", "a scalar q_init")
    b, n_cells, n_actions = problem.batch, problem.n_cells, problem.n_actions
    dev = problem.device if device is None else device
    scalar = per_env(configs, lambda c: 0.0 if isinstance(c.q_init, str) else c.q_init, torch.float32, None)
    q = scalar.view(-1, 1, 1).expand(b, n_cells, n_actions).contiguous()
    if heur.numel():
        gamma = per_env(configs, lambda c: c.gamma, torch.float64, None)
        slip = problem.slip_prob
        slips = torch.zeros(b, dtype=torch.float64) if slip is None else (slip.cpu() > 0).double()
        key = torch.stack([problem.map_index.cpu().double(), problem.goal_cell.cpu().double(), gamma,
                           kinds.double(), slips], dim=1)
        key = torch.cat([key, problem.reward.cpu().double()], dim=1)[heur]
        uniq, inverse = torch.unique(key, dim=0, return_inverse=True)
        rows = uniq.tolist()
        dists = goal_distances(problem, [(int(r[0]), int(r[1])) for r in rows if Q_HEURISTICS[int(r[3])] == "exact"])
        members = torch.argsort(inverse, stable=True).split(torch.bincount(inverse, minlength=len(rows)).tolist())
        for k, r in enumerate(rows):  # one table at a time, written into its envs' rows
            m, gc = int(r[0]), int(r[1])
            tab = _round_up(_table(problem.tables, m, gc, r[5:9], r[2], Q_HEURISTICS[int(r[3])], r[4] > 0,
                                   dists.get((m, gc))))
            q[heur[members[k]]] = tab
    return q.to(dev)


def has_heuristic_init(configs: Sequence[AlgoConfig]) -> bool:
    """Whether any config's ``q_init`` names a heuristic table (``"octile"``, ``"exact"``).

    Example:
        >>> has_heuristic_init([ALGOS["cql"], ALGOS["iql"].replace(q_init="octile")]), has_heuristic_init([ALGOS["cql"]])
        (True, False)
    """
    uniq, _ = distinct_configs(list(configs))
    return any(isinstance(c.q_init, str) for c in uniq)


def init_q(configs: Sequence[AlgoConfig], n_cells: int, n_actions: int, device=None, problem=None) -> torch.Tensor:
    """A fresh batched Q-table [B, S, A] filled with each config's ``q_init``.

    A heuristic ``q_init`` (``"octile"``, ``"exact"``) needs the ``problem`` (a GridProblem)
    its table is built from (:func:`iql_torch.learn.qinit.heuristic_q`).

    Example:
        >>> init_q([ALGOS["cql"].replace(q_init=-1.0)], 4, 8).unique().tolist()
        [-1.0]
    """
    if has_heuristic_init(configs):
        if problem is None:
            raise ValueError("a heuristic q_init ('octile', 'exact') needs the problem (its maps and goals): "
                             "pass problem=")
        if (problem.n_cells, problem.n_actions) != (n_cells, n_actions):
            raise ValueError(f"problem has {problem.n_cells} cells x {problem.n_actions} actions, "
                             f"not {n_cells} x {n_actions}")
        return heuristic_q(problem, configs, device)
    q0 = per_env_field(configs, "q_init", torch.float32, device)
    return q0.view(-1, 1, 1).expand(len(configs), n_cells, n_actions).contiguous()


def illegal_slots(problem, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(flat indices, values)`` of the entries of ``q`` [B, S, A] that hold an illegal move of a
    cell with a legal one: the entries no learner updates (the native loop masks them by -inf
    while it runs and writes the scalar ``q_init`` back; a heuristic table's values are put back
    from here).

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(1, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 0))
        >>> idx, val = illegal_slots(p, torch.arange(16.0).view(1, 2, 8))
        >>> idx.tolist()   # cell 0: all but east; cell 1: all but west
        [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 14, 15]
    """
    legal = problem.tables.legal.cpu()[problem.map_index.cpu()]
    slots = (~legal & legal.any(-1, keepdim=True)).reshape(-1).nonzero().flatten()
    return slots, q.reshape(-1)[slots].clone()

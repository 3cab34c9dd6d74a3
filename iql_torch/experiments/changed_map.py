"""A map that changed after training: tabular learners trained again (warm-started from the
Q-table they learned, or from scratch) and map-conditioned nets re-planning with no training.

* :func:`retrain` -- one learner trained on the old map, then on the new one from scratch and
  warm-started (its learned Q-table, the new map's illegal moves reset to their initial values);
* :func:`replan` -- the exact VIN planner and a learned VIN policy on both maps, one greedy
  episode per start/goal pair, no training on either map;
* :func:`random_pairs`, :func:`vin_passes` -- the pairs and the passes :func:`replan` uses.

benchmarks/changed_map.py runs them on the shipped TurtleBot3 world with a wall added
(docs/robot-maps.md).

Example:
    >>> import torch
    >>> from iql_torch.world import GridMap
    >>> m = GridMap(torch.tensor([[False] * 4, [False, True, True, False], [False] * 4]))
    >>> r = retrain(m, m, (0, 0), (3, 2), "iql", {}, seeds=2)
    >>> r["warm"]["env_steps_mean"] < r["scratch"]["env_steps_mean"]
    True
"""

from __future__ import annotations

import statistics
import time

import torch

from iql_torch.learn import illegal_slots
from iql_torch.train import NativeLoop, train_tabular
from iql_torch.world import MapFilePool, distance_to_goal, shortest_path

from .evaluate import evaluate_policy
from .run import finish, prepare
from .settings import ReproduceSettings

__all__ = ["retrain", "replan", "random_pairs", "vin_passes"]


def _summary(rep, wall: float) -> dict:
    runs = rep.runs
    conv = [r["converged_episode"] for r in runs if r["converged"]]
    return {"env_steps_mean": statistics.mean(r["total_steps"] for r in runs),
            "episode_mean": statistics.mean(conv) if conv else None, "converged": len(conv),
            "optimal": sum(r["greedy_optimal"] for r in runs), "runs": len(runs), "wall_s": wall}


def retrain(old, new, start, goal, algo: str, overrides: dict, seeds: int) -> dict:
    """One learner (``algo`` with the ReproduceSettings ``overrides``, ``seeds`` runs in one batch)
    trained on ``old``, then trained on ``new`` to its stop rule from scratch and warm-started.

    Returns ``{"old", "scratch", "warm"}``, each the mean env steps and converged episode, how
    many runs converged and how many final greedy paths are optimal, and the wall time.

    Example:
        >>> import torch
        >>> from iql_torch.world import GridMap
        >>> m = GridMap(torch.zeros(2, 3, dtype=torch.bool))
        >>> r = retrain(m, m, (0, 0), (2, 1), "cql", {}, seeds=2)
        >>> r["scratch"]["optimal"], r["warm"]["runs"]
        (2, 2)
    """
    kw = dict(start=start, goal=goal, seeds=seeds, algos=(algo,), ablations=False, **overrides)
    prep_old = prepare(ReproduceSettings(map=old, **kw))
    first = train_tabular(prep_old.problem, prep_old.configs, prep_old.train_settings, seed=prep_old.seeds)
    prep = prepare(ReproduceSettings(map=new, **kw))
    scratch = train_tabular(prep.problem, prep.configs, prep.train_settings, seed=prep.seeds)
    run = NativeLoop(prep.problem, prep.configs, prep.train_settings, prep.seeds)
    q = first.q.clone()
    idx, val = illegal_slots(prep.problem, run.q)  # the new map's illegal moves keep their initial values
    q.view(-1)[idx] = val
    run.q.copy_(q)
    warm = run.run()
    return {"old": _summary(finish(prep_old, first), first.wall_time),
            "scratch": _summary(finish(prep, scratch), scratch.wall_time),
            "warm": _summary(finish(prep, warm), warm.wall_time)}


def random_pairs(grid, start, n: int, seed: int = 0) -> list:
    """``n`` random ``(start, goal)`` cell pairs (start != goal) of the cells ``grid`` connects to ``start``.

    Example:
        >>> import torch
        >>> from iql_torch.world import GridMap
        >>> pairs = random_pairs(GridMap(torch.zeros(2, 2, dtype=torch.bool)), (0, 0), 3)
        >>> len(pairs), all(a != b for a, b in pairs)
        (3, True)
    """
    reach = torch.isfinite(distance_to_goal(grid, [start])[0]).nonzero().flip(-1)  # (x, y) cells
    gen = torch.Generator().manual_seed(seed)
    pairs = []
    while len(pairs) < n:
        a, b = torch.randint(reach.shape[0], (2,), generator=gen).tolist()
        if a != b:
            pairs.append((tuple(reach[a].tolist()), tuple(reach[b].tolist())))
    return pairs


def vin_passes(grids, pairs) -> int:
    """The most moves of an optimal path over ``pairs`` on each of ``grids`` (a VIN plans them
    exactly with that many passes).

    Example:
        >>> import torch
        >>> from iql_torch.world import GridMap
        >>> vin_passes([GridMap(torch.zeros(1, 5, dtype=torch.bool))], [((0, 0), (4, 0))])
        4
    """
    return max(len(shortest_path(m, a, b)) - 1 for m in grids for a, b in pairs)


def _eval_summary(res) -> dict:
    rows, o = res["rows"], res["overall"]
    first = rows[0]
    rand = rows[1:]
    ok = [r for r in rand if r["reached"]]
    return {"case": {k: first[k] for k in ("start", "goal", "optimum", "reached", "octile", "gap")},
            "pairs": len(rand), "success_rate": len(ok) / len(rand),
            "mean_gap": statistics.mean(r["gap"] for r in ok) if ok else None,
            "optimal_rows": sum(r["gap"] < 1e-6 for r in ok), "wall_s": o["total_s"], "rows": rows}


def replan(old, new, start, goal, n_pairs: int, learned, vin_k: int | None = None) -> dict:
    """The exact VIN planner and the ``learned`` VIN policy on ``old`` and ``new``, no training on either.

    The pairs: ``(start, goal)`` and ``n_pairs`` :func:`random_pairs`, the same on both maps;
    the planner plans with ``k`` = :func:`vin_passes` passes, the learned net with ``vin_k``
    (None: ``k``, or the passes it trained with if more). Returns ``k``, ``k_learned``, the
    pairs and ``results[f"{net}/{map}"]`` (net ``planner`` / ``learned``, map ``old`` /
    ``new``): the first pair's row, the random pairs' success rate, mean gap and optimal
    rows, and the wall time.

    Example:
        >>> from iql_torch.rl import VINQ
        >>> from iql_torch.world import GridMap
        >>> old, new = GridMap.from_ascii("....\\n.##.\\n...."), GridMap.from_ascii(".#..\\n.##.\\n....")
        >>> res = replan(old, new, (0, 0), (3, 0), 4, VINQ.planner(8, k=2))
        >>> res["k"], res["results"]["planner/new"]["case"]["optimum"], res["results"]["learned/new"]["success_rate"]
        (7, 7.0, 1.0)
    """
    from iql_torch.rl import VINQ

    pairs = [(start, goal)] + random_pairs(new, start, n_pairs)
    k = vin_passes([old, new], pairs)
    k_net = max(k, learned.config["k"]) if vin_k is None else vin_k  # never fewer passes than it trained with
    nets = {"planner": VINQ.planner(8, k=k), "learned": learned.with_k(k_net)}
    out = {"k": k, "k_learned": k_net, "pairs": [[list(a), list(b)] for a, b in pairs], "results": {}}
    for name, net in nets.items():
        for label, grid in (("old", old), ("new", new)):
            pool = MapFilePool.from_maps([grid], [pairs], pick="seed")
            t0 = time.perf_counter()
            summ = _eval_summary(evaluate_policy(net, pool))
            summ["call_wall_s"] = time.perf_counter() - t0
            summ["k"] = net.config["k"]
            out["results"][f"{name}/{label}"] = summ
    return out

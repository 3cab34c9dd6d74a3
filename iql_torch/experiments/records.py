"""Per-run records and per-algorithm summaries of a trained batch.

* :func:`run_records` -- one dict per env: algorithm, seed, convergence, the greedy path;
* :func:`summarise` -- per algorithm, means and sample standard deviations over its runs.

Example:
    >>> recs = [{"algo": "a", "greedy_reached": r, "greedy_moves": 3 if r else None,
    ...          "greedy_octile": 3.0 if r else None, "greedy_optimal": r, "converged": r,
    ...          "converged_episode": 9 if r else None, "repeated_moves": 3, "repeated_octile": 3.0,
    ...          "episodes": 9, "total_steps": 40} for r in (True, False)]
    >>> s = summarise(recs, ["a"])[0]
    >>> s["runs"], s["greedy_success"], s["episodes_mean"]
    (2, 1, 9.0)
"""

from __future__ import annotations

import math
import statistics
from typing import Sequence

from iql_torch.train import TrainResult
from iql_torch.world import path_length

__all__ = ["run_records", "summarise"]


def _f(x) -> float | None:
    x = float(x)
    return None if math.isnan(x) else x


def run_records(result: TrainResult, seeds: Sequence[int], width: int, opt_octile: float) -> list[dict]:
    """One dict per env: the algorithm, its seed and every per-run number.

    ``greedy_*`` are the greedy rollout of the final Q-table; ``repeated_*`` the last
    successful path of learning (the repeated one for a converged run).

    Example:
        >>> import torch
        >>> from iql_torch.train import TrainSettings, train_tabular
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1), batch_size=2)
        >>> b = train_tabular(p, ["iql", "cql"], TrainSettings(max_episodes=100), seed=[7, 7], backend="torch")
        >>> r = run_records(b, [7, 7], 3, 1 + 2 ** 0.5)
        >>> [(x["algo"], x["seed"], x["greedy_moves"], x["greedy_optimal"]) for x in r]
        [('iql', 7, 2, True), ('cql', 7, 2, True)]
    """
    m, g = result.metrics, result.greedy
    out = []
    for i, name in enumerate(result.algos):
        reached = bool(g.reached[i])
        # exact float64 length of the path (the rollout sums float32 step lengths)
        oct_ = float(path_length(g.path(i, width))) if reached else float(g.octile[i])
        out.append({
            "algo": name,
            "seed": int(seeds[i]),
            "converged": bool(m["converged"][i]),
            "converged_episode": int(m["converged_episode"][i]) if bool(m["converged"][i]) else None,
            "episodes": int(m["episodes"][i]),
            "successes": int(m["successes"][i]),
            "total_steps": int(m["total_steps"][i]),
            "repeated_moves": int(m["repeated_moves"][i]) if int(m["repeated_moves"][i]) >= 0 else None,
            "repeated_octile": _f(m["repeated_octile"][i]),
            "greedy_reached": reached,
            "greedy_moves": int(g.moves[i]) if reached else None,
            "greedy_octile": oct_ if reached else None,
            "greedy_optimal": reached and abs(oct_ - opt_octile) < 1e-9 * max(1.0, opt_octile),
            "greedy_path": [list(c) for c in g.path(i, width)] if reached else None,
        })
    return out


def _mean_std(xs) -> tuple[float | None, float | None]:
    xs = [float(x) for x in xs if x is not None]
    if not xs:
        return None, None
    return statistics.fmean(xs), (statistics.stdev(xs) if len(xs) > 1 else None)


def summarise(records: Sequence[dict], names: Sequence[str]) -> list[dict]:
    """Per algorithm: means and sample standard deviations over its runs.

    Final-path numbers are over runs whose greedy rollout reached the goal; repeated-path
    numbers and the convergence episode over converged runs.

    Example:
        >>> recs = [{"algo": "a", "greedy_reached": True, "greedy_moves": 3, "greedy_octile": 3.5,
        ...          "greedy_optimal": True, "converged": True, "converged_episode": 10, "repeated_moves": 3,
        ...          "repeated_octile": 3.5, "episodes": 10, "total_steps": 99}]
        >>> s = summarise(recs, ["a"])[0]
        >>> s["runs"], s["final_octile_mean"], s["final_octile_std"], s["converged"]
        (1, 3.5, None, 1)
    """
    out = []
    for name in names:
        rs = [r for r in records if r["algo"] == name]
        ok = [r for r in rs if r["greedy_reached"]]
        conv = [r for r in rs if r["converged"]]
        row = {"algo": name, "runs": len(rs), "greedy_success": len(ok),
               "greedy_optimal": sum(r["greedy_optimal"] for r in rs), "converged": len(conv)}
        for key, src, pool in (
            ("final_moves", "greedy_moves", ok), ("final_octile", "greedy_octile", ok),
            ("repeated_moves", "repeated_moves", conv), ("repeated_octile", "repeated_octile", conv),
            ("converged_episode", "converged_episode", conv), ("episodes", "episodes", rs),
            ("env_steps", "total_steps", rs),
        ):
            row[f"{key}_mean"], row[f"{key}_std"] = _mean_std(r[src] for r in pool)
        out.append(row)
    return out

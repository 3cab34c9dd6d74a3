"""The native trainer's inputs: rule tables, per-env algorithm tensors, what it cannot run.

Example:
    >>> rule_table(None).shape
    torch.Size([4, 2])
"""

from __future__ import annotations

from typing import Sequence

import torch

from iql_torch.core.explore import SCHEDULES, HeuristicRules, KeepHeading, TowardGoal
from iql_torch.core.grid import build_tables, step_cells
from iql_torch.core.planning import PLANNERS
from iql_torch.core.td import UPDATE_RULES
from iql_torch.learn import AlgoConfig
from iql_torch.world import GridProblem

__all__ = ["rule_table", "unsupported"]


def rule_table(rules: HeuristicRules | None) -> torch.Tensor:
    """int64 [R, 2] (kind, parameter) of a heuristic rule set the native code can run.

    Kind 0 is :class:`~iql_torch.core.explore.TowardGoal` (parameter: ``offset``), kind 1
    :class:`~iql_torch.core.explore.KeepHeading` (parameter: ``spread``); ``None`` means
    the default rule set.

    Raises:
        NotImplementedError: any other rule (e.g. a custom function): use the torch backend.

    Example:
        >>> rule_table(None).tolist()
        [[0, 0], [0, 1], [0, 2], [1, 1]]
        >>> rule_table(HeuristicRules([KeepHeading(0), TowardGoal(3)])).tolist()
        [[1, 0], [0, 3]]
    """
    if rules is None:
        rules = HeuristicRules.default()
    seq = rules.rules if isinstance(rules, HeuristicRules) else list(rules)
    out = []
    for r in seq:
        # exact types: a subclass may compute something else in __call__
        if type(r) is TowardGoal:
            out.append((0, r.offset))
        elif type(r) is KeepHeading:
            out.append((1, r.spread))
        else:
            raise NotImplementedError(
                f"the native trainer runs only TowardGoal/KeepHeading rules, not {getattr(r, '__name__', None) or r!r}; "
                "use the torch backend for custom heuristics"
            )
    return torch.tensor(out, dtype=torch.int64).reshape(-1, 2)


def _algo_tensors(configs: Sequence[AlgoConfig]) -> tuple[torch.Tensor, torch.Tensor]:
    ints = [
        [UPDATE_RULES[c.update], int(c.backtracking), int(c.heuristic), int(c.staged), int(c.heuristic_episodes),
         int(c.shaping is not None), c.planning_steps, PLANNERS[c.planning]]
        for c in configs
    ]
    floats = [
        [c.alpha, c.gamma, 0.0 if isinstance(c.q_init, str) else c.q_init, c.eps_final, SCHEDULES[c.schedule.kind], c.schedule.eps0, c.schedule.eps_min,
         c.schedule.decay, c.planning_threshold]
        for c in configs
    ]
    return torch.tensor(ints, dtype=torch.int64).reshape(-1, 8), torch.tensor(floats, dtype=torch.float32).reshape(-1, 9)


def _move_lengths(n_actions: int) -> torch.Tensor:
    """float64 [A]: what ``step_cells`` reports as moved per heading, as the tracker sums it."""
    t = build_tables(torch.zeros(3, 3, dtype=torch.bool), n_actions)
    a = torch.arange(n_actions)
    moved = step_cells(t, torch.zeros_like(a), torch.full_like(a, 4), a)[2]
    return moved.to(torch.float64).contiguous()


def _cpu_long(t: torch.Tensor) -> torch.Tensor:
    return t.to(torch.int64).contiguous()


def unsupported(problem: GridProblem, rules: HeuristicRules | None = None) -> str | None:
    """Why the native trainer cannot run this batch (None if it can), without building it.

    It runs CPU problems with 4 or 8 actions and the heuristic rule sets
    :func:`rule_table` encodes; :func:`train_native` raises NotImplementedError with
    this reason, :func:`~iql_torch.train.resolve_backend` falls back to torch on it.

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
        >>> unsupported(p) is None, unsupported(p.to("meta"))
        (True, 'the native trainer runs on the CPU; the problem is on meta')
    """
    if problem.device.type != "cpu" or problem.tables.device.type != "cpu":
        return f"the native trainer runs on the CPU; the problem is on {problem.device}"
    if problem.n_actions not in (4, 8):
        return f"the native trainer supports 4 or 8 actions, got {problem.n_actions}"
    try:
        rule_table(rules)
    except NotImplementedError as e:
        return str(e)
    return None

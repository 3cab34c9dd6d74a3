"""The native loop's inputs: the op's tensor groups (packed with :mod:`.layout`), rule tables,
what it cannot run.

Example:
    >>> rule_table(None).shape
    torch.Size([4, 2])
"""

from __future__ import annotations

from typing import Sequence

import torch

from iql_torch.core.explore import HeuristicRules, KeepHeading, TowardGoal
from iql_torch.core.grid import build_tables, step_cells
from iql_torch.learn import AlgoConfig, has_shaping, potential_table, trace_tables
from iql_torch.world import GridProblem
from ..settings import TrainSettings
from .layout import ALGO_FLOAT, ALGO_INT, RULE, RULE_KINDS, SETTINGS
from .planning import PLAN_FIELDS

__all__ = ["rule_table", "unsupported", "op_groups", "run_group"]


def rule_table(rules: HeuristicRules | None) -> torch.Tensor:
    """int64 [R, 2] (:data:`~.layout.RULE`: kind, parameter) of a heuristic rule set the native code can run.

    Kind 0 (:data:`~.layout.RULE_KINDS`) is :class:`~iql_torch.core.explore.TowardGoal`
    (parameter: ``offset``), kind 1 :class:`~iql_torch.core.explore.KeepHeading`
    (parameter: ``spread``); ``None`` means the default rule set.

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
            out.append((RULE_KINDS["toward_goal"], r.offset))
        elif type(r) is KeepHeading:
            out.append((RULE_KINDS["keep_heading"], r.spread))
        else:
            raise NotImplementedError(
                f"the native trainer runs only TowardGoal/KeepHeading rules, not {getattr(r, '__name__', None) or r!r}; "
                "use the torch backend for custom heuristics"
            )
    return torch.tensor(out, dtype=RULE.dtype).reshape(-1, RULE.stride)


def op_groups(problem: GridProblem, configs: Sequence[AlgoConfig], settings: TrainSettings, seeds: torch.Tensor,
              rules: HeuristicRules | None) -> dict:
    """The op's fixed groups for a run: ``problem`` and ``algos`` (tensors, :data:`~.layout.GROUPS`)
    and ``settings`` (ints, :data:`~.layout.SETTINGS`, with ``first`` / ``last`` set per chunk).

    Example:
        >>> from iql_torch.learn import ALGOS
        >>> p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1))
        >>> g = op_groups(p, [ALGOS["iql"]], TrainSettings(max_episodes=5), torch.zeros(1, dtype=torch.int64), None)
        >>> sorted(g["problem"])[:3], g["algos"]["algo_int"].shape, g["settings"]["max_episodes"]
        (['goal_cell', 'legal', 'map_index'], torch.Size([1, 8]), 5)
    """
    t = problem.tables
    prob = {
        "next_cell": _cpu_long(t.next_cell), "legal": t.legal.to(torch.bool).contiguous(),
        "map_index": _cpu_long(problem.map_index), "start_cell": _cpu_long(problem.start_cell),
        "goal_cell": _cpu_long(problem.goal_cell), "reward": problem.reward.to(torch.float32).contiguous(),
        "max_steps": _cpu_long(problem.max_steps), "seeds": _cpu_long(seeds),
        "move_len": _move_lengths(problem.n_actions),
    }
    if problem.start_candidates is not None:
        prob["start_candidates"] = problem.start_candidates.to(torch.bool).contiguous()
    if problem.slip_prob is not None:
        prob["slip_prob"] = problem.slip_prob.to(torch.float32).contiguous()
    trace_len, trace_off, trace_w = trace_tables(configs, int(problem.max_steps.max()) if problem.batch else 1)
    algos = {"algo_int": ALGO_INT.pack(configs), "algo_float": ALGO_FLOAT.pack(configs), "rules": rule_table(rules),
             "trace_len": trace_len, "trace_off": trace_off, "trace_w": trace_w}
    if has_shaping(configs):
        algos["potential"] = potential_table(problem, configs, "cpu").contiguous()
    values = {"width": problem.width, "max_episodes": settings.max_episodes, "repeat": settings.repeat,
              "stop_on_converge": settings.stop_on_converge, "history": settings.history,
              "max_env_steps": settings.max_env_steps or 2**63 - 1, "first": 1, "last": 1}
    return {"problem": prob, "algos": algos, "settings": {k: int(values[k]) for k in SETTINGS}}


def run_group(q: torch.Tensor, state: torch.Tensor, octile: torch.Tensor, plan: dict | None) -> dict:
    """The op's ``run`` group, updated in place: Q-tables, state rows, octile lengths and the
    planning model's tensors (``plan_<field>``; none without planning).

    Example:
        >>> sorted(run_group(torch.zeros(1, 2, 4), torch.zeros(1, 13, dtype=torch.int64), torch.zeros(1), None))
        ['octile', 'q', 'state']
    """
    out = {"q": q, "state": state, "octile": octile}
    if plan is not None:
        out.update({f"plan_{f}": plan[f] for f in PLAN_FIELDS})
    return out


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
    :func:`rule_table` encodes; :class:`~iql_torch.train.NativeLoop` raises NotImplementedError with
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

"""Algorithm configs: :class:`AlgoConfig`, the named configs and per-env vectors of their fields.

:class:`AlgoConfig` is the one place where the algorithms' defaults live (its field
defaults, and the named configs :data:`ALGOS` / :data:`ABLATIONS` built from them).
The learners turn a list of B configs into per-env tensors with :func:`per_env` and
:func:`per_env_field`, which look at each distinct config object once.

Example:
    >>> ALGOS["cql"].alpha, ALGOS["cql"].gamma, ALGOS["iql"].eps_final
    (0.1, 0.99, 0.001)
    >>> per_env_field(resolve_algos(["cql", "iql"], 2), "backtracking", torch.bool, None).tolist()
    [False, True]
"""

from __future__ import annotations

import dataclasses
import math
import operator
from dataclasses import dataclass, field
from typing import Sequence

import torch

from iql_torch.core.explore import Schedule
from iql_torch.core.numeric import float32_problem
from iql_torch.core.planning import PLANNERS
from iql_torch.core.td import UPDATE_RULES

__all__ = ["AlgoConfig", "ALGOS", "ABLATIONS", "Q_HEURISTICS", "resolve_algos", "per_env", "per_env_field"]

#: the heuristic initialisations ``AlgoConfig.q_init`` may name (see :mod:`iql_torch.learn.qinit`)
Q_HEURISTICS = ("octile", "exact")


@dataclass(frozen=True)
class AlgoConfig:
    """One learner's settings; its field defaults are the algorithms' defaults (classic
    Q-learning's config, ``ALGOS["cql"]``) and the one place they are written down.

    Attributes:
        name: a label for reports.
        update: ``"q_learning"``, ``"sarsa"`` or ``"expected_sarsa"``.
        backtracking: keep the episode's chain and sweep it in reverse at the goal (IQL).
        heuristic: random actions drawn by the heuristic rule set while a state has been
            repeated fewer than 3 times in the episode (IQL).
        staged: the paper's stages: epsilon 1 for ``heuristic_episodes`` episodes, then
            the schedule, then ``eps_final`` once the stop rule has fired.
        schedule: the epsilon schedule.
        heuristic_episodes: stage 1's length in episodes (``staged`` configs).
        eps_final: epsilon in stage 3 (``staged`` configs).
        alpha, gamma: learning rate and discount.
        q_init: initial Q value: a number (0, the default, is optimistic under the negative
            ``octile`` rewards; ``"zero"`` is read as 0.0), or a heuristic table built from the
            env's map and goal: ``"octile"`` (Q0 = -(move cost + discounted octile distance
            of the next cell), an upper bound on the optimal Q) or ``"exact"`` (the same with
            the planner's distances); see :mod:`iql_torch.learn.qinit`.
        shaping: potential-based reward shaping (None: off), the learner sees
            ``r + gamma Phi(s') - Phi(s)`` (``Phi`` = 0 at the goal) with ``Phi`` the state-value
            bound U of ``"octile"`` or ``"exact"``; see :mod:`iql_torch.learn.shaping`.
        trace_lambda: Watkins Q(lambda) with replacing traces, in [0, 1] (Q-learning only;
            0, the default, is plain Q-learning): each TD error also updates the
            episode's earlier state-action pairs since the last exploratory action,
            weighted ``(gamma * lambda) ** age``; see :mod:`iql_torch.core.traces`.
        planning_steps: planning updates after each real step (0, the default: none).
            Each env learns a deterministic model of the transitions it took and backs
            pairs up with the Q-learning (max) backup on it, whatever ``update`` is
            (SARSA plans with the max backup too); see :mod:`iql_torch.core.planning`.
        planning: which pairs: ``"prioritized"`` (prioritized sweeping, Moore & Atkeson
            1993) or ``"random"`` (Dyna-Q, Sutton 1990: uniform over the visited pairs).
        planning_threshold: prioritized sweeping's theta: a pair is queued only if its
            TD error exceeds it (>= 0).

    Example:
        >>> ALGOS["iql"].schedule.kind, ALGOS["cql"].schedule.kind
        ('inverse', 'multiplicative')
        >>> ALGOS["cql"].replace(alpha=0.2).alpha
        0.2
    """

    name: str = "cql"
    update: str = "q_learning"
    backtracking: bool = False
    heuristic: bool = False
    staged: bool = False
    schedule: Schedule = field(default_factory=Schedule)  # the Schedule dataclass holds its defaults
    heuristic_episodes: int = 1
    eps_final: float = 0.0
    alpha: float = 0.1
    gamma: float = 0.99
    q_init: "float | str" = 0.0
    shaping: "str | None" = None
    trace_lambda: float = 0.0
    planning_steps: int = 0
    planning: str = "prioritized"
    planning_threshold: float = 1e-4

    def __post_init__(self):
        if self.update not in UPDATE_RULES:
            raise ValueError(f"unknown update rule {self.update!r}; choose from {sorted(UPDATE_RULES)}")
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha must lie in (0, 1], got {self.alpha}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {self.gamma}")
        if not 0.0 <= self.eps_final <= 1.0:
            raise ValueError(f"eps_final must lie in [0, 1], got {self.eps_final}")
        if isinstance(self.heuristic_episodes, bool) or not isinstance(self.heuristic_episodes, int) \
                or self.heuristic_episodes < 0:
            raise ValueError(f"heuristic_episodes must be an int >= 0, got {self.heuristic_episodes!r}")
        if isinstance(self.q_init, str):
            if self.q_init == "zero":
                object.__setattr__(self, "q_init", 0.0)
            elif self.q_init not in Q_HEURISTICS:
                raise ValueError(f"q_init must be a number, 'zero', {' or '.join(map(repr, Q_HEURISTICS))}, "
                                 f"got {self.q_init!r}")
        elif isinstance(self.q_init, bool) or not isinstance(self.q_init, (int, float)):
            raise ValueError(f"q_init must be a number, 'zero', {' or '.join(map(repr, Q_HEURISTICS))}, "
                             f"got {self.q_init!r}")
        elif not math.isfinite(self.q_init):
            raise ValueError(f"q_init must be finite, got {self.q_init}")
        if isinstance(self.trace_lambda, bool) or not isinstance(self.trace_lambda, (int, float)) \
                or not 0.0 <= self.trace_lambda <= 1.0:
            raise ValueError(f"trace_lambda must be a number in [0, 1], got {self.trace_lambda!r}")
        if self.trace_lambda > 0.0 and self.update != "q_learning":
            raise ValueError(f"trace_lambda={self.trace_lambda} asks for Watkins Q(lambda) traces, a Q-learning "
                             f"method (they are cut at exploratory actions); update={self.update!r} cannot use "
                             "them: set update='q_learning' or trace_lambda=0")
        if self.shaping is not None and self.shaping not in Q_HEURISTICS:
            raise ValueError(f"shaping must be None, {' or '.join(map(repr, Q_HEURISTICS))}, got {self.shaping!r}")
        if isinstance(self.planning_steps, bool) or not isinstance(self.planning_steps, int) \
                or self.planning_steps < 0:
            raise ValueError(f"planning_steps must be an int >= 0, got {self.planning_steps!r}")
        if self.planning not in PLANNERS:
            raise ValueError(f"unknown planning {self.planning!r}; choose from {sorted(PLANNERS)}")
        if isinstance(self.planning_threshold, bool) or not isinstance(self.planning_threshold, (int, float)) \
                or not 0.0 <= self.planning_threshold < math.inf:
            raise ValueError(f"planning_threshold must be a finite number >= 0, got {self.planning_threshold!r}")
        if self.backtracking and self.update != "q_learning":
            raise ValueError("backtracking sweeps use the Q-learning update; set update='q_learning'")
        for name in ("alpha", "gamma", "eps_final", "q_init", "trace_lambda", "planning_threshold"):
            v = getattr(self, name)  # each becomes a float32 tensor: no overflow to inf, no nonzero value lost
            if not isinstance(v, str) and float32_problem(v):
                raise ValueError(f"{name} = {v!r} is {float32_problem(v)}")

    def replace(self, **changes) -> "AlgoConfig":
        """A copy with some fields changed (``schedule`` may be given as a dict of its fields).

        Example:
            >>> ALGOS["iql"].replace(name="iql-slow", schedule={"eps0": 0.5}).schedule.eps0
            0.5
        """
        if isinstance(changes.get("schedule"), dict):
            changes["schedule"] = dataclasses.replace(self.schedule, **changes["schedule"])
        return dataclasses.replace(self, **changes)


_CQL = AlgoConfig(name="cql")
_IQL = AlgoConfig(
    name="iql", backtracking=True, heuristic=True, staged=True,
    schedule=Schedule("inverse", eps0=1.0, eps_min=0.0, decay=1.0), eps_final=0.001,
)

#: the paper's three algorithms
ALGOS: dict[str, AlgoConfig] = {
    "cql": _CQL,
    "sarsa": _CQL.replace(name="sarsa", update="sarsa"),
    "iql": _IQL,
}

#: ablations of IQL (and a CQL control) for ``iql-torch reproduce --ablations``
ABLATIONS: dict[str, AlgoConfig] = {
    "iql-no-backtracking": _IQL.replace(name="iql-no-backtracking", backtracking=False),
    "iql-no-heuristic": _IQL.replace(name="iql-no-heuristic", heuristic=False),
    "iql-cql-epsilon": _IQL.replace(name="iql-cql-epsilon", schedule=_CQL.schedule),
    "cql-2x-alpha": _CQL.replace(name="cql-2x-alpha", alpha=2 * _CQL.alpha),
}


def resolve_algos(algos: "str | AlgoConfig | Sequence[str | AlgoConfig]", batch: int) -> list[AlgoConfig]:
    """One config per env from a name, a config, or a list of B of them.

    Example:
        >>> [c.name for c in resolve_algos(["cql", "iql"], 2)]
        ['cql', 'iql']
    """
    if isinstance(algos, (str, AlgoConfig)):
        algos = [algos] * batch
    out = []
    for a in algos:
        if isinstance(a, str):
            table = {**ALGOS, **ABLATIONS}
            if a not in table:
                raise ValueError(f"unknown algorithm {a!r}; choose from {sorted(table)}")
            a = table[a]
        elif not isinstance(a, AlgoConfig):
            raise TypeError(f"an algorithm must be a name or an AlgoConfig, got {type(a).__name__}")
        out.append(a)
    if len(out) != batch:
        raise ValueError(f"got {len(out)} algorithm configs for a batch of {batch}")
    return out


_DISTINCT: list = [[], None, None]  # the last (copy of the configs, distinct configs, index tensor)


def distinct_configs(configs) -> tuple[list, torch.Tensor]:
    """The distinct config objects of ``configs`` (by identity) and each env's index into them
    (learn-internal: ``per_env`` and ``qinit`` share it; the last answer is cached).

    Example:
        >>> a, b = ALGOS["cql"], ALGOS["iql"]
        >>> uniq, idx = distinct_configs([a, b, a])
        >>> [c is a for c in uniq], idx.tolist()
        ([True, False], [0, 1, 0])
    """
    last = _DISTINCT[0]
    if len(last) == len(configs) and all(map(operator.is_, last, configs)):
        return _DISTINCT[1], _DISTINCT[2]
    index: dict = {}
    uniq: list = []
    idx = []
    for c in configs:
        k = index.get(id(c))
        if k is None:
            k = index[id(c)] = len(uniq)
            uniq.append(c)
        idx.append(k)
    out = (uniq, torch.tensor(idx, dtype=torch.int64))
    _DISTINCT[:] = [list(configs), *out]
    return out


def per_env(configs, row, dtype, device) -> torch.Tensor:
    """``torch.tensor([row(c) for c in configs])``, built once per distinct config object
    (a batch of a million envs usually holds a handful of configs).

    Example:
        >>> per_env([ALGOS["cql"]] * 3, lambda c: [c.alpha, c.gamma], torch.float64, None).shape
        torch.Size([3, 2])
    """
    uniq, idx = distinct_configs(configs)
    return torch.tensor([row(c) for c in uniq], dtype=dtype)[idx].to(device)


def per_env_field(configs, attr, dtype, device) -> torch.Tensor:
    """Each env's config field ``attr`` as a [B] tensor (:func:`per_env` of ``getattr``).

    Example:
        >>> per_env_field([ALGOS["cql"], ALGOS["iql"]], "q_init", torch.float32, None).tolist()
        [0.0, 0.0]
    """
    return per_env(configs, lambda c: getattr(c, attr), dtype, device)

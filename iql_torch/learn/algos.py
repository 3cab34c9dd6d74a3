"""Algorithm configs: :class:`AlgoConfig` and the named configs (stdlib only, no torch).

:class:`AlgoConfig` is the one place where the algorithms' defaults live (its field
defaults, and the named configs :data:`ALGOS` / :data:`ABLATIONS` built from them).
The learners turn a list of B configs into per-env tensors with
:func:`~iql_torch.learn.vectors.per_env` (:mod:`iql_torch.learn.vectors`).

Example:
    >>> ALGOS["cql"].alpha, ALGOS["cql"].gamma, ALGOS["iql"].eps_final
    (0.1, 0.99, 0.001)
    >>> [c.backtracking for c in resolve_algos(["cql", "iql"], 2)]
    [False, True]
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

from iql_torch.core.choices import PLANNERS, UPDATE_RULES, Schedule
from iql_torch.core.schema import check_fields, setting

__all__ = ["AlgoConfig", "ALGOS", "ABLATIONS", "Q_HEURISTICS", "resolve_algos"]

#: the heuristic initialisations ``AlgoConfig.q_init`` may name (see :mod:`iql_torch.learn.qinit`)
Q_HEURISTICS = ("octile", "exact")


@dataclass(frozen=True)
class AlgoConfig:
    """One learner's settings; its field defaults are the algorithms' defaults (classic
    Q-learning's config, ``ALGOS["cql"]``) and the one place they are written down.
    Each field is a :func:`~iql_torch.core.schema.setting`: its help, choices and bounds
    are declared beside its default, and the command line, config files and sweep files
    read them from there (a field added here is an option of each).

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
            ``octile`` rewards; ``"zero"`` is 0.0), or a heuristic table, ``"octile"`` or
            ``"exact"`` (:mod:`iql_torch.learn.qinit`).
        shaping: potential-based reward shaping with the bound of ``"octile"`` or ``"exact"``
            as the potential (None: off; :mod:`iql_torch.learn.shaping`).
        trace_lambda: Watkins Q(lambda) with replacing traces, in [0, 1] (Q-learning only; 0:
            plain Q-learning; :mod:`iql_torch.core.traces`).
        planning_steps: planning updates after each real step from a learned model, with the
            max backup whatever ``update`` is (0: none; :mod:`iql_torch.core.planning`).
        planning: ``"prioritized"`` (prioritized sweeping) or ``"random"`` (Dyna-Q).
        planning_threshold: prioritized sweeping's theta: a pair is queued only if its
            TD error exceeds it (>= 0).

    Example:
        >>> ALGOS["iql"].schedule.kind, ALGOS["cql"].schedule.kind
        ('inverse', 'multiplicative')
        >>> ALGOS["cql"].replace(alpha=0.2).alpha
        0.2
    """

    name: str = setting("cql", help="a label for reports", cli=False, sweep=False)
    update: str = setting("q_learning", help="the TD update rule", choices=UPDATE_RULES, cli=False, sweep=False)
    backtracking: bool = setting(False, help="sweep the episode's chain in reverse at the goal", cli=False, sweep=False)
    heuristic: bool = setting(False, help="heuristic random actions in rarely repeated states", cli=False, sweep=False)
    staged: bool = setting(False, help="the paper's three exploration stages", cli=False, sweep=False)
    schedule: Schedule = setting(help="the epsilon schedule", default_factory=Schedule, cli=False, sweep=False)
    heuristic_episodes: int = setting(1, help="stage 1's length in episodes (staged configs)", bounds="[0, inf)",
                                      cli=False)
    eps_final: float = setting(0.0, help="epsilon in stage 3 (staged configs)", bounds="[0, 1]", cli=False)
    alpha: float = setting(0.1, help="learning rate (the cql-2x-alpha ablation uses twice it)", bounds="(0, 1]")
    gamma: float = setting(0.99, help="discount (gamma = 1 breaks the stop rule on open grids: see docs)",
                           bounds="[0, 1]")
    q_init: "float | str" = setting(
        0.0, help="initial Q: a value (0 is optimistic under negative rewards), zero, octile (-(move cost + "
        "discounted octile distance to the goal), an optimistic bound) or exact (the same with the planner's "
        "distances)", choices=Q_HEURISTICS, aliases={"zero": 0.0}, metavar="octile|zero|VALUE|exact")
    shaping: "str | None" = setting(
        None, kind="str", help="potential-based reward shaping with the octile or exact bound as the potential "
        "(none: off); the same greedy policies as the matching initialisation", choices=Q_HEURISTICS,
        metavar="none|octile|exact")
    trace_lambda: float = setting(0.0, help="Watkins Q(lambda) with replacing traces (0: one-step Q-learning; "
                                  "Q-learning algorithms only)", bounds="[0, 1]", metavar="L")
    planning_steps: int = setting(0, help="planning updates per real step from a learned model of the visited "
                                  "transitions (0: none)", bounds="[0, inf)", metavar="N")
    planning: str = setting("prioritized", help="what the planning updates pick: prioritized sweeping (largest TD "
                            "error first, then its predecessors) or random visited pairs (Dyna-Q)", choices=PLANNERS)
    planning_threshold: float = setting(1e-4, help="prioritized sweeping's theta: a pair is queued only if its TD "
                                        "error exceeds it", bounds="[0, inf)", cli=False)

    def __post_init__(self):
        check_fields(self)  # each field's kind, choices and bounds, as declared above
        if self.trace_lambda > 0.0 and self.update != "q_learning":
            raise ValueError(f"trace_lambda={self.trace_lambda} asks for Watkins Q(lambda) traces, a Q-learning "
                             f"method (they are cut at exploratory actions); update={self.update!r} cannot use "
                             "them: set update='q_learning' or trace_lambda=0")
        if self.backtracking and self.update != "q_learning":
            raise ValueError("backtracking sweeps use the Q-learning update; set update='q_learning'")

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

"""Tabular learners: algorithm configs and the per-env state both drivers share.

Three small torch-only classes carry everything a batched tabular learner needs between
steps, each built from one :class:`AlgoConfig` per env, so CQL, SARSA and IQL (and any
ablation) can sit side by side in one batch:

* :class:`Explorer` -- epsilon schedule, stages and heuristic: chooses actions.
* :class:`EpisodeTracker` -- visit counts, path identity, the stop rule and metrics.
* :class:`TDLearner` -- online TD updates (Q-learning, SARSA, Expected SARSA) and the
  backtracking memory with its reverse sweep.

The fused trainer (:mod:`iql_torch.train`) calls them directly on tensors; the TorchRL
shell (:mod:`iql_torch.rl`) wraps the same objects as modules and transforms.

Example:
    >>> cfgs = [ALGOS["cql"], ALGOS["iql"]]
    >>> Explorer(cfgs, n_actions=8).staged.tolist()
    [False, True]
"""

from __future__ import annotations

import dataclasses
import math
import operator
from dataclasses import dataclass, field
from typing import Sequence

import torch

from iql_torch.core.backtrack import ChainMemory, reverse_sweep
from iql_torch.core.bits import bit_tables, choose_bits, pack, unpack
from iql_torch.core.explore import (
    REPEAT_LIMIT,
    HeuristicContext,
    HeuristicRules,
    HeuristicTable,
    GoalHeadings,
    Schedule,
    epsilon_at,
    goal_heading,
    select_actions,
)
from iql_torch.core.grid import _lanes
from iql_torch.core.inplace import put_
from iql_torch.core.rng import Lane, uniform
from iql_torch.core.td import UPDATE_RULES, expected_sarsa_target, q_learning_target, sarsa_target, td_update
from iql_torch.core.tracking import PathHash, Streak, count_visit

__all__ = [
    "AlgoConfig", "ALGOS", "ABLATIONS", "resolve_algos", "init_q", "Explorer", "EpisodeTracker", "TDLearner",
    "GreedyPaths", "greedy_paths",
]


@dataclass(frozen=True)
class AlgoConfig:
    """One learner's settings.

    Attributes:
        name: a label for reports.
        update: ``"q_learning"``, ``"sarsa"`` or ``"expected_sarsa"``.
        backtracking: keep the episode's chain and sweep it in reverse at the goal (IQL).
        heuristic: random actions drawn by the heuristic rule set while a state has been
            repeated fewer than 3 times in the episode (IQL).
        staged: the paper's stages: epsilon 1 for ``heuristic_episodes`` episodes, then
            the schedule, then ``eps_final`` once the stop rule has fired.
        schedule: the epsilon schedule.
        alpha, gamma: learning rate and discount.
        q_init: initial Q value (0 is optimistic under the negative ``octile`` rewards).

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
    schedule: Schedule = field(default_factory=lambda: Schedule("multiplicative", 1.0, 0.01, 0.995))
    heuristic_episodes: int = 1
    eps_final: float = 0.0
    alpha: float = 0.1
    gamma: float = 0.99
    q_init: float = 0.0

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
        if not math.isfinite(self.q_init):
            raise ValueError(f"q_init must be finite, got {self.q_init}")
        if self.backtracking and self.update != "q_learning":
            raise ValueError("backtracking sweeps use the Q-learning update; set update='q_learning'")

    def replace(self, **changes) -> "AlgoConfig":
        """A copy with some fields changed (``schedule`` may be given as a dict of its fields)."""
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


def _distinct(configs) -> tuple[list, torch.Tensor]:
    """The distinct config objects of ``configs`` and each env's index into them."""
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


def _per_env(configs, row, dtype, device) -> torch.Tensor:
    """``torch.tensor([row(c) for c in configs])``, built once per distinct config object
    (a batch of a million envs usually holds a handful of configs)."""
    uniq, idx = _distinct(configs)
    return torch.tensor([row(c) for c in uniq], dtype=dtype)[idx].to(device)


def _vec(configs, attr, dtype, device):
    return _per_env(configs, lambda c: getattr(c, attr), dtype, device)


def init_q(configs: Sequence[AlgoConfig], n_cells: int, n_actions: int, device=None) -> torch.Tensor:
    """A fresh batched Q-table [B, S, A] filled with each config's ``q_init``.

    Example:
        >>> init_q([ALGOS["cql"].replace(q_init=-1.0)], 4, 8).unique().tolist()
        [-1.0]
    """
    q0 = _vec(configs, "q_init", torch.float32, device)
    return q0.view(-1, 1, 1).expand(len(configs), n_cells, n_actions).contiguous()


class Explorer:
    """Per-env action selection: schedules, stages and the heuristic (Alg. 1).

    Args:
        configs: one :class:`AlgoConfig` per env.
        n_actions: 4 or 8.
        rules: the heuristic rule set (default: :meth:`HeuristicRules.default`).

    Example:
        >>> ex = Explorer([ALGOS["iql"]], 8)
        >>> ex.epsilon(torch.tensor([4]), torch.tensor([False])).tolist(), ex.stage(torch.tensor([1]), torch.tensor([False])).tolist()
        ([0.25], [1])
    """

    def __init__(self, configs: Sequence[AlgoConfig], n_actions: int, rules: HeuristicRules | None = None, device=None):
        self.n_actions = n_actions
        self.rules = rules if rules is not None else HeuristicRules.default()
        self.schedule = _per_env(configs, lambda c: c.schedule.as_tensor().tolist(), torch.float32, device)
        self.staged = _vec(configs, "staged", torch.bool, device)
        self.heuristic = _vec(configs, "heuristic", torch.bool, device)
        self.heuristic_episodes = _vec(configs, "heuristic_episodes", torch.int64, device)
        self.eps_final = _vec(configs, "eps_final", torch.float32, device)
        self.any_heuristic = bool(self.heuristic.any())
        self._lanes = _lanes(device, Lane.EXPLORE, Lane.CHOICE)

    def stage(self, episode: torch.Tensor, converged: torch.Tensor) -> torch.Tensor:
        """Each env's stage (1, 2 or 3); envs without staging are always in stage 2."""
        s = torch.where(self.staged & (episode <= self.heuristic_episodes), 1, 2)
        return torch.where(self.staged & converged, 3, s)

    def epsilon(self, episode: torch.Tensor, converged: torch.Tensor) -> torch.Tensor:
        """Each env's epsilon in its current episode and stage."""
        stage = self.stage(episode, converged)
        eps = epsilon_at(self.schedule, episode)
        eps = torch.where(stage == 1, torch.ones_like(eps), eps)
        return torch.where(stage == 3, self.eps_final, eps)

    def select(
        self,
        q_values: torch.Tensor,
        legal: torch.Tensor,
        cell: torch.Tensor,
        goal_cell: torch.Tensor,
        width: int,
        prev_action: torch.Tensor,
        visits: torch.Tensor,
        eps: torch.Tensor,
        seed: torch.Tensor,
        counter: torch.Tensor,
    ) -> torch.Tensor:
        """Choose one action per env (int64 [B]).

        ``visits`` is the number of visits to the current cell in this episode
        (including the current one); ``eps`` comes from :meth:`epsilon`; ``seed`` and
        ``counter`` key the per-env random streams (lanes EXPLORE and CHOICE).
        """
        heur = use = None
        if self.any_heuristic:
            ctx = HeuristicContext(
                torch.div(cell, width, rounding_mode="floor"), cell % width,
                torch.div(goal_cell, width, rounding_mode="floor"), goal_cell % width,
                prev_action, legal, self.n_actions,
            )
            heur = self.rules(ctx)
            use = self.heuristic & (visits - 1 < REPEAT_LIMIT)
        u = uniform(seed.unsqueeze(-1), counter.unsqueeze(-1), self._lanes)
        action, _ = select_actions(q_values, legal, eps, u[:, 0], u[:, 1], heur, use)
        return action

    # -- the same choice on bit sets (the fused trainer's fast path) -------------------
    def heuristic_table(self, height: int, width: int, goal_cell: torch.Tensor,
                        headings: GoalHeadings | None = None) -> HeuristicTable | None:
        """The rule set tabulated for this grid and these goals (None if it cannot be)."""
        if not self.any_heuristic:
            return None
        return HeuristicTable.build(self.rules, self.n_actions, height, width, goal_cell, headings)

    def select_bits(
        self,
        q_values: torch.Tensor,
        legal_bits: torch.Tensor,
        cell: torch.Tensor,
        goal_cell: torch.Tensor,
        width: int,
        prev_action: torch.Tensor,
        visits: torch.Tensor | None,
        eps: torch.Tensor,
        seed: torch.Tensor,
        counter: torch.Tensor,
        table: HeuristicTable | None = None,
    ) -> torch.Tensor:
        """:meth:`select` with the legal moves as uint8 bit sets [B] (:mod:`iql_torch.core.bits`).

        Exactly the actions :meth:`select` chooses for ``unpack(legal_bits)``; ``table``
        (from :meth:`heuristic_table`) replaces the rule calls by lookups.
        """
        bt = bit_tables(self.n_actions, q_values.device)
        # max(-1).indices is argmax (the first maximum) and faster on the CPU
        greedy = (q_values + bt.neg(legal_bits)).max(-1).indices
        cand = legal_bits
        if self.any_heuristic:
            if table is not None:
                heur = table(cell, prev_action, legal_bits)
            else:
                ctx = HeuristicContext(
                    torch.div(cell, width, rounding_mode="floor"), cell % width,
                    torch.div(goal_cell, width, rounding_mode="floor"), goal_cell % width,
                    prev_action, unpack(legal_bits, self.n_actions), self.n_actions,
                )
                heur = pack(self.rules(ctx))
            cand = torch.where(self.heuristic & (visits - 1 < REPEAT_LIMIT), heur, legal_bits)
        u = uniform(seed.unsqueeze(-1), counter.unsqueeze(-1), self._lanes)
        return torch.where(u[:, 0] < eps, choose_bits(cand, u[:, 1], self.n_actions), greedy)


class EpisodeTracker:
    """Per-env episode bookkeeping and metrics: visits, path identity, the stop rule.

    State (all [B] unless noted): ``episode`` (1-based index of the current episode),
    ``visits`` [B, S] (this episode; int16 when ``max_visits`` fits, else int32; None
    with ``count_visits=False``), ``visits_here`` (visits to the current cell, int64),
    ``prev_action``, ``moves`` and ``octile``
    (this episode's steps and Euclidean length), ``converged``, ``converged_episode``
    (-1 if never), ``finished`` (stopped learning: converged with ``stop_on_converge``,
    or out of episodes), ``last_moves`` / ``last_octile`` (the last successful path),
    ``successes``; and, if ``history`` is on, ``steps_history`` int32 [B, E] and
    ``success_history`` bool [B, E].

    ``count_visits=False`` skips the visit counts (a batch without heuristic
    exploration never reads them): ``visits`` is None and ``visits_here`` stays 0.
    ``max_visits`` bounds a count (the step cap + 1) so that the counts can be int16.
    ``headings`` (:class:`~iql_torch.core.explore.GoalHeadings` for the envs' fixed
    goals) looks the start headings up instead of computing them.

    Example:
        >>> tr = EpisodeTracker(1, n_cells=3, width=3, n_actions=8, max_episodes=5, repeat=2)
        >>> m = torch.tensor([True])
        >>> for _ in range(2):
        ...     tr.start(m, torch.tensor([0]), torch.tensor([2]))
        ...     tr.step(m, torch.tensor([0]), torch.tensor([1]), torch.tensor([1.0]))
        ...     tr.step(m, torch.tensor([0]), torch.tensor([2]), torch.tensor([1.0]))
        ...     _ = tr.end(m, torch.tensor([True]))
        >>> tr.converged_episode.tolist(), tr.finished.tolist(), tr.last_moves.tolist()
        ([2], [True], [2])
    """

    def __init__(
        self,
        batch: int,
        n_cells: int,
        width: int,
        n_actions: int,
        max_episodes: int = 3000,
        repeat: int = 10,
        stop_on_converge: bool = True,
        history: bool = True,
        device=None,
        count_visits: bool = True,
        max_visits: int | None = None,
        headings: GoalHeadings | None = None,
    ):
        if max_episodes < 1 or repeat < 1:
            raise ValueError(f"max_episodes and repeat must be >= 1, got {max_episodes}, {repeat}")
        self.width, self.n_actions = width, n_actions
        self.max_episodes, self.repeat, self.stop_on_converge = max_episodes, repeat, stop_on_converge
        i64 = lambda: torch.zeros(batch, dtype=torch.int64, device=device)  # noqa: E731
        self.episode = i64() + 1
        small = max_visits is not None and max_visits <= torch.iinfo(torch.int16).max
        vdt = torch.int16 if small else torch.int32
        self.visits = torch.zeros(batch, n_cells, dtype=vdt, device=device) if count_visits else None
        self._base = torch.arange(batch, device=device) * n_cells  # row offsets into visits.view(-1)
        self._headings = headings
        self.visits_here = i64()
        self.prev_action = i64()
        self.moves = i64()
        self.octile = torch.zeros(batch, dtype=torch.float64, device=device)
        self.path = PathHash.empty(batch, device)
        self.streak = Streak.empty(batch, device)
        self.converged = torch.zeros(batch, dtype=torch.bool, device=device)
        self.finished = torch.zeros(batch, dtype=torch.bool, device=device)
        self.converged_episode = i64() - 1
        self.last_moves = i64() - 1
        self.last_octile = torch.full((batch,), float("nan"), dtype=torch.float64, device=device)
        self.successes = i64()
        self.total_steps = i64()
        self.history = history
        # may start() read a mask on the host? True on the CPU (cheap there); the fused trainer
        # sets it False where a step must never wait for the host (captured blocks, accelerators)
        self.host_sync = torch.device(device or "cpu").type == "cpu"
        if history:
            self.steps_history = torch.zeros(batch, max_episodes, dtype=torch.int32, device=device)
            self.success_history = torch.zeros(batch, max_episodes, dtype=torch.bool, device=device)

    def start(self, mask: torch.Tensor, cell: torch.Tensor, goal_cell: torch.Tensor) -> None:
        """Begin an episode at ``cell`` for the envs where ``mask`` is True."""
        if self.visits is not None:
            if self.host_sync:  # touch only the rows that start (a host sync)
                rows = mask.nonzero().flatten()
                self.visits.index_fill_(0, rows, 0)
                self.visits.view(-1)[self._base[rows] + cell[rows]] = 1  # = count_visit on cleared rows
            else:
                self.visits.masked_fill_(mask.unsqueeze(-1), 0)
                count_visit(self.visits, mask, cell, self._base)
            self.visits_here.copy_(torch.where(mask, 1, self.visits_here))
        if self._headings is not None:
            a_g = self._headings(cell)
        else:
            w = self.width
            a_g = goal_heading(cell // w, cell % w, goal_cell // w, goal_cell % w, self.n_actions)
        self.prev_action.copy_(torch.where(mask, a_g, self.prev_action))
        self.moves.masked_fill_(mask, 0)
        self.octile.masked_fill_(mask, 0.0)
        self.path.reset(mask, cell)

    def step(self, mask: torch.Tensor, action: torch.Tensor, next_cell: torch.Tensor, moved: torch.Tensor) -> None:
        """Record one step (chosen ``action``, new cell, length moved) for ``mask`` envs."""
        self.prev_action.copy_(torch.where(mask, action, self.prev_action))
        if self.visits is not None:
            count = count_visit(self.visits, mask, next_cell, self._base)
            self.visits_here.copy_(torch.where(mask, count.to(torch.int64), self.visits_here))
        self.path.push(mask, next_cell)
        inc = mask.to(torch.int64)
        self.moves += inc
        self.total_steps += inc
        self.octile += torch.where(mask, moved.to(torch.float64), 0.0)

    def end(self, mask: torch.Tensor, reached: torch.Tensor) -> torch.Tensor:
        """Close the episode of ``mask`` envs (``reached``: it ended at the goal).

        Applies the stop rule, records metrics and advances the episode index.
        Returns the bool [B] mask of envs that converged at this episode.
        """
        ok = mask & reached
        count = self.streak.end_episode(mask, self.path, reached)
        newly = mask & ~self.converged & (count >= self.repeat)
        self.converged_episode.copy_(torch.where(newly, self.episode, self.converged_episode))
        self.converged |= newly
        self.last_moves.copy_(torch.where(ok, self.moves, self.last_moves))
        self.last_octile.copy_(torch.where(ok, self.octile, self.last_octile))
        self.successes += ok.to(torch.int64)
        if self.history:
            e = self.max_episodes
            rows = torch.arange(mask.shape[0], device=mask.device)
            col = (self.episode - 1).clamp_max(e - 1)
            flat = rows * e + col
            steps, succ = self.steps_history, self.success_history
            put_(steps, (rows, col), torch.where(mask, self.moves.to(torch.int32), steps.view(-1)[flat]), flat)
            put_(succ, (rows, col), torch.where(mask, reached, succ.view(-1)[flat]), flat)
        out_of_budget = mask & (self.episode >= self.max_episodes)
        stop = newly if self.stop_on_converge else torch.zeros_like(newly)
        self.finished |= out_of_budget | stop
        self.episode += (mask & ~self.finished).to(torch.int64)
        return newly

    @property
    def episodes_run(self) -> torch.Tensor:
        """Episodes each env has completed."""
        return torch.where(self.finished, self.episode, self.episode - 1)


class TDLearner:
    """Online TD updates and the backtracking memory for a batch of tabular learners.

    Args:
        configs: one :class:`AlgoConfig` per env.
        memory_capacity: the longest chain to keep (the step cap); only allocated if
            some env uses backtracking.
        record: keep the chains here (the fused trainer). The TorchRL pipeline passes
            False: its ``Backtracking`` transform records them and hands them to
            :meth:`sweep`.

    Example:
        >>> learner = TDLearner([ALGOS["cql"]], memory_capacity=10)
        >>> q = torch.zeros(1, 2, 1); legal = torch.ones(1, 2, 1, dtype=torch.bool)
        >>> m = torch.tensor([True]); z = torch.tensor([0])
        >>> learner.observe(q, m, z, z, torch.tensor([-1.0]), torch.tensor([1]), torch.tensor([True]),
        ...                 torch.tensor([False]), legal[0, [1]], torch.tensor([0.1]))
        >>> q[0, 0, 0].item()
        -0.10000000149011612
    """

    def __init__(self, configs: Sequence[AlgoConfig], memory_capacity: int, device=None, record: bool = True,
                 n_cells: int | None = None):
        b = len(configs)
        self.alpha = _vec(configs, "alpha", torch.float32, device)
        self.gamma = _vec(configs, "gamma", torch.float32, device)
        self.rule = _per_env(configs, lambda c: UPDATE_RULES[c.update], torch.int64, device)
        self.backtrack = _vec(configs, "backtracking", torch.bool, device)
        self.any_sarsa = bool((self.rule == UPDATE_RULES["sarsa"]).any())
        self.any_expected = bool((self.rule == UPDATE_RULES["expected_sarsa"]).any())
        self.any_backtrack = bool(self.backtrack.any())
        self.record = record and self.any_backtrack
        self.memory = ChainMemory.empty(b, memory_capacity, device, n_cells) if self.record else None
        self.pending = torch.zeros(b, dtype=torch.bool, device=device)
        self.pending_state = torch.zeros(b, dtype=torch.int64, device=device)
        self.pending_action = torch.zeros(b, dtype=torch.int64, device=device)
        self.pending_reward = torch.zeros(b, dtype=torch.float32, device=device)
        self._rows = torch.arange(b, device=device)
        self._is_sarsa = self.rule == UPDATE_RULES["sarsa"]
        self._is_expected = self.rule == UPDATE_RULES["expected_sarsa"]
        self._base: dict = {}
        # may observe() read a mask on the host to skip work? (see EpisodeTracker.host_sync)
        self.host_sync = torch.device(device or "cpu").type == "cpu"

    def _row_base(self, q: torch.Tensor) -> torch.Tensor:
        """``arange(B) * S``: each env's first row in ``q.view(-1, A)``."""
        s = q.shape[1]
        t = self._base.get(s)
        if t is None:
            t = self._base[s] = self._rows * s
        return t

    def rows_at(self, q: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
        """``q[b, cell[b]]`` for every env, [B, A]."""
        if q.is_contiguous():
            return q.view(-1, q.shape[-1]).index_select(0, self._row_base(q) + cell)
        return q[self._rows, cell]

    def _sa(self, q: torch.Tensor, cell: torch.Tensor, action: torch.Tensor):
        """Flat indices of ``(b, cell[b], action[b])`` in ``q.view(-1)`` (None if q is not contiguous)."""
        if not q.is_contiguous():
            return None
        return (self._row_base(q) + cell) * q.shape[-1] + action

    def _get(self, q, flat, cell, action):
        return q.view(-1)[flat] if flat is not None else q[self._rows, cell, action]

    def _put(self, q, flat, cell, action, value) -> None:
        put_(q, (self._rows, cell, action), value, flat)

    def apply_pending(self, q: torch.Tensor, mask: torch.Tensor, cell: torch.Tensor, action: torch.Tensor) -> None:
        """SARSA's deferred update of (s, a) with the next action ``action`` now chosen at ``cell``."""
        if not self.any_sarsa:
            return
        m = mask & self.pending
        q_next = self._get(q, self._sa(q, cell, action), cell, action)
        target = sarsa_target(self.pending_reward, q_next, self.gamma, torch.zeros_like(m))
        ps, pa = self.pending_state, self.pending_action
        flat = self._sa(q, ps, pa)
        old = self._get(q, flat, ps, pa)
        self._put(q, flat, ps, pa, torch.where(m, td_update(old, target, self.alpha), old))
        self.pending &= ~m

    def observe(
        self,
        q: torch.Tensor,
        mask: torch.Tensor,
        cell: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        next_cell: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor,
        next_legal: torch.Tensor | None,
        eps: torch.Tensor,
        next_bits: torch.Tensor | None = None,
        q_sa: torch.Tensor | None = None,
    ) -> None:
        """Learn from one transition for the envs where ``mask`` is True (in place).

        Q-learning and Expected SARSA update now; SARSA defers its update until the next
        action is chosen (:meth:`apply_pending`), except at a termination (no bootstrap)
        and a truncation (where the episode's next action is never chosen, so it
        bootstraps with the Expected-SARSA value of the next state). Backtracking envs
        also append the transition to their chain.

        The fused trainer's fast path may give the next state's legal moves as uint8 bit
        sets ``next_bits`` [B] instead of ``next_legal`` bool [B, A], and ``q_sa``, the
        current ``Q(s, a)`` when it already has it (same numbers either way).
        """
        next_q = self.rows_at(q, next_cell)
        if next_bits is not None:
            bt = bit_tables(q.shape[-1], q.device)
            best = (next_q + bt.neg(next_bits)).amax(-1)  # masked_max, exactly (see core.bits)
            t_q = reward + torch.where(terminated, torch.zeros_like(best), self.gamma * best)
            next_legal = bt.members[next_bits.to(torch.int64)] if self.any_sarsa or self.any_expected else None
        else:
            t_q = q_learning_target(reward, next_q, next_legal, self.gamma, terminated)
        target = t_q
        # Expected SARSA's value: every step for Expected SARSA, only at truncations for SARSA
        # (with host_sync, i.e. on the CPU where asking is cheap, skipped on steps without one)
        need_e = self.any_expected or (
            self.any_sarsa and (not self.host_sync or bool((truncated & self._is_sarsa & mask).any()))
        )
        t_e = None
        if need_e:
            t_e = expected_sarsa_target(reward, next_q, next_legal, eps, self.gamma, terminated)
            if self.any_expected:
                target = torch.where(self._is_expected, t_e, t_q)
        if self.any_sarsa:
            is_sarsa = self._is_sarsa
            target = torch.where(is_sarsa & terminated, reward, target)
            if t_e is not None:
                target = torch.where(is_sarsa & ~terminated & truncated, t_e, target)
            defer = mask & is_sarsa & ~terminated & ~truncated
            self.pending |= defer
            self.pending_state.copy_(torch.where(defer, cell, self.pending_state))
            self.pending_action.copy_(torch.where(defer, action, self.pending_action))
            self.pending_reward.copy_(torch.where(defer, reward, self.pending_reward))
            now = mask & ~defer
        else:
            now = mask
        flat = self._sa(q, cell, action)
        old = q_sa if q_sa is not None else self._get(q, flat, cell, action)
        self._put(q, flat, cell, action, torch.where(now, td_update(old, target, self.alpha), old))
        if self.record:
            self.memory.append(mask & self.backtrack, cell, action, reward)

    def sweep(
        self, q: torch.Tensor, rows: torch.Tensor, legal_table: torch.Tensor, map_index: torch.Tensor,
        memory: ChainMemory | None = None,
    ) -> None:
        """Reverse-sweep the chains of envs ``rows`` (int64 [N]) and clear them.

        ``memory`` defaults to the learner's own chains.
        """
        memory = self.memory if memory is None else memory
        if rows.numel() == 0:
            return
        reverse_sweep(q, memory, rows, legal_table, map_index, self.alpha, self.gamma)
        clear = torch.zeros_like(self.pending)
        clear[rows] = True
        memory.clear(clear)

    def forget(self, mask: torch.Tensor) -> None:
        """Drop chains and pending updates of envs whose episode ended without a sweep."""
        self.pending &= ~mask
        if self.record:
            self.memory.clear(mask)


@dataclass
class GreedyPaths:
    """Greedy rollouts from each env's start (all [B] unless noted).

    Attributes:
        cells: int64 [B, T+1] visited cells, padded with the last cell.
        reached: whether the goal was reached.
        moves: moves taken until the goal (or the rollout cap).
        octile: Euclidean length of those moves.

    Example:
        >>> g = GreedyPaths(torch.tensor([[0, 1, 2, 2]]), torch.tensor([True]), torch.tensor([2]),
        ...                 torch.tensor([2.0], dtype=torch.float64))
        >>> g.path(0, width=3)
        [(0, 0), (1, 0), (2, 0)]
    """

    cells: torch.Tensor
    reached: torch.Tensor
    moves: torch.Tensor
    octile: torch.Tensor

    def path(self, index: int, width: int) -> list[tuple[int, int]]:
        """Env ``index``'s path as (x, y) cells, start to end."""
        n = int(self.moves[index])
        return [(int(c) % width, int(c) // width) for c in self.cells[index, : n + 1]]


def greedy_paths(q: torch.Tensor, problem, start_cell: torch.Tensor | None = None, max_steps: int | None = None) -> GreedyPaths:
    """Follow the greedy (legal, lowest-index tie-break) policy of each env's Q-table.

    A deterministic policy on a finite grid that has not reached the goal after S steps
    loops forever, so the rollout is capped at ``min(max_steps, S)`` moves.

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
        >>> q = torch.zeros(1, 3, 8); q[0, :, 0] = 1.0      # always east
        >>> g = greedy_paths(q, p)
        >>> g.reached.tolist(), g.moves.tolist(), g.path(0, 3)
        ([True], [2], [(0, 0), (1, 0), (2, 0)])
    """
    from iql_torch.core.explore import masked_argmax
    from iql_torch.core.grid import step_cells

    tables = problem.tables
    cell = (problem.start_cell if start_cell is None else start_cell).clone()
    if bool((cell < 0).any()):
        raise ValueError("greedy_paths needs fixed starts: pass start_cell for random-start problems")
    cap = tables.n_cells if max_steps is None else min(max_steps, tables.n_cells)
    rows = torch.arange(q.shape[0], device=q.device)
    reached = cell == problem.goal_cell
    moves = torch.zeros_like(cell)
    octile = torch.zeros(cell.shape, dtype=torch.float64, device=cell.device)
    cells = torch.empty(cell.shape[0], cap + 1, dtype=cell.dtype, device=cell.device)  # filled column by column
    cells[:, 0] = cell
    n = 1
    for _ in range(cap):
        if bool(reached.all()):
            break
        legal = tables.legal[problem.map_index, cell]
        a = masked_argmax(q[rows, cell], legal)
        nxt, _, moved = step_cells(tables, problem.map_index, cell, a)
        go = ~reached
        cell = torch.where(go, nxt, cell)
        moves += go.to(moves.dtype)
        octile += torch.where(go, moved.to(torch.float64), 0.0)
        reached |= cell == problem.goal_cell
        cells[:, n] = cell
        n += 1
    return GreedyPaths(cells if n == cap + 1 else cells[:, :n].clone(), reached, moves, octile)

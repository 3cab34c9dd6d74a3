"""The explorer: per-env epsilon schedules, the paper's stages and heuristic action choice.

Example:
    >>> from iql_torch.learn import ALGOS
    >>> Explorer([ALGOS["cql"], ALGOS["iql"]], n_actions=8).staged.tolist()
    [False, True]
"""

from __future__ import annotations

from typing import Sequence

import torch

from iql_torch.core.bits import bit_tables, choose_bits, pack, unpack
from iql_torch.core.explore import (
    REPEAT_LIMIT,
    GoalHeadings,
    HeuristicContext,
    HeuristicRules,
    HeuristicTable,
    epsilon_at,
    select_actions,
)
from iql_torch.core.grid import _lanes
from iql_torch.core.rng import Lane, uniform
from .algos import AlgoConfig
from .vectors import per_env, per_env_field

__all__ = ["Explorer"]


class Explorer:
    """Per-env action selection: schedules, stages and the heuristic (Alg. 1).

    Args:
        configs: one :class:`AlgoConfig` per env.
        n_actions: 4 or 8.
        rules: the heuristic rule set (default: :meth:`HeuristicRules.default`).
        device: where its per-env tensors live.

    An Explorer holds tensors and its rule set only, so it pickles (with the default or
    any picklable rules), e.g. into the worker processes of a TorchRL collector.

    Example:
        >>> from iql_torch.learn import ALGOS
        >>> ex = Explorer([ALGOS["iql"]], 8)
        >>> ex.epsilon(torch.tensor([4]), torch.tensor([False])).tolist(), ex.stage(torch.tensor([1]), torch.tensor([False])).tolist()
        ([0.25], [1])
    """

    def __init__(self, configs: Sequence[AlgoConfig], n_actions: int, rules: HeuristicRules | None = None, device=None):
        self.n_actions = n_actions
        self.rules = rules if rules is not None else HeuristicRules.default()
        self.schedule = per_env(configs, lambda c: c.schedule.as_row(), torch.float32, device)
        self.staged = per_env_field(configs, "staged", torch.bool, device)
        self.heuristic = per_env_field(configs, "heuristic", torch.bool, device)
        self.heuristic_episodes = per_env_field(configs, "heuristic_episodes", torch.int64, device)
        self.eps_final = per_env_field(configs, "eps_final", torch.float32, device)
        self.any_heuristic = bool(self.heuristic.any())
        self._lanes = _lanes(device, Lane.EXPLORE, Lane.CHOICE)

    def stage(self, episode: torch.Tensor, converged: torch.Tensor) -> torch.Tensor:
        """Each env's stage (1, 2 or 3); envs without staging are always in stage 2.

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> ex = Explorer([ALGOS["iql"], ALGOS["iql"], ALGOS["cql"]], 8)
            >>> ex.stage(torch.tensor([1, 2, 1]), torch.tensor([False, True, False])).tolist()
            [1, 3, 2]
        """
        s = torch.where(self.staged & (episode <= self.heuristic_episodes), 1, 2)
        return torch.where(self.staged & converged, 3, s)

    def epsilon(self, episode: torch.Tensor, converged: torch.Tensor) -> torch.Tensor:
        """Each env's epsilon in its current episode and stage.

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> ex = Explorer([ALGOS["iql"], ALGOS["iql"], ALGOS["cql"]], 8)
            >>> ex.epsilon(torch.tensor([1, 5, 2]), torch.tensor([False, True, False])).tolist()
            [1.0, 0.0010000000474974513, 0.9950000047683716]
        """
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

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> ex = Explorer([ALGOS["cql"]], 8)
            >>> q = torch.zeros(1, 8); q[0, 3] = 1.0
            >>> one, legal = torch.tensor([1]), torch.ones(1, 8, dtype=torch.bool)
            >>> ex.select(q, legal, one, one, 4, one, one, torch.tensor([0.0]), one, one).tolist()  # greedy
            [3]
        """
        return self.select_drawn(q_values, legal, cell, goal_cell, width, prev_action, visits, eps,
                                 self.draws(seed, counter))

    def draws(self, seed: torch.Tensor, counter: torch.Tensor) -> torch.Tensor:
        """The uniform numbers :meth:`select` draws (lanes EXPLORE and CHOICE): float32 ``[..., 2]``.

        ``seed`` and ``counter`` broadcast, so ``draws(seed[:, None], counter[:, None] + arange(T))``
        gives T steps' draws at once.

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> ex = Explorer([ALGOS["cql"]], 8)
            >>> seed, counter = torch.tensor([5]), torch.tensor([2])
            >>> torch.equal(ex.draws(seed[:, None], counter[:, None] + torch.arange(3))[:, 1], ex.draws(seed, counter + 1))
            True
        """
        return uniform(seed.unsqueeze(-1), counter.unsqueeze(-1), self._lanes)

    def select_drawn(self, q_values, legal, cell, goal_cell, width: int, prev_action, visits, eps,
                     u: torch.Tensor) -> torch.Tensor:
        """:meth:`select` with its draws ``u`` (float32 [B, 2], :meth:`draws`) given.

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> ex = Explorer([ALGOS["cql"]], 8)
            >>> q, one, legal = torch.zeros(1, 8), torch.tensor([1]), torch.ones(1, 8, dtype=torch.bool)
            >>> ex.select_drawn(q, legal, one, one, 4, one, one, torch.tensor([1.0]), torch.tensor([[0.5, 0.99]])).tolist()
            [7]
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
        action, _ = select_actions(q_values, legal, eps, u[:, 0], u[:, 1], heur, use)
        return action

    # -- the same choice on bit sets (the fused trainer's fast path) -------------------
    def heuristic_table(self, height: int, width: int, goal_cell: torch.Tensor,
                        headings: GoalHeadings | None = None) -> HeuristicTable | None:
        """The rule set tabulated for this grid and these goals (None if it cannot be).

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> goal = torch.tensor([15])
            >>> type(Explorer([ALGOS["iql"]], 8).heuristic_table(4, 4, goal)).__name__
            'HeuristicTable'
            >>> Explorer([ALGOS["cql"]], 8).heuristic_table(4, 4, goal) is None   # no heuristic
            True
        """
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

        Example:
            >>> from iql_torch.core.bits import pack
            >>> from iql_torch.learn import ALGOS
            >>> ex = Explorer([ALGOS["iql"]] * 4, 8)
            >>> q, legal = torch.rand(4, 8), torch.rand(4, 8) < 0.5
            >>> cell, goal = torch.tensor([0, 3, 6, 9]), torch.full((4,), 15)
            >>> args = (cell, goal, 4, torch.zeros(4, dtype=torch.int64), torch.ones(4, dtype=torch.int64),
            ...         torch.ones(4), torch.arange(4), torch.zeros(4, dtype=torch.int64))
            >>> table = ex.heuristic_table(4, 4, goal)
            >>> torch.equal(ex.select_bits(q, pack(legal), *args, table=table), ex.select(q, legal, *args))
            True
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

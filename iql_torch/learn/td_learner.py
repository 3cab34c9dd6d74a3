"""The TD learner: online TD updates (Q-learning, SARSA, Expected SARSA), Watkins
Q(lambda) traces (:mod:`iql_torch.core.traces`), the backtracking memory with its
reverse sweep, and model-based planning (Dyna-Q, prioritized sweeping:
:mod:`iql_torch.core.planning`), per env.

Example:
    >>> from iql_torch.learn import ALGOS
    >>> TDLearner([ALGOS["cql"], ALGOS["iql"]], memory_capacity=10).backtrack.tolist()
    [False, True]
"""

from __future__ import annotations

from typing import Sequence

import torch

from iql_torch.core.backtrack import ChainMemory, reverse_sweep
from iql_torch.core.bits import bit_tables
from iql_torch.core.inplace import put_
from iql_torch.core.choices import PLANNERS, UPDATE_RULES
from iql_torch.core.planning import PlanModel, plan_step, push, random_pairs, record
from iql_torch.core.td import (
    expected_sarsa_target, masked_max, q_learning_target, sarsa_target, td_update,
)
from iql_torch.core.traces import Trace, trace_step, trace_weights, trace_window
from .algos import AlgoConfig
from .vectors import distinct_configs, per_env, per_env_field
from .shaping import has_shaping, potential_table, shaped_reward

__all__ = ["TDLearner", "trace_tables"]


def trace_tables(configs: Sequence[AlgoConfig], cap: int | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each env's Watkins trace window (int64 [B], 0 without traces), its offset into the weight
    tables (int64 [B]) and the tables, flat (float32, one row of the widest window per distinct
    config): what the torch learner and the native trainer share.

    Example:
        >>> from iql_torch.learn import ALGOS
        >>> w, off, tab = trace_tables([ALGOS["cql"], ALGOS["cql"].replace(gamma=0.5, trace_lambda=0.5)], 4)
        >>> w.tolist(), off.tolist(), tab.tolist()
        ([0, 4], [0, 4], [1.0, 0.0, 0.0, 0.0, 1.0, 0.25, 0.0625, 0.015625])
    """
    uniq, idx = distinct_configs(configs)
    decay = [c.gamma * c.trace_lambda for c in uniq]
    wins = [trace_window(d, cap) if c.trace_lambda > 0.0 else 0 for d, c in zip(decay, uniq)]
    width = max(max(wins), 1)
    weights = torch.cat([trace_weights(d, width) for d in decay])
    return torch.tensor(wins, dtype=torch.int64)[idx], idx * width, weights


class TDLearner:
    """Online TD updates and the backtracking memory for a batch of tabular learners.

    Args:
        configs: one :class:`AlgoConfig` per env.
        memory_capacity: the longest chain to keep (the step cap); only allocated if
            some env uses backtracking.
        record: keep the chains here (the fused trainer). The TorchRL pipeline passes
            False: its ``Backtracking`` module cuts them from the collected data and the
            ``TabularLearner`` hands them to :meth:`sweep`.
        n_cells: the number of cells (the chains' and the traces' bound; the traces need it).
        n_actions: with ``n_cells``, the table's shape, to allocate the planning model
            (``planner``, a :class:`~iql_torch.core.planning.PlanModel`) up front when some
            env plans (else on the first :meth:`observe`).
        trace_cap: the longest trace window (default ``memory_capacity``: the step cap);
            only used if some env has ``trace_lambda > 0``. The traces (``trace``, a
            :class:`~iql_torch.core.traces.Trace`; None without them) are checkpointed
            with the learner.
        problem: the GridProblem, needed when a config shapes its reward (``shaping``):
            the potential is built from its maps and goals (:func:`~iql_torch.learn.shaping.potential_table`).

    Example:
        >>> from iql_torch.learn import ALGOS
        >>> learner = TDLearner([ALGOS["cql"]], memory_capacity=10)
        >>> q = torch.zeros(1, 2, 1); legal = torch.ones(1, 2, 1, dtype=torch.bool)
        >>> m = torch.tensor([True]); z = torch.tensor([0])
        >>> learner.observe(q, m, z, z, torch.tensor([-1.0]), torch.tensor([1]), torch.tensor([True]),
        ...                 torch.tensor([False]), legal[0, [1]], torch.tensor([0.1]))
        >>> q[0, 0, 0].item()
        -0.10000000149011612
    """

    def __init__(self, configs: Sequence[AlgoConfig], memory_capacity: int, device=None, record: bool = True,
                 n_cells: int | None = None, trace_cap: int | None = None, problem=None,
                 n_actions: int | None = None):
        b = len(configs)
        self.alpha = per_env_field(configs, "alpha", torch.float32, device)
        self.gamma = per_env_field(configs, "gamma", torch.float32, device)
        self.rule = per_env(configs, lambda c: UPDATE_RULES[c.update], torch.int64, device)
        self.backtrack = per_env_field(configs, "backtracking", torch.bool, device)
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
        # planning (the model is learner state: a public field, so checkpoints carry it)
        self.max_planning = max(c.planning_steps for c in configs) if b else 0
        self.planner: PlanModel | None = None
        if self.max_planning:
            self._plan_n = per_env_field(configs, "planning_steps", torch.int64, device)
            kind = per_env(configs, lambda c: PLANNERS[c.planning], torch.int64, device)
            self._plans = self._plan_n > 0
            self._prio = self._plans & (kind == PLANNERS["prioritized"])
            self._random = self._plans & (kind == PLANNERS["random"])
            self._any_prio, self._any_random = bool(self._prio.any()), bool(self._random.any())
            self._theta = per_env_field(configs, "planning_threshold", torch.float32, device)
            self._device = device
            if n_cells is not None and n_actions is not None:
                self.planner = PlanModel.empty(b, n_cells, n_actions, device)
        # may observe() read a mask on the host to skip work? (see EpisodeTracker.host_sync)
        self.host_sync = torch.device(device or "cpu").type == "cpu"
        self.any_trace = any(c.trace_lambda > 0.0 for c in distinct_configs(configs)[0])
        self.trace: Trace | None = None
        if self.any_trace:
            self._init_traces(configs, memory_capacity if trace_cap is None else trace_cap, n_cells, device)
        # the shaping potential, flat [B * S] (None: no shaping); rebuilt from the problem, not checkpointed
        self._phi = self._shaped = None
        if has_shaping(configs):
            if problem is None:
                raise ValueError("reward shaping (AlgoConfig.shaping) needs the problem (its maps and goals): "
                                 "pass problem=")
            self._phi = potential_table(problem, configs, device).reshape(-1)
            self._n_cells = problem.n_cells
            self._shaped = per_env(configs, lambda c: c.shaping is not None, torch.bool, device)

    def _init_traces(self, configs, cap: int, n_cells: int | None, device) -> None:
        """The traces' ring buffers and each env's window and weight table (constant)."""
        if n_cells is None:
            raise ValueError("TDLearner: Watkins traces (trace_lambda > 0) need n_cells")
        window, offset, weights = trace_tables(configs, cap)
        self._trace_w, self._trace_off = weights.to(device), offset.to(device)
        self._trace_len = window.clamp_min(1).to(device)
        self._is_trace = per_env(configs, lambda c: c.trace_lambda > 0.0, torch.bool, device)
        self.trace = Trace.empty(len(configs), int(self._trace_len.max()), n_cells, device)

    def _greedy(self, q, cell, old, q_here, legal_here, bits_here) -> torch.Tensor:
        """Whether each env's action was greedy at ``cell``: ``Q(s, a) >= max_legal Q(s, .)``."""
        row = q_here if q_here is not None else self.rows_at(q, cell)
        if bits_here is not None:
            best = (row + bit_tables(q.shape[-1], q.device).neg(bits_here)).amax(-1)
        elif legal_here is not None:
            best = masked_max(row, legal_here)
        else:
            raise ValueError("TDLearner.observe: Watkins traces need the legal moves at the current state "
                             "(legal_here or bits_here) to tell greedy actions from exploratory ones")
        return old >= best

    def shape(self, reward: torch.Tensor, cell: torch.Tensor, next_cell: torch.Tensor, terminated: torch.Tensor,
              env: torch.Tensor | None = None) -> torch.Tensor:
        """The reward the learner learns from: ``(r + gamma Phi(s')) - Phi(s)`` for the envs whose
        config shapes (``Phi(s') = 0`` at a termination), ``reward`` itself for the others.

        ``env``: the env index of each entry (default: one entry per env, in order).

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> from iql_torch.world import GridProblem
            >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
            >>> ln = TDLearner([ALGOS["cql"].replace(shaping="octile", gamma=0.5)], 1, problem=p)  # Phi -1.5, -1, 0
            >>> # a step away from the goal, 1 -> 0: -1 + 0.5 * -1.5 - -1
            >>> ln.shape(torch.tensor([-1.0]), torch.tensor([1]), torch.tensor([0]), torch.tensor([False])).tolist()
            [-0.75]
        """
        if self._phi is None:
            return reward
        env = self._rows if env is None else env
        base = env * self._n_cells
        here, nxt = self._phi[base + cell], self._phi[base + next_cell]
        return torch.where(self._shaped[env], shaped_reward(reward, here, nxt, self.gamma[env], terminated), reward)

    def _row_base(self, q: torch.Tensor) -> torch.Tensor:
        """``arange(B) * S``: each env's first row in ``q.view(-1, A)``."""
        s = q.shape[1]
        t = self._base.get(s)
        if t is None:
            t = self._base[s] = self._rows * s
        return t

    def rows_at(self, q: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
        """``q[b, cell[b]]`` for every env, [B, A].

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> q = torch.arange(12.0).view(2, 3, 2)
            >>> TDLearner([ALGOS["cql"]] * 2, memory_capacity=1).rows_at(q, torch.tensor([2, 0])).tolist()
            [[4.0, 5.0], [6.0, 7.0]]
        """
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
        """SARSA's deferred update of (s, a) with the next action ``action`` now chosen at ``cell``.

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> ln = TDLearner([ALGOS["sarsa"]], memory_capacity=1)
            >>> q = torch.zeros(1, 2, 2); q[0, 1, 0] = -2.0
            >>> m, no = torch.tensor([True]), torch.tensor([False])
            >>> ln.observe(q, m, torch.tensor([0]), torch.tensor([1]), torch.tensor([-1.0]), torch.tensor([1]),
            ...            no, no, torch.ones(1, 2, dtype=torch.bool), torch.tensor([0.0]))
            >>> q[0, 0, 1].item(), ln.pending.tolist()       # deferred until the next action
            (0.0, [True])
            >>> ln.apply_pending(q, m, torch.tensor([1]), torch.tensor([0]))   # 0.1 * (-1 + 0.99 * -2)
            >>> round(q[0, 0, 1].item(), 6), ln.pending.tolist()
            (-0.298, [False])
        """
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
        legal_here: torch.Tensor | None = None,
        bits_here: torch.Tensor | None = None,
        q_here: torch.Tensor | None = None,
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

        Watkins traces (envs with ``trace_lambda > 0``) also need the legal moves at the
        current state, ``legal_here`` bool [B, A] or ``bits_here`` uint8 [B], and read
        ``Q(s, .)`` (``q_here`` [B, A] if given) before the update to tell a greedy action
        from an exploratory one (:func:`~iql_torch.core.traces.trace_step`); the trace of
        an env is cleared when its episode ends here.
        current ``Q(s, a)`` when it already has it (same numbers either way). With shaping
        (``AlgoConfig.shaping``) every update, the deferred one and the chain learn from the
        shaped reward (:meth:`shape`).
        """
        if self._phi is not None:
            reward = self.shape(reward, cell, next_cell, terminated)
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
        greedy = self._greedy(q, cell, old, q_here, legal_here, bits_here) if self.any_trace else None
        self._put(q, flat, cell, action, torch.where(now, td_update(old, target, self.alpha), old))
        if self.any_trace:
            trace_step(q, self.trace, mask & self._is_trace, cell, action, greedy, self.alpha * (target - old),
                       self._trace_len, self._trace_w, self._trace_off, terminated | truncated)
        if self.record:
            self.memory.append(mask & self.backtrack, cell, action, reward)
        if self.max_planning:
            self._learn_model(q, mask, cell * q.shape[-1] + action, next_cell, reward, terminated, (t_q - old).abs())

    def _learn_model(self, q, mask, k, next_cell, reward, terminated, p) -> None:
        """Record the transition in the planning envs' model; prioritized sweeping queues
        (s, a) with its Q-learning TD error ``p`` (the real update's error for Q-learning)."""
        if self.planner is None:
            self.planner = PlanModel.empty(q.shape[0], q.shape[1], q.shape[2], self._device)
        m = mask & self._plans
        record(self.planner, m, k, next_cell, reward, terminated)
        if self._any_prio:
            push(self.planner, m & self._prio, k, p, self._theta)

    def plan(self, q: torch.Tensor, mask: torch.Tensor, counter: torch.Tensor, seed: torch.Tensor,
             legal: torch.Tensor, map_index: torch.Tensor, width: int) -> None:
        """The planning updates after a real step (:meth:`observe`) of the ``mask`` envs, in place.

        Env b does ``planning_steps`` updates ``j = 0, 1, ...``: Dyna-Q's with the pair
        drawn at key ``counter[b] * planning_steps + j`` (``counter``: the step counter
        after the step), prioritized sweeping's from its queue. Always the Q-learning
        backup, for SARSA and Expected SARSA too. ``legal``: bool [M, S, A], ``map_index``
        int64 [B], ``width`` the grid's. Nothing to do (returns at once) without planning.

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> ln = TDLearner([ALGOS["cql"].replace(planning_steps=1, alpha=1.0)], 1, n_cells=2, n_actions=1)
            >>> q = torch.zeros(1, 2, 1); legal = torch.ones(1, 2, 1, dtype=torch.bool); on = torch.tensor([True])
            >>> z = torch.tensor([0])
            >>> ln.observe(q, on, z, z, torch.tensor([-1.0]), torch.tensor([1]), torch.tensor([False]),
            ...            torch.tensor([False]), legal[0, [1]], torch.tensor([0.0]))
            >>> q[0, 1, 0] = -5.0   # as if learnt elsewhere: (0, 0) is queued with |delta| = 1
            >>> ln.plan(q, on, torch.tensor([1]), torch.tensor([0]), legal, z, 2)
            >>> round(q[0, 0, 0].item(), 4)   # -1 + 0.99 * -5
            -5.95
        """
        if not self.max_planning or self.planner is None:
            return
        m = self.planner
        for j in range(self.max_planning):
            on = mask & (j < self._plan_n)
            if self._any_random:
                k = random_pairs(m, seed, counter * self._plan_n + j)
                plan_step(q, m, on & self._random, legal, map_index, width, self.alpha, self.gamma, self._theta, k=k)
            if self._any_prio:
                plan_step(q, m, on & self._prio, legal, map_index, width, self.alpha, self.gamma, self._theta)

    def sweep(
        self, q: torch.Tensor, rows: torch.Tensor, legal_table: torch.Tensor, map_index: torch.Tensor,
        memory: ChainMemory | None = None,
    ) -> None:
        """Reverse-sweep the chains of envs ``rows`` (int64 [N]) and clear them.

        ``memory`` defaults to the learner's own chains.

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> ln = TDLearner([ALGOS["iql"]], memory_capacity=4)
            >>> q = torch.zeros(1, 3, 1); legal = torch.ones(1, 3, 1, dtype=torch.bool)
            >>> for s in (0, 1):   # 0 -> 1 -> 2 (the goal), reward -1 a step
            ...     ln.observe(q, torch.tensor([True]), torch.tensor([s]), torch.tensor([0]), torch.tensor([-1.0]),
            ...                torch.tensor([s + 1]), torch.tensor([s == 1]), torch.tensor([False]),
            ...                legal[0, [s + 1]], torch.tensor([0.0]))
            >>> ln.memory.length.tolist()
            [2]
            >>> ln.sweep(q, torch.tensor([0]), legal, torch.tensor([0]))   # last transition first
            >>> [round(v, 5) for v in q[0, :, 0].tolist()], ln.memory.length.tolist()
            ([-0.20881, -0.19, 0.0], [0])
        """
        memory = self.memory if memory is None else memory
        if rows.numel() == 0:
            return
        reverse_sweep(q, memory, rows, legal_table, map_index, self.alpha, self.gamma)
        clear = torch.zeros_like(self.pending)
        clear[rows] = True
        memory.clear(clear)

    def forget(self, mask: torch.Tensor) -> None:
        """Drop chains, traces and pending updates of envs whose episode ended without a sweep.

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> ln = TDLearner([ALGOS["iql"]], memory_capacity=4)
            >>> q = torch.zeros(1, 2, 1); z, m = torch.tensor([0]), torch.tensor([True])
            >>> ln.observe(q, m, z, z, torch.tensor([-1.0]), torch.tensor([1]), torch.tensor([False]),
            ...            torch.tensor([True]), torch.ones(1, 1, dtype=torch.bool), torch.tensor([0.0]))
            >>> ln.memory.length.tolist(), (ln.forget(m), ln.memory.length.tolist())[1]
            ([1], [0])
        """
        self.pending &= ~mask
        if self.trace is not None:
            self.trace.clear(mask)
        if self.record:
            self.memory.clear(mask)

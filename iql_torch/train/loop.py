"""The torch loop: a batch of tabular learners in lockstep, the core functions called directly on tensors.

:class:`TorchLoop` runs a whole batch of tabular learners (any mix of CQL, SARSA,
IQL and ablations, seeds, maps, starts and goals) in lockstep with no TensorDict work
per step. It calls exactly the functions the TorchRL shell calls
(:func:`~iql_torch.core.grid.transition`, :class:`~iql_torch.learn.Explorer`,
:class:`~iql_torch.learn.TDLearner`, :class:`~iql_torch.learn.EpisodeTracker`), so for
the same seeds both drivers give identical Q-tables and metrics. Its state is one
:class:`~iql_torch.train.LoopState`; each env's :class:`~iql_torch.train.Phase` says
whether it acts, waits for its booking or its sweep, or has finished.

Envs that reach the goal with backtracking wait, masked, until enough of them are
waiting, and are then swept together; waiting does not change an env's own numbers
because its random stream is keyed by its own step counter.

Example:
    >>> import torch
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(4, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 3), batch_size=2)
    >>> res = TorchLoop(p, ["cql", "iql"], TrainSettings(max_episodes=300), seed=0).run()
    >>> res.greedy.reached.tolist()
    [True, True]
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import torch

from iql_torch.core.backtrack import sweep_position
from iql_torch.core.explore import HeuristicRules
from iql_torch.core.grid import transition, truncated
from iql_torch.core.tracking import run_progress
from iql_torch.learn import AlgoConfig, EpisodeTracker, Explorer, TDLearner, resolve_algos
from iql_torch.world import GridProblem

from .capture import CAPTURE_MODES, SyncFreeBlocks
from .results import TrainResult, make_result
from .settings import CHECK_EVERY, SYNC_EVERY, Deadline, TrainSettings
from .sizing import per_env_seeds
from .state import LoopState, Phase, StepTables

__all__ = ["TorchLoop"]

# the phases as plain ints: torch.compile traces these, not enum members
ACTING, FINISHED, SWEEPING, SWEPT = int(Phase.ACTING), int(Phase.FINISHED), int(Phase.SWEEPING), int(Phase.SWEPT)
ENDED, ENDED_AT_GOAL = int(Phase.ENDED), int(Phase.ENDED_AT_GOAL)


class TorchLoop(SyncFreeBlocks):
    """Train a batch of tabular learners in lockstep on plain tensors (the torch loop).

    Args:
        problem, algos, settings, seed, rules: as in :func:`~iql_torch.train.train_tabular`.
        sync_every: ``0``: after every step the loop asks the host whether an episode ended
            and books it at once (cheap on the CPU); ``k >= 1``: the sync-free mode
            (docs/design.md): ended episodes are booked together every ``k`` steps and an env
            at the goal sweeps its chain one position per step. Every setting gives the same
            final results. Default: 0 on the CPU, :data:`~iql_torch.train.SYNC_EVERY` elsewhere.
        capture: how the sync-free mode runs its blocks of ``sync_every`` steps (and the
            booking that ends each): ``None`` (eager), ``"cuda-graph"`` or ``"compile"``
            (see :class:`~iql_torch.train.capture.CapturedBlock`; one compile per batch
            shape, minutes on a CPU). Needs ``sync_every >= 1``; same numbers as eager.
        compile_backend: the ``torch.compile`` backend for ``capture="compile"``
            (default ``"inductor"``; ``"eager"`` only checks that a block traces whole).

    It is one of the two :class:`~iql_torch.train.TrainLoop` implementations behind
    :func:`~iql_torch.train.train_tabular` (the other: the native loop). Its state
    (Q-table, chains, tracker: up to GBs at large B) is allocated by :meth:`start`, on
    first use.

    Example:
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
        >>> t = TorchLoop(p, "iql", TrainSettings(max_episodes=200), seed=1)
        >>> r = t.run()
        >>> bool(r.metrics["converged"][0]), r.greedy.moves.tolist()
        (True, [2])
    """

    def __init__(
        self,
        problem: GridProblem,
        algos: "str | AlgoConfig | Sequence[str | AlgoConfig]" = "iql",
        settings: TrainSettings | None = None,
        seed=0,
        rules: HeuristicRules | None = None,
        sync_every: int | None = None,
        capture: str | None = None,
        compile_backend: str = "inductor",
    ):
        problem.check_fixed_goals("the torch loop")
        if sync_every is None:
            sync_every = 0 if problem.device.type == "cpu" else SYNC_EVERY
        if isinstance(sync_every, bool) or int(sync_every) != sync_every or sync_every < 0:
            raise ValueError(f"sync_every must be an int >= 0, got {sync_every!r}")
        if capture is not None and capture not in CAPTURE_MODES:
            raise ValueError(f"capture must be None, 'cuda-graph' or 'compile', got {capture!r}")
        if capture is not None and sync_every == 0:
            raise ValueError(f"capture={capture!r} needs the sync-free mode: pass sync_every >= 1")
        if capture == "cuda-graph" and problem.device.type != "cuda":
            raise ValueError(f"capture='cuda-graph' needs a CUDA problem, this one is on {problem.device}")
        self.problem = problem
        self.settings = settings or TrainSettings()
        self.rules = rules
        self.sync_every = int(sync_every)
        self.capture, self.compile_backend = capture, compile_backend
        self.configs = resolve_algos(algos, problem.batch)
        self.seed = per_env_seeds(seed, problem.batch, problem.device)
        self.explorer = Explorer(self.configs, problem.n_actions, rules, problem.device)
        # sync-free mode: backtracking envs sweep in the lockstep, one chain position per step
        self.inline_sweeps = self.sync_every > 0 and any(c.backtracking for c in self.configs)
        self.state: LoopState | None = None  # allocated by start()
        self._tables: StepTables | None = None  # the step's lookup tables, built with the state
        self._pins: list | None = None  # the state's storage, fixed when a block is first captured
        self._captured = None  # the CapturedBlock, built on first use
        self.time_cut = False  # the settings' time_limit stopped the run

    # -- the state ------------------------------------------------------------------
    def start(self) -> LoopState:
        """The torch loop's state: allocated on the first call (every env starts its first
        episode), then the same object.

        Example:
            >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
            >>> t = TorchLoop(p, "iql")
            >>> t.state is None, t.start() is t.start() is t.state, t.state.phase.tolist()
            (True, True, [0])
        """
        if self.state is not None:
            return self.state
        p = self.problem
        self._tables = StepTables.build(p, self.explorer)
        s = self.state = LoopState.new(p, self.configs, self.settings, count_visits=self.explorer.any_heuristic,
                                       headings=self._tables.headings)
        # may the tracker and learner read a mask on the host? Never in a captured block or on
        # an accelerator in the sync-free mode; on the CPU it is cheap, and a reset then
        # touches only the rows that start (sync-free or not: the loop itself never asks)
        host_sync = self.sync_every == 0 or (p.device.type == "cpu" and self.capture is None)
        s.tracker.host_sync = s.learner.host_sync = host_sync
        self._reset(torch.ones(p.batch, dtype=torch.bool, device=p.device))
        return s

    @property
    def q(self) -> torch.Tensor:
        """The Q-tables [B, S, A]."""
        return self.start().q

    @property
    def episodes_run(self) -> torch.Tensor:
        """int64 [B] episodes each env has completed."""
        return self.start().tracker.episodes_run

    @property
    def tracker(self) -> EpisodeTracker:
        """The state's :class:`~iql_torch.learn.EpisodeTracker` (episode indices, metrics, stop rule)."""
        return self.start().tracker

    @property
    def learner(self) -> TDLearner:
        """The state's :class:`~iql_torch.learn.TDLearner` (pending updates, chains)."""
        return self.start().learner

    @property
    def steps_done(self) -> int:
        """Lockstep steps taken so far."""
        return 0 if self.state is None else self.state.steps_done

    @property
    def wall_time(self) -> float:
        """Seconds of training so far."""
        return 0.0 if self.state is None else self.state.wall_time

    # -- one implementation of the episode boundary -------------------------------
    def _reset(self, mask: torch.Tensor) -> None:
        s, p = self.state, self.problem
        s.cell = torch.where(mask, p.reset_cells(mask, self.seed, s.counter), s.cell)
        s.t.masked_fill_(mask, 0)
        s.tracker.start(mask, s.cell, p.goal_cell)
        s.learner.forget(mask)

    def _restart(self, mask: torch.Tensor) -> None:
        """``mask`` envs start their next episode, or finish if the stop rule says so."""
        s = self.state
        fin = s.tracker.finished
        s.phase.masked_fill_(mask, ACTING).masked_fill_(mask & fin, FINISHED)
        self._reset(mask & ~fin)

    def _sweep(self) -> None:
        """Sweep every waiting env (the host loop's batched sweep) and start them again.

        A ``SWEEPING`` env's ``sweep_pos`` says where its sweep stands (the same in both
        modes): its chain length - 1 if not begun, a smaller position if the sync-free
        mode left it part-way (a checkpoint or a mode change: continued position by
        position). A ``SWEPT`` env only needs its restart.
        """
        s = self.state
        mem = s.learner.memory
        w = (s.phase == SWEEPING) | (s.phase == SWEPT)
        partial = (s.phase == SWEEPING) & (s.sweep_pos != mem.length - 1)
        while bool((partial & (s.phase == SWEEPING)).any()):
            self._sweep_inline(partial)
        rows = (s.phase == SWEEPING).nonzero().flatten()
        s.learner.sweep(s.q, rows, self.problem.tables.legal, self.problem.map_index)
        mem.clear(w)
        s.sweep_pos.masked_fill_(w, -1)
        self._restart(w)

    def _book(self) -> None:
        """Book the episode ends (``ENDED*``: stop rule, sweep queue, restart); no host sync.

        In the sync-free mode ``SWEPT`` envs restart here too.
        """
        s, ln = self.state, self.state.learner
        ended = s.phase >= ENDED
        at_goal = s.phase == ENDED_AT_GOAL
        swept = s.phase == SWEPT if self.inline_sweeps else None
        s.tracker.end(ended, at_goal)
        self._tables.eps = None  # episode indices and stages changed
        if not ln.any_backtrack:
            self._restart(ended)
            return
        wait = at_goal & ln.backtrack
        restart = ended & ~wait
        if swept is not None:
            ln.memory.clear(swept)
            restart |= swept
        # its sweep starts at the chain's last transition
        s.sweep_pos.copy_(torch.where(wait, ln.memory.length - 1, s.sweep_pos))
        s.phase.masked_fill_(wait, SWEEPING)
        self._restart(restart)

    def _sweep_inline(self, mask: torch.Tensor | None = None) -> None:
        """One chain position of every sweep in progress (of ``mask`` envs if given): the
        sync-free mode's backtracking."""
        s, ln, f = self.state, self.state.learner, self._tables
        sw = s.phase == SWEEPING
        if mask is not None:
            sw &= mask
        sweep_position(s.q, ln.memory, s.sweep_pos.clamp_min(0), sw, f.legal_bits, f.map_base, ln.alpha, ln.gamma)
        s.sweep_pos.sub_(sw.to(torch.int64))
        s.phase.masked_fill_(sw & (s.sweep_pos < 0), SWEPT)

    def step(self) -> None:
        """Advance every ``ACTING`` env by one step (the torch loop).

        In the sync-free mode, envs that sweep do one position of their sweep instead.

        Example:
            >>> p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1))
            >>> t = TorchLoop(p, "cql"); t.step()
            >>> t.steps_done, t.state.counter.tolist()
            (1, [1])
        """
        s = self.start()
        self._step()
        s.steps_done += 1
        if self.sync_every == 0:
            if int(s.phase.max()) >= ENDED:  # most steps end no episode: skip the bookkeeping
                self._book()
        elif s.steps_done % self.sync_every == 0:
            self._book()
        if self._pins is not None:
            self._restore()

    def _step(self) -> None:
        """The tensor work of one step: no host sync (with ``sync_every >= 1``), no Python counters."""
        if self.inline_sweeps:
            self._sweep_inline()
        s, p, f = self.state, self.problem, self._tables
        tr, ln = s.tracker, s.learner
        act = s.phase == ACTING
        cell = s.cell
        bits = f.legal_bits[cell if f.map_base is None else f.map_base + cell]
        if f.eps is None:
            f.eps = self.explorer.epsilon(tr.episode, tr.converged)
        eps = f.eps
        q_row = ln.rows_at(s.q, cell)
        a = self.explorer.select_bits(
            q_row, bits, cell, p.goal_cell, p.width, tr.prev_action, tr.visits_here, eps, self.seed, s.counter,
            f.heuristic,
        )
        ln.apply_pending(s.q, act, cell, a)
        out = transition(p.tables, p.map_index, cell, a, p.goal_cell, p.reward, p.slip_prob, self.seed, s.counter)
        inc = act.to(torch.int64)
        s.t += inc
        s.counter += inc
        term = out.terminated
        trunc = truncated(s.t, p.max_steps, term)
        if tr.max_env_steps is not None:  # the step that spends an env's budget truncates its episode
            trunc = trunc | tr.spends_budget(term)
        nxt = out.next_cell
        next_bits = f.legal_bits[nxt if f.map_base is None else f.map_base + nxt]
        # Q(s, a) as read before the step; SARSA's deferred update may have changed it since
        q_sa = None if ln.any_sarsa else q_row.gather(1, a.unsqueeze(1)).squeeze(1)
        ln.observe(s.q, act, cell, a, out.reward, nxt, term, trunc, None, eps, next_bits=next_bits, q_sa=q_sa,
                   bits_here=bits, q_here=q_row)
        ln.plan(s.q, act, s.counter, self.seed, p.tables.legal, p.map_index, p.width)
        tr.step(act, a, nxt, out.moved)
        s.cell = torch.where(act, nxt, cell)
        done = act & (term | trunc)
        s.phase.masked_fill_(done, ENDED).masked_fill_(done & term, ENDED_AT_GOAL)

    def run(self, max_steps: int | None = None, progress: "Callable[[float, str], None] | None" = None,
            check_every: int = CHECK_EVERY) -> TrainResult:
        """Train until every env has finished (or ``max_steps`` lockstep steps); the :meth:`result`.

        ``progress(fraction, text)`` (if given) is called, and ``time_limit`` checked, every
        ``check_every`` steps.

        Example:
            >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
            >>> t = TorchLoop(p, "iql", TrainSettings(max_episodes=30))
            >>> _ = t.run(max_steps=10); t.steps_done, t.done
            (10, False)
            >>> t.run().greedy.reached.tolist(), t.done
            ([True], True)
        """
        self.run_steps(max_steps, progress, check_every)
        return self.result()

    def advance(self, episodes: int) -> bool:
        """Step until every env still learning has run ``episodes`` more episodes than the
        slowest one had (or has finished, or the time limit passed); whether all are done.

        The host loop checks after every step, so the slowest env stops exactly there; faster
        envs may run more in the meantime. The numbers do not depend on where a run is cut
        (each env's random stream is keyed by its own step counter).

        Example:
            >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
            >>> t = TorchLoop(p, "cql", TrainSettings(max_episodes=20))
            >>> t.advance(3), int(t.tracker.episodes_run[0]) >= 3
            (False, True)
        """
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
        target = self._frontier() + episodes
        while not self.done and not self.time_cut and self._frontier() < target:
            self.run_steps(max(self.sync_every, 1))
        return self.done

    def _frontier(self) -> int:
        """Episodes run by the slowest env still learning (the budget when none is)."""
        tr = self.start().tracker
        left = ~tr.finished
        return int(tr.episodes_run[left].min()) if bool(left.any()) else self.settings.max_episodes

    def progress(self) -> tuple[float, str]:
        """``(fraction, text)``: the share of the run done (finished envs count 1, the others
        episodes run / budget, or env steps / ``max_env_steps`` where more) and a line for a
        progress bar.

        Example:
            >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
            >>> TorchLoop(p, "iql", TrainSettings(max_episodes=4)).progress()
            (0.0, 'runs finished 0/1, converged 0')
        """
        tr = self.tracker
        return run_progress(tr.episode - 1, tr.total_steps, tr.finished, tr.converged, tr.max_episodes, tr.max_env_steps)

    def run_steps(self, max_steps: int | None = None, progress: "Callable[[float, str], None] | None" = None,
                  check_every: int = CHECK_EVERY) -> int:
        """:meth:`run` without the final :meth:`result`; returns the lockstep steps taken.

        The host loop (``sync_every=0``) sweeps waiting envs as :meth:`run` does, and any
        still waiting at the end. The sync-free loop books what ended at the end, and
        leaves sweeps in progress (``SWEEPING`` envs, ``sweep_pos``) for the next call:
        they are part of the state, and either loop continues them exactly.

        Example:
            >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
            >>> TorchLoop(p, "iql", sync_every=4).run_steps(6)
            6
        """
        s = self.start()
        start = time.perf_counter()
        self._deadline = Deadline(self.settings.time_limit, s.wall_time)
        if not self.done and self._over_time():
            return 0
        report = None if progress is None else (lambda: progress(*self.progress()))  # noqa: E731
        if self.sync_every == 0:
            n = self._advance_host(max_steps, report, check_every)
        else:
            n = self._advance_sync_free(max_steps, report, check_every)
        s.wall_time += time.perf_counter() - start
        return n

    def _over_time(self) -> bool:
        """At a termination check with envs left: has the batch run past its time limit? (then it stops)"""
        self.time_cut |= self._deadline.over()
        return self.time_cut

    def _advance_host(self, max_steps, progress, check_every) -> int:
        s = self.state
        frac = self.settings.sweep_fraction
        any_bt = s.learner.any_backtrack
        n = 0
        # envs the stop rule has not finished; the last sweeps of finished ones follow the loop
        live = int((~s.tracker.finished).sum())
        while live > 0 and (max_steps is None or n < max_steps):
            self.step()
            n += 1
            if any_bt:
                n_wait = int((s.phase >= SWEEPING).sum())  # after a host step nothing is ENDED*: these wait
                if n_wait and n_wait >= max(1.0, frac * live) or (n_wait and n_wait == live):
                    self._sweep()
            if n % check_every == 0:
                live = int((~s.tracker.finished).sum())
                if progress is not None:
                    progress()
                if live and self._over_time():
                    break
        if any_bt and bool(((s.phase == SWEEPING) | (s.phase == SWEPT)).any()):
            self._sweep()
        return n

    def _advance_sync_free(self, max_steps, progress, check_every) -> int:
        k = self.sync_every
        n = 0
        live = int((self.state.phase != FINISHED).sum())  # envs learning or sweeping
        while live > 0 and (max_steps is None or n < max_steps):
            left = None if max_steps is None else max_steps - n
            if self.capture is not None and self.state.steps_done % k == 0 and (left is None or left >= k):
                self._run_block()  # k steps in one captured call
                n += k
                crossed = (n - k) // check_every != n // check_every
            else:
                self.step()
                n += 1
                crossed = n % check_every == 0
            if crossed:
                live = int((self.state.phase != FINISHED).sum())  # envs learning or sweeping
                if progress is not None:
                    progress()
                if live and self._over_time():
                    break
        # book what ended since the last booking (sweeps in progress go on in the next call)
        self._book()
        if self._pins is not None:
            self._restore()
        return n

    # -- checkpoints ----------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything that changes during training (:meth:`LoopState.state_dict`) and the seeds.

        Together with the same problem, configs, settings and seeds it resumes a run to
        exactly the numbers of an uninterrupted one (the random streams are keyed by the
        per-env step counters, which are part of the state).

        Example:
            >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
            >>> a = TorchLoop(p, "iql", seed=0); _ = a.run(max_steps=20)
            >>> b = TorchLoop(p, "iql", seed=0); b.load_state_dict(a.state_dict())
            >>> bool(torch.equal(a.q, b.q)) and a.steps_done == b.steps_done
            True
        """
        return {"seed": self.seed.clone(), **self.start().state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` output (keys, shapes and seeds must match this trainer's),
        in place: pinned storage stays pinned."""
        if not torch.equal(state["seed"].to(self.seed.device), self.seed):
            raise ValueError("checkpoint seeds differ from this trainer's seeds")
        self.start().load_state_dict({k: v for k, v in state.items() if k != "seed"})
        self._tables.eps = None

    @property
    def done(self) -> bool:
        """Whether every env has finished learning (and its last sweep)."""
        return bool((self.start().phase == FINISHED).all())

    def result(self) -> TrainResult:
        """Metrics of the run so far and greedy rollouts of the current Q-tables."""
        s = self.start()
        return make_result(s.q, self.configs, s.tracker, self.problem, s.cell, s.wall_time, self.settings,
                           time_cut=self.time_cut)

"""The fused batched trainer: the same core functions, called directly on tensors.

:class:`FusedTrainer` runs a whole batch of tabular learners (any mix of CQL, SARSA,
IQL and ablations, seeds, maps, starts and goals) in lockstep with no TensorDict work
per step. It calls exactly the functions the TorchRL shell calls
(:func:`~iql_torch.core.grid.transition`, :class:`~iql_torch.learn.agent.Explorer`,
:class:`~iql_torch.learn.agent.TDLearner`, :class:`~iql_torch.learn.agent.EpisodeTracker`), so for
the same seeds both drivers give identical Q-tables and metrics.

Envs that reach the goal with backtracking on wait, masked, until enough of them are
waiting, and are then swept together; waiting does not change an env's own numbers
because its random stream is keyed by its own step counter.

Example:
    >>> import torch
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(4, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 3), batch_size=2)
    >>> res = FusedTrainer(p, ["cql", "iql"], TrainSettings(max_episodes=300), seed=0).run()
    >>> res.greedy.reached.tolist()
    [True, True]
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Sequence

import torch

from iql_torch.learn import AlgoConfig, EpisodeTracker, Explorer, GreedyPaths, TDLearner, greedy_paths, init_q, resolve_algos
from iql_torch.core.backtrack import sweep_position
from iql_torch.core.bits import pack
from iql_torch.core.explore import GoalHeadings, HeuristicRules
from iql_torch.core.grid import transition, truncated
from iql_torch.world import GridProblem

__all__ = ["TrainSettings", "TrainResult", "FusedTrainer", "per_env_seeds", "make_result"]


@dataclass(frozen=True)
class TrainSettings:
    """Run-level settings shared by every env of a batch.

    Attributes:
        max_episodes: the episode budget per env (failure if not converged by then).
        repeat: the stop rule's count of identical successful paths (the paper: 10).
        stop_on_converge: an env that converged stops learning (the paper's rule).
        history: record steps and success of every episode (for the figures).
        sweep_fraction: the fused trainer sweeps waiting envs once this share of the
            live envs is waiting (or all are); only speed depends on it.

    Example:
        >>> TrainSettings().max_episodes
        3000
    """

    max_episodes: int = 3000
    repeat: int = 10
    stop_on_converge: bool = True
    history: bool = True
    sweep_fraction: float = 0.25

    def __post_init__(self):
        for name in ("max_episodes", "repeat"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        if not 0.0 <= self.sweep_fraction <= 1.0:
            raise ValueError(f"sweep_fraction must lie in [0, 1], got {self.sweep_fraction}")


def per_env_seeds(seed, batch: int, device=None) -> torch.Tensor:
    """int64 [B] seeds: ``seed + arange(B)`` for an int, or the given per-env seeds.

    Example:
        >>> per_env_seeds(10, 3).tolist()
        [10, 11, 12]
    """
    import numbers

    if isinstance(seed, numbers.Integral) and not isinstance(seed, bool):
        return (int(seed) + torch.arange(batch, dtype=torch.int64)).to(device)
    if isinstance(seed, bool):
        raise ValueError(f"a seed must be an integer, got {seed!r}")
    t = torch.as_tensor(seed).flatten()
    if t.is_floating_point() or t.dtype == torch.bool or t.is_complex() or t.numel() != batch:
        raise ValueError(f"seeds must be an int or {batch} integers, got {seed!r}")
    return t.to(torch.int64).to(device)


@dataclass
class TrainResult:
    """What a training run produced, per env.

    Attributes:
        q: the final Q-tables [B, S, A].
        algos: the env's algorithm names.
        metrics: per-env tensors: ``converged``, ``converged_episode`` (-1 if not),
            ``episodes`` (run), ``successes``, ``total_steps``, ``repeated_moves`` and
            ``repeated_octile`` (the last successful path, i.e. the repeated one at
            convergence), and ``steps_history`` / ``success_history`` [B, E] if recorded.
        greedy: :class:`~iql_torch.learn.agent.GreedyPaths` of the final greedy policies.
        wall_time: seconds of training (without the final rollout).

    Example:
        >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
        >>> r = FusedTrainer(p, "iql", TrainSettings(max_episodes=5), backend="torch").run()
        >>> r.algos, sorted(r.metrics)[:3], r.q.shape
        (['iql'], ['converged', 'converged_episode', 'episodes'], torch.Size([1, 4, 8]))
    """

    q: torch.Tensor
    algos: list[str]
    metrics: dict[str, torch.Tensor]
    greedy: GreedyPaths
    wall_time: float
    settings: dict = field(default_factory=dict)


def _reachable_tensors(obj, seen: set | None = None, depth: int = 0) -> list:
    """Every tensor reachable from ``obj`` through attributes, dicts and lists of this package's objects."""
    seen = set() if seen is None else seen
    if id(obj) in seen or depth > 5:
        return []
    seen.add(id(obj))
    if isinstance(obj, torch.Tensor):
        return [obj]
    if isinstance(obj, dict):
        items = list(obj.values())
    elif isinstance(obj, (list, tuple)):
        items = list(obj)
    elif type(obj).__module__.startswith("iql_torch") and hasattr(obj, "__dict__"):
        items = list(vars(obj).values())
    else:
        return []
    return [t for v in items for t in _reachable_tensors(v, seen, depth + 1)]


class _StepTables:
    """The step's lookup tables and its epsilon cache (a plain class: torch.compile traces its setattr)."""

    def __init__(self, **tables):
        self.__dict__.update(tables)


class FusedTrainer:
    """Train a batch of tabular learners in one fused loop.

    Args:
        problem: the batch of grid problems (:class:`~iql_torch.world.problem.GridProblem`).
        algos: a name (``"cql"``, ``"sarsa"``, ``"iql"``, ablation names), an
            :class:`~iql_torch.learn.agent.AlgoConfig`, or one per env.
        settings: :class:`TrainSettings`.
        seed: an int (env b gets ``seed + b``) or per-env seeds.
        rules: the heuristic rule set (default: the reconstruction of the paper's).
        backend: ``"torch"`` (the lockstep loop over core functions), ``"native"``
            (a compiled per-env loop, CPU only, same numbers) or ``"auto"`` (native when
            it is available and supports the run, else torch).
        sync_every: how the torch loop talks to the host. ``0``: after every step it
            asks whether an episode ended (a host sync; cheap on the CPU) and books it at
            once; envs that reached the goal with backtracking wait and are swept
            together by :func:`~iql_torch.core.backtrack.reverse_sweep`. ``k >= 1`` (the
            sync-free mode): no step reads anything on the host; envs whose episode ended
            wait, masked, and are booked together every ``k`` steps; an env that reached
            the goal sweeps its chain one position per step
            (:func:`~iql_torch.core.backtrack.sweep_position`) while the others act; and
            :meth:`run` only checks for termination every ``check_every`` steps (what a
            GPU wants). Waiting does not change an env's numbers (its random stream is
            keyed by its own step counter), so every setting gives the same final
            results; only the lockstep position of each env after a partial run differs.
            Default: 0 on the CPU, 8 elsewhere.
        capture: how the sync-free mode runs its blocks of ``sync_every`` steps (and the
            booking that ends each): ``None`` (eager), ``"cuda-graph"`` (recorded once
            into a ``torch.cuda.CUDAGraph`` and replayed: CUDA only) or ``"compile"``
            (``torch.compile(fullgraph=True)`` of the block; on CUDA with
            ``mode="reduce-overhead"``, i.e. CUDA graphs of the fused kernels; one
            compile per batch shape, minutes on a CPU). Needs ``sync_every >= 1``; same
            numbers as eager.
        compile_backend: the ``torch.compile`` backend for ``capture="compile"``
            (default ``"inductor"``; ``"eager"`` only checks that a block traces whole).

    Example:
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
        >>> t = FusedTrainer(p, "iql", TrainSettings(max_episodes=200), seed=1)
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
        backend: str = "auto",
        sync_every: int | None = None,
        capture: str | None = None,
        compile_backend: str = "inductor",
    ):
        if backend not in ("auto", "torch", "native"):
            raise ValueError(f"backend must be 'auto', 'torch' or 'native', got {backend!r}")
        if sync_every is None:
            sync_every = 0 if problem.device.type == "cpu" else 8
        if isinstance(sync_every, bool) or int(sync_every) != sync_every or sync_every < 0:
            raise ValueError(f"sync_every must be an int >= 0, got {sync_every!r}")
        if capture not in (None, "cuda-graph", "compile"):
            raise ValueError(f"capture must be None, 'cuda-graph' or 'compile', got {capture!r}")
        if capture is not None and sync_every == 0:
            raise ValueError(f"capture={capture!r} needs the sync-free mode: pass sync_every >= 1")
        if capture == "cuda-graph" and problem.device.type != "cuda":
            raise ValueError(f"capture='cuda-graph' needs a CUDA problem, this one is on {problem.device}")
        self.sync_every = int(sync_every)
        self.capture, self.compile_backend = capture, compile_backend
        self._graph: Callable[[], None] | None = None  # the captured block, built on first use
        self._addresses: list | None = None  # _state_tensors() when the captured block was built
        self.backend = backend
        self.rules = rules
        self.problem = problem
        self.settings = settings or TrainSettings()
        b, dev = problem.batch, problem.device
        self.configs = resolve_algos(algos, b)
        self.seed = per_env_seeds(seed, b, dev)
        self.explorer = Explorer(self.configs, problem.n_actions, rules, dev)
        self.steps_done = 0
        self.wall_time = 0.0
        self.native_result: TrainResult | None = None
        # the torch loop's state (Q-table, chains, tracker: up to GBs at large B) is built
        # on first use (__getattr__), so a run handed to the native backend never holds it

    _LAZY = frozenset({"q", "learner", "tracker", "cell", "t", "counter", "waiting", "ended", "ended_term", "rows",
                       "inline_sweeps", "sweep_pos", "_fast"})

    def __getattr__(self, name):
        if name in FusedTrainer._LAZY and not self.__dict__.get("_built", False) and "problem" in self.__dict__:
            self._build_state()
            return getattr(self, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _build_state(self) -> None:
        """Allocate the torch loop's state and start every env's first episode."""
        self._built = True
        problem, b, dev = self.problem, self.problem.batch, self.problem.device
        if "q" not in self.__dict__:
            self.q = init_q(self.configs, problem.n_cells, problem.n_actions, dev)
        cap = int(problem.max_steps.max())
        self.learner = TDLearner(self.configs, cap, dev, n_cells=problem.n_cells)
        s = self.settings
        t = problem.tables
        headings = GoalHeadings(t.n_actions, t.height, t.width, problem.goal_cell)
        self.tracker = EpisodeTracker(
            b, problem.n_cells, problem.width, problem.n_actions, s.max_episodes, s.repeat,
            s.stop_on_converge, s.history, dev, count_visits=self.explorer.any_heuristic, max_visits=cap + 1,
            headings=headings,
        )
        self.cell = torch.zeros(b, dtype=torch.int64, device=dev)
        self.t = torch.zeros(b, dtype=torch.int64, device=dev)
        self.counter = torch.zeros(b, dtype=torch.int64, device=dev)
        self.waiting = torch.zeros(b, dtype=torch.bool, device=dev)
        self.ended = torch.zeros(b, dtype=torch.bool, device=dev)  # episode over, not booked yet (sync_every > 0)
        self.ended_term = torch.zeros(b, dtype=torch.bool, device=dev)  # ... and it ended at the goal
        self.rows = torch.arange(b, device=dev)
        sync_free = self.sync_every > 0
        # may the tracker and learner read a mask on the host? Never in a captured block or on
        # an accelerator in the sync-free mode; on the CPU it is cheap, and a reset then
        # touches only the rows that start (sync-free or not: the loop itself never asks)
        host_sync = not sync_free or (dev.type == "cpu" and self.capture is None)
        self.tracker.host_sync = self.learner.host_sync = host_sync
        # sync-free mode: backtracking envs sweep in the lockstep, one chain position per step
        self.inline_sweeps = sync_free and self.learner.any_backtrack
        self.sweep_pos = torch.full((b,), -1, dtype=torch.int64, device=dev)  # -1: no sweep in progress
        self._fast = _StepTables(  # lookup tables of the step (not state: no tensors at the top level)
            legal_bits=pack(t.legal).view(-1),  # [M * S] legal moves as bit sets
            map_base=None if t.n_maps == 1 else problem.map_index * t.n_cells,
            heuristic=self.explorer.heuristic_table(t.height, t.width, problem.goal_cell, headings),
            eps=None,  # epsilon, cached between episode ends
        )
        self._reset(torch.ones(b, dtype=torch.bool, device=dev))

    # -- one implementation of the episode boundary -------------------------------
    def _reset(self, mask: torch.Tensor) -> None:
        p = self.problem
        self.cell = torch.where(mask, p.reset_cells(mask, self.seed, self.counter), self.cell)
        self.t.masked_fill_(mask, 0)
        self.tracker.start(mask, self.cell, p.goal_cell)
        self.learner.forget(mask)

    def _sweep(self) -> None:
        """Sweep every waiting env (the host loop's batched sweep) and start them again.

        ``sweep_pos`` says where each waiting env's sweep stands (the same in both modes):
        its chain length - 1 if not begun, a smaller position if the sync-free mode left it
        part-way (a checkpoint or a mode change: continued position by position), -1 if
        done (it only needs its reset).
        """
        w = self.waiting.clone()
        mem = self.learner.memory
        partial = w & (self.sweep_pos >= 0) & (self.sweep_pos != mem.length - 1)
        while bool((partial & (self.sweep_pos >= 0)).any()):
            self._sweep_inline(partial)
        rows = (w & (self.sweep_pos >= 0)).nonzero().flatten()
        self.learner.sweep(self.q, rows, self.problem.tables.legal, self.problem.map_index)
        mem.clear(w)
        self.sweep_pos.masked_fill_(w, -1)
        self.waiting.zero_()
        self._reset(w & ~self.tracker.finished)

    def _end(self, done: torch.Tensor, term: torch.Tensor, swept: torch.Tensor | None = None) -> None:
        """Book the episode ends ``done`` (``term``: at the goal): stop rule, sweep queue, reset.

        ``swept`` (sync-free mode): envs whose sweep is over; they start again too.
        """
        tr = self.tracker
        tr.end(done, term)
        self._fast.eps = None  # episode indices and stages changed
        wait = done & term & self.learner.backtrack
        self.waiting |= wait
        restart = done & ~wait
        if swept is not None:
            restart |= swept
        if self.learner.any_backtrack:  # its sweep starts at the chain's last transition
            self.sweep_pos = torch.where(wait, self.learner.memory.length - 1, self.sweep_pos)
        self._reset(restart & ~tr.finished)

    def _book_ended(self) -> None:
        """Book the episode ends and finished sweeps that wait for it (``sync_every > 0``); no host sync."""
        swept = None
        if self.inline_sweeps:  # (a swept env waited the whole block: it cannot also have ended)
            swept = self.waiting & (self.sweep_pos < 0)
            self.learner.memory.clear(swept)
            self.waiting &= ~swept
        self._end(self.ended, self.ended_term, swept)
        self.ended.zero_()
        self.ended_term.zero_()

    def _sweep_inline(self, mask: torch.Tensor | None = None) -> None:
        """One chain position of every sweep in progress (of ``mask`` envs if given): the
        sync-free mode's backtracking."""
        ln, f = self.learner, self._fast
        sw = self.waiting & (self.sweep_pos >= 0)
        if mask is not None:
            sw &= mask
        sweep_position(self.q, ln.memory, self.sweep_pos.clamp_min(0), sw, f.legal_bits,
                       f.map_base, ln.alpha, ln.gamma)
        self.sweep_pos = self.sweep_pos - sw.to(torch.int64)

    def step(self) -> None:
        """Advance every live, non-waiting env by one step (the torch loop).

        In the sync-free mode, envs that sweep do one position of their sweep instead.
        """
        if self.native_result is not None:
            raise RuntimeError("this trainer already ran natively; its step-by-step state is not available")
        self._step()
        self.steps_done += 1
        if self.sync_every == 0:
            if bool(self.ended.any()):  # most steps end no episode: skip the bookkeeping
                self._end(self.ended, self.ended_term)
                self.ended.zero_()
                self.ended_term.zero_()
        elif self.steps_done % self.sync_every == 0:
            self._book_ended()
        if self._addresses is not None:
            self._restore_addresses()

    def _step(self) -> None:
        """The tensor work of one step: no host sync (with ``sync_every >= 1``), no Python counters."""
        if self.inline_sweeps:
            self._sweep_inline()
        p, tr, ln, f = self.problem, self.tracker, self.learner, self._fast
        act = ~(tr.finished | self.waiting | self.ended)
        cell = self.cell
        bits = f.legal_bits[cell if f.map_base is None else f.map_base + cell]
        if f.eps is None:
            f.eps = self.explorer.epsilon(tr.episode, tr.converged)
        eps = f.eps
        q_row = ln.rows_at(self.q, cell)
        a = self.explorer.select_bits(
            q_row, bits, cell, p.goal_cell, p.width, tr.prev_action, tr.visits_here, eps, self.seed, self.counter,
            f.heuristic,
        )
        ln.apply_pending(self.q, act, cell, a)
        out = transition(p.tables, p.map_index, cell, a, p.goal_cell, p.reward, p.slip_prob, self.seed, self.counter)
        inc = act.to(torch.int64)
        self.t += inc
        self.counter += inc
        term = out.terminated
        trunc = truncated(self.t, p.max_steps, term)
        nxt = out.next_cell
        next_bits = f.legal_bits[nxt if f.map_base is None else f.map_base + nxt]
        # Q(s, a) as read before the step; SARSA's deferred update may have changed it since
        q_sa = None if ln.any_sarsa else q_row.gather(1, a.unsqueeze(1)).squeeze(1)
        ln.observe(self.q, act, cell, a, out.reward, nxt, term, trunc, None, eps, next_bits=next_bits, q_sa=q_sa)
        tr.step(act, a, nxt, out.moved)
        self.cell = torch.where(act, nxt, cell)
        done = act & (term | trunc)
        self.ended |= done
        self.ended_term |= done & term

    # -- the sync-free block, eager or captured ----------------------------------------
    def _block(self) -> None:
        """``sync_every`` steps and the booking that ends them, with every state tensor
        written back into the tensor object it started in (fixed addresses, what a CUDA
        graph replays)."""
        self._fast.eps = None
        for _ in range(self.sync_every):
            self._step()
        self._book_ended()
        self._restore_addresses()

    def _state_tensors(self) -> list:
        """``(owner, attribute, tensor, checkpoint key)`` of every tensor of the training state."""
        return [(obj, k, v, f"{name}.{k}") for name, obj in self._stateful().items()
                for k, v in vars(obj).items() if isinstance(v, torch.Tensor)]

    def _restore_addresses(self) -> None:
        """Move state that an eager step rebound back into the captured tensors."""
        for owner, name, t, _ in self._addresses:
            new = getattr(owner, name)
            if new is not t:
                t.copy_(new)
                setattr(owner, name, t)
        self._fast.eps = None

    def _run_block(self) -> None:
        """Advance one block of ``sync_every`` steps with the captured block (built on first use)."""
        if self._addresses is None:
            self._addresses = self._state_tensors()
        if self._graph is None:
            self._graph = self._build_graph()  # may itself run the first block(s) eagerly
            if self._graph is None:
                self.steps_done += self.sync_every
                return
        self._graph()
        self.steps_done += self.sync_every

    def _build_graph(self):
        """The captured block; ``None`` while still warming up (that call ran a block eagerly).

        Warm-up blocks run eagerly first (one before compiling, two before recording a CUDA
        graph, on a side stream as CUDA graphs want), so that the lazily built lookup
        caches exist before the capture and are not rebuilt inside it.
        """
        cuda = self.problem.device.type == "cuda"
        self._warm = getattr(self, "_warm", 0)
        if self._warm < (1 if self.capture == "compile" else 2):
            self._warm += 1
            if not cuda:
                self._block()
                return None
            stream = torch.cuda.Stream()
            stream.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(stream):
                self._block()
            torch.cuda.current_stream().wait_stream(stream)
            return None
        if self.capture == "compile":
            # fixed addresses: the state's in-place writes are allowed under CUDA graphs, and no
            # input (state, tables, per-env settings) is copied into the graph on each replay
            for t in _reachable_tensors(self):
                torch._dynamo.mark_static_address(t)
            kw = {"mode": "reduce-overhead"} if cuda and self.compile_backend == "inductor" else {}
            return torch.compile(self._block, fullgraph=True, dynamic=False, backend=self.compile_backend, **kw)
        graph = torch.cuda.CUDAGraph()  # capture == "cuda-graph": record one block; a replay runs it
        with torch.cuda.graph(graph):
            self._block()
        return graph.replay

    def run(self, max_steps: int | None = None, progress: Callable[["FusedTrainer"], None] | None = None,
            check_every: int = 32) -> TrainResult:
        """Train until every env has finished (or ``max_steps`` lockstep steps).

        ``progress``, if given, is called every ``check_every`` steps of the torch loop.
        With ``backend="auto"`` a fresh trainer asked to run to the end on the CPU uses the
        native loop when it is available (same numbers, no progress calls); partial runs
        (``max_steps``), resumed runs and other devices use the torch loop.
        """
        if self.steps_done == 0 and max_steps is None and self.backend != "torch":
            res = self._run_native()
            if res is not None:
                return res
        if self.native_result is not None:
            raise RuntimeError("this trainer already ran natively; its step-by-step state is not available")
        self.advance(max_steps, progress, check_every)
        return self.result()

    def advance(self, max_steps: int | None = None, progress: Callable[["FusedTrainer"], None] | None = None,
                check_every: int = 32) -> int:
        """:meth:`run` without the final :meth:`result` (the torch loop only); returns the steps taken.

        The host loop (``sync_every=0``) sweeps waiting envs as :meth:`run` does, and any
        still waiting at the end. The sync-free loop books what ended at the end, and
        leaves sweeps in progress (``waiting``, ``sweep_pos``) for the next call: they are
        part of the state, and either loop continues them exactly.
        """
        if self.native_result is not None:
            raise RuntimeError("this trainer already ran natively; its step-by-step state is not available")
        start = time.perf_counter()
        if self.sync_every == 0:
            n = self._advance_host(max_steps, progress, check_every)
        else:
            n = self._advance_sync_free(max_steps, progress, check_every)
        self.wall_time += time.perf_counter() - start
        return n

    def _advance_host(self, max_steps, progress, check_every) -> int:
        frac = self.settings.sweep_fraction
        any_bt = self.learner.any_backtrack
        n = 0
        live = int((~self.tracker.finished).sum())
        while live > 0 and (max_steps is None or n < max_steps):
            self.step()
            n += 1
            if any_bt:
                n_wait = int(self.waiting.sum())
                if n_wait and n_wait >= max(1.0, frac * live) or (n_wait and n_wait == live):
                    self._sweep()
            if n % check_every == 0:
                live = int((~self.tracker.finished).sum())
                if progress is not None:
                    progress(self)
        if any_bt and bool(self.waiting.any()):
            self._sweep()
        return n

    def _live(self) -> int:
        """Envs still learning or sweeping (a host sync)."""
        return int((~self.tracker.finished | self.waiting).sum())

    def _advance_sync_free(self, max_steps, progress, check_every) -> int:
        k = self.sync_every
        n = 0
        live = self._live()
        while live > 0 and (max_steps is None or n < max_steps):
            left = None if max_steps is None else max_steps - n
            if self.capture is not None and self.steps_done % k == 0 and (left is None or left >= k):
                self._run_block()  # k steps in one captured call
                n += k
                crossed = (n - k) // check_every != n // check_every
            else:
                self.step()
                n += 1
                crossed = n % check_every == 0
            if crossed:
                live = self._live()
                if progress is not None:
                    progress(self)
        # book what ended since the last booking (sweeps in progress go on in the next call)
        self._book_ended()
        if self._addresses is not None:
            self._restore_addresses()
        return n

    def _run_native(self) -> TrainResult | None:
        from . import native

        if self.backend == "auto" and (self.problem.device.type != "cpu" or not native.available()):
            return None
        try:
            res = native.train_native(self.problem, self.configs, self.settings, self.seed, self.rules)
        except NotImplementedError:
            if self.backend == "native":
                raise
            return None
        self.q = res.q
        self.wall_time = res.wall_time
        self.native_result = res
        return res

    # -- checkpoints ----------------------------------------------------------------
    def _stateful(self) -> dict:
        tr, ln = self.tracker, self.learner
        parts = {"trainer": self, "tracker": tr, "path": tr.path, "streak": tr.streak, "learner": ln}
        if ln.memory is not None:
            parts["memory"] = ln.memory
        return parts

    _SKIP = {"native_result", "backend", "rules", "problem", "explorer", "learner", "tracker", "rows", "seed", "configs", "settings", "path", "streak",
             "memory", "alpha", "gamma", "rule", "backtrack", "_rows"}

    def state_dict(self) -> dict:
        """Everything that changes during training (Q-table, episode state, RNG counters).

        Together with the same problem, configs, settings and seeds it resumes a run to
        exactly the numbers of an uninterrupted one (the random streams are keyed by the
        per-env step counters, which are part of the state).

        Example:
            >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
            >>> a = FusedTrainer(p, "iql", seed=0); _ = a.run(max_steps=20)
            >>> b = FusedTrainer(p, "iql", seed=0); b.load_state_dict(a.state_dict())
            >>> bool(torch.equal(a.q, b.q)) and a.steps_done == b.steps_done
            True
        """
        out = {"steps_done": self.steps_done, "wall_time": self.wall_time, "seed": self.seed.clone()}
        for _, k, v, key in self._state_tensors():
            if k not in self._SKIP and not k.startswith("_"):
                out[key] = v.clone()
        return out

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` output (shapes and seeds must match this trainer)."""
        if not torch.equal(state["seed"].to(self.seed.device), self.seed):
            raise ValueError("checkpoint seeds differ from this trainer's seeds")
        expected = set(self.state_dict())
        if set(state) != expected:
            raise ValueError(f"checkpoint keys do not match: missing {sorted(expected - set(state))}, "
                             f"unexpected {sorted(set(state) - expected)}")
        for _, _, v, key in self._state_tensors():
            if key in state:
                if state[key].shape != v.shape or state[key].dtype != v.dtype:
                    raise ValueError(f"checkpoint entry {key}: {state[key].dtype} {tuple(state[key].shape)} "
                                     f"does not match {v.dtype} {tuple(v.shape)}")
                v.copy_(state[key])
        self.steps_done = int(state["steps_done"])
        self.wall_time = float(state["wall_time"])
        self._fast.eps = None

    @property
    def done(self) -> bool:
        """Whether every env has finished learning."""
        if self.native_result is not None:
            return True
        return bool(self.tracker.finished.all()) and not bool(self.waiting.any())

    def result(self) -> TrainResult:
        """Metrics of the run so far and greedy rollouts of the current Q-tables."""
        if self.native_result is not None:
            return self.native_result
        return make_result(self.q, self.configs, self.tracker, self.problem, self.cell, self.wall_time, self.settings)


def make_result(q, configs, tracker: EpisodeTracker, problem: GridProblem, cell, wall_time: float,
                settings: TrainSettings, copy: bool = True) -> TrainResult:
    """Assemble a :class:`TrainResult` (shared by every driver, so all report alike).

    Random-start envs are rolled out greedily from their lowest-numbered start
    candidate (a fixed, driver-independent choice). ``copy=False`` hands the given
    tensors over instead of cloning them (a driver whose state ends with the run).

    Example:
        >>> p = GridProblem.build(torch.zeros(1, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 0))
        >>> t = FusedTrainer(p, "cql", TrainSettings(max_episodes=3), backend="torch")
        >>> r = make_result(t.q, t.configs, t.tracker, p, t.cell, 0.0, t.settings)   # before training
        >>> r.metrics["episodes"].tolist(), r.greedy.reached.tolist()
        ([0], [True])
    """
    tr = tracker
    keep = (lambda t: t.clone()) if copy else (lambda t: t)  # noqa: E731
    m = {
        "converged": keep(tr.converged),
        "converged_episode": keep(tr.converged_episode),
        "episodes": keep(tr.episodes_run),
        "successes": keep(tr.successes),
        "total_steps": keep(tr.total_steps),
        "repeated_moves": keep(tr.last_moves),
        "repeated_octile": keep(tr.last_octile),
    }
    if tr.history:
        m["steps_history"] = keep(tr.steps_history)
        m["success_history"] = keep(tr.success_history)
    start = problem.start_cell
    if bool((start < 0).any()):
        start = torch.where(start < 0, problem.start_candidates.to(torch.int8).argmax(-1), start)
    greedy = greedy_paths(q, problem, start)
    return TrainResult(keep(q), [c.name for c in configs], m, greedy, wall_time, asdict(settings))

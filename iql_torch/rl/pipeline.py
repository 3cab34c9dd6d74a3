"""The TorchRL-native driver: ``TransformedEnv`` + policy modules + ``Collector``.

:func:`make_pipeline` assembles the pieces around any Q module writing ``action_value``
(the batched table :class:`TabularQ` by default, or a network); :class:`TabularLearner`
applies the TD updates and the reverse sweeps to each collected step of a table;
:func:`train_torchrl` runs it to the end and reports exactly what the fused trainer
reports for the same seeds.

Online tabular learning updates after every env step, so the collector must yield one
step per batch (``frames_per_batch`` equal to the number of envs): a [B, T] batch would
have been collected with a table T - 1 steps stale, and the numbers would no longer be
the fused trainer's, so :class:`TabularLearner` refuses it. :class:`Backtracking` (the
chains) takes any ``frames_per_batch``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.envs import TransformedEnv
from torchrl.modules import EGreedyModule, QValueModule

from iql_torch.core.backtrack import ChainMemory
from iql_torch.core.explore import HeuristicRules
from iql_torch.core.tracking import run_progress
from iql_torch.learn import AlgoConfig, TDLearner, resolve_algos
from iql_torch.train import Deadline, TrainResult, TrainSettings, make_result, per_env_seeds

from .chains import Backtracking
from .exploration import Exploration
from .keys import require_keys, resolve_keys
from .tabular import TabularQ
from .transforms import EpisodeTracking

__all__ = ["TabularLearner", "Pipeline", "make_pipeline", "train_torchrl"]


class TabularLearner:
    """Applies one collected step to the Q-table: TD updates, then reverse sweeps of the chains.

    Args:
        q: the :class:`TabularQ` whose table is updated in place.
        configs: one ``AlgoConfig`` per env.
        tables, map_index: the env's ``GridTables`` and map index (``env.problem.tables``,
            ``env.problem.map_index``: legal moves in the sweep).
        exploration: the policy's exploration module, for Expected-SARSA's epsilon (and
            SARSA's at a truncation): an :class:`Exploration`, or TorchRL's
            ``EGreedyModule`` (its ``eps``, the same for every env).
        backtracking: the pipeline's :class:`Backtracking`, required if any env sweeps.
        in_keys: the keys read, for the roles :attr:`IN_ROLES` = ``("observation",
            "action", "learning", "reward", "terminated", "truncated", "action_mask")``
            (the last four and the next observation from ``"next"``); default: the role
            names (see :mod:`iql_torch.rl.keys`).
        max_steps: the step cap, which bounds the Watkins traces' window (``trace_lambda >
            0``; needed only if some ``gamma * trace_lambda`` is 1). The traces read the
            legal moves of the current state from the root's ``action_mask``.
        problem: the env's ``GridProblem``, needed for reward shaping (``AlgoConfig.shaping``):
            the TD updates and the swept chains learn from the shaped reward, the env's stays
            unshaped.

    ``update(td)`` takes what the collector yields, [B] or [B, 1], applies the TD updates,
    hands ``td`` to the :class:`Backtracking` (unless ``chains``, its output for this
    ``td``, is given), sweeps the chains that ended at the goal and returns the chains
    (every ended episode, for a replay buffer) or None without backtracking.

    Example:
        >>> from iql_torch.rl import GridWorldEnv
        >>> env = GridWorldEnv(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
        >>> pipe = make_pipeline(env, "cql")
        >>> td = pipe.env.step(pipe.env.reset().set("action", torch.tensor([0])))  # east
        >>> pipe.learner.update(td)
        >>> pipe.q.table[0, 0, 0].item()   # 0 + 0.1 * (-1 + 0.99 * 0 - 0)
        -0.10000000149011612
    """

    IN_ROLES = ("observation", "action", "learning", "reward", "terminated", "truncated", "action_mask")

    def __init__(self, q: TabularQ, configs: Sequence[AlgoConfig], tables, map_index, exploration,
                 backtracking: Backtracking | None = None, *, in_keys=None, max_steps: int | None = None,
                 problem=None):
        if not isinstance(q, TabularQ):
            raise TypeError(f"TabularLearner learns a TabularQ, got {type(q).__name__}: a network needs its own "
                            "learner (make_pipeline gives learner=None for it)")
        self.q, self.tables, self.map_index = q, tables, map_index
        self.exploration, self.backtracking = exploration, backtracking
        self.in_keys = resolve_keys(self.IN_ROLES, in_keys, "TabularLearner in_keys")
        self._in = dict(zip(self.IN_ROLES, self.in_keys))
        self.learner = TDLearner(configs, 1, q.table.device, record=False, n_cells=q.table.shape[1],
                                 trace_cap=max_steps, problem=problem, n_actions=q.table.shape[2])
        if self.learner.any_backtrack and backtracking is None:
            raise ValueError("some configs use backtracking: pass the pipeline's Backtracking (the chains module)")
        needs_eps = self.learner.any_expected or self.learner.any_sarsa
        if needs_eps and not isinstance(exploration, (Exploration, EGreedyModule)):
            raise TypeError(f"TabularLearner: SARSA / Expected SARSA need each env's epsilon, which "
                            f"{type(exploration).__name__} does not give: use an Exploration module or EGreedyModule")
        self._memory = None
        if backtracking is not None:
            self._memory = ChainMemory.empty(q.table.shape[0], backtracking.capacity, q.table.device)

    def _epsilon(self, td: TensorDictBase) -> torch.Tensor:
        b = self.q.table.shape[0]
        if isinstance(self.exploration, Exploration):
            return self.exploration.epsilon(td)
        if isinstance(self.exploration, EGreedyModule):
            return self.exploration.eps.to(torch.float32).expand(b)
        return torch.zeros(b, device=self.q.table.device)  # unused: no SARSA / Expected SARSA env

    def update(self, td: TensorDictBase, chains: TensorDictBase | None = None) -> TensorDictBase | None:
        """Learn from one collected step of every env (TD updates, then any reverse sweeps).

        Returns the chains (see :class:`Backtracking`) or None without backtracking.

        Example:
            >>> from iql_torch.rl import GridWorldEnv
            >>> pipe = make_pipeline(GridWorldEnv(torch.zeros(1, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 0)), "iql")
            >>> chains = pipe.learner.update(pipe.env.step(pipe.env.reset().set("action", torch.tensor([0]))))
            >>> round(pipe.q.table[0, 0, 0].item(), 4), chains.shape   # at the goal: TD update -0.1, then the sweep's -0.09
            (-0.19, torch.Size([1]))
        """
        b, k = self.q.table.shape[0], self._in
        if td.batch_dims == 2:
            if td.shape[1] != 1:
                raise ValueError(
                    f"TabularLearner learns online: collect one step per batch (frames_per_batch={b}), got {tuple(td.shape)}"
                )
        elif td.shape != (b,):
            raise ValueError(f"expected a batch of {b} transitions, got {tuple(td.shape)}")
        step = td[:, 0] if td.batch_dims == 2 else td
        if step.shape != (b,):
            raise ValueError(f"expected a batch of {b} transitions, got {tuple(td.shape)}")
        require_keys(step, [k["learning"]], "TabularLearner", writer="EpisodeTracking")
        q = self.q.table
        s, a, live = step[k["observation"]], step[k["action"]], step[k["learning"]]
        nxt = step["next"]
        eps = self._epsilon(step)
        self.learner.apply_pending(q, live, s, a)
        self.learner.observe(
            q, live, s, a, nxt[k["reward"]].reshape(b), nxt[k["observation"]],
            nxt[k["terminated"]].reshape(b), nxt[k["truncated"]].reshape(b), nxt[k["action_mask"]], eps,
            legal_here=step.get(k["action_mask"], None) if self.learner.any_trace else None,
        )
        if self.learner.max_planning:  # the counter after the step keys Dyna-Q's draws
            require_keys(nxt, ["rng"], "TabularLearner (planning)", writer="GridWorldEnv")
            rng = nxt["rng"].reshape(b, 2)
            self.learner.plan(q, live, rng[:, 1], rng[:, 0], self.tables.legal, self.map_index, self.tables.width)
        if self.backtracking is None:
            return chains
        if chains is None:
            chains = self.backtracking(td)
        self._sweep(chains)
        return chains

    def _sweep(self, chains: TensorDictBase) -> None:
        """Sweep the chains that ended at the goal of the envs whose config backtracks, each
        env's own (one per env in one step); the other envs' chains are only returned."""
        if chains.shape[0] == 0:
            return
        k, mem = self._in, self._memory
        id_key, env_key, step_key = self.backtracking.out_keys
        done_key = self.backtracking.in_keys[0]
        env, pos, ids = chains[env_key], chains[step_key], chains[id_key]
        ends = chains["next", k["terminated"]].reshape(-1) & chains["next", done_key].reshape(-1)
        ends &= self.learner.backtrack[env]  # Backtracking(record every env) must not sweep a CQL / SARSA table
        take = torch.isin(ids, ids[ends])  # the whole chains that ended at the goal
        if not bool(take.any()):
            return
        env, pos = env[take], pos[take]
        mem.states[env, pos] = chains[k["observation"]][take].to(mem.states.dtype)
        mem.actions[env, pos] = chains[k["action"]][take].to(mem.actions.dtype)
        reward = chains["next", k["reward"]][take].reshape(-1).to(mem.rewards.dtype)
        mem.rewards[env, pos] = self.learner.shape(reward, chains[k["observation"]][take],
                                                   chains["next", k["observation"]][take],
                                                   chains["next", k["terminated"]][take].reshape(-1), env)
        rows = env[pos == 0]
        if rows.unique().numel() != rows.numel():
            raise ValueError("TabularLearner: the chains hold two goal episodes of one env; pass the chains of "
                             "this one step (Backtracking's output for this td)")
        mem.length.index_put_((env,), torch.ones_like(env), accumulate=True)
        self.learner.sweep(self.q.table, rows, self.tables.legal, self.map_index, memory=mem)


@dataclass
class Pipeline:
    """The assembled TorchRL pieces (see :func:`make_pipeline`).

    ``q`` is the Q module (a :class:`TabularQ`, or the network given); ``learner`` is
    None for a network (it needs its own learner, e.g. over ``backtracking``'s chains).

    Example:
        >>> from iql_torch.rl import GridWorldEnv
        >>> pipe = make_pipeline(GridWorldEnv(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1)), "iql")
        >>> type(pipe.env).__name__, pipe.backtracking is not None, pipe.q.table.shape
        ('TransformedEnv', True, torch.Size([1, 4, 8]))
    """

    env: TransformedEnv
    policy: TensorDictSequential
    q: TensorDictModuleBase
    exploration: TensorDictModuleBase
    tracking: EpisodeTracking
    backtracking: Backtracking | None
    learner: TabularLearner | None
    configs: list[AlgoConfig]
    settings: TrainSettings

    def collector(self, frames_per_batch: int, kind: str = "fused"):
        """A collector of ``[B, T]`` blocks (``frames_per_batch`` frames each, endlessly) over this pipeline.

        ``kind="fused"``: a :class:`~iql_torch.rl.fused_collect.FusedCollector` (plain tensor code,
        the same transitions) where it can collect for the pipeline, else TorchRL's ``Collector``;
        ``"torchrl"``: the ``Collector`` (``track_traj_ids=False``). Iterate it; ``shutdown()`` ends it.

        Example:
            >>> from iql_torch.rl import GridWorldEnv
            >>> pipe = make_pipeline(GridWorldEnv(torch.zeros(2, 2, dtype=torch.bool), goals=(1, 1), batch_size=2), "cql")
            >>> c = pipe.collector(8)
            >>> type(c).__name__, next(iter(c)).shape
            ('FusedCollector', torch.Size([2, 4]))
        """
        from .fused_collect import FusedCollector, check_frames_per_batch, fused_unsupported

        if kind not in ("fused", "torchrl"):
            raise ValueError(f"Pipeline.collector: kind must be 'fused' or 'torchrl', got {kind!r}")
        check_frames_per_batch(frames_per_batch, "Pipeline.collector")
        if kind == "fused" and fused_unsupported(self) is None:
            return FusedCollector(self, frames_per_batch)
        from torchrl.collectors import Collector

        return Collector(self.env, self.policy, frames_per_batch=frames_per_batch, total_frames=-1,
                         auto_register_policy_transforms=False, track_traj_ids=False)


def make_pipeline(base_env, algos: "str | AlgoConfig | Sequence[str | AlgoConfig]", settings: TrainSettings | None = None,
                  rules: HeuristicRules | None = None, *, q_module: TensorDictModuleBase | None = None,
                  exploration: TensorDictModuleBase | None = None, backtracking: bool | None = None) -> Pipeline:
    """Wrap a ``GridWorldEnv`` with ``EpisodeTracking`` and build the policy, chains and learner.

    Args:
        base_env: the ``GridWorldEnv``.
        algos: one config (name) or one per env: the exploration schedule, and for a
            table its update rule, alpha, gamma, Q0 and whether it backtracks.
        settings, rules: ``TrainSettings`` (episode budget, stop rule) and the heuristic rules.
        q_module: any ``TensorDictModule`` writing ``"action_value"`` [B, A] (default: a
            fresh :class:`TabularQ`); a network gets ``learner=None``.
        exploration: the exploration module (default: :class:`Exploration` over
            ``algos``: epsilon-greedy or staged, heuristic rules included), or TorchRL's
            ``EGreedyModule`` (a greedy ``QValueModule`` is put before it).
        backtracking: build the :class:`Backtracking` chains module (default: if any
            config backtracks; ``True`` records every env, e.g. for a neural learner, while
            only the backtracking configs' tables are swept; ``False``: none, an error when
            a table's config backtracks).

    Example:
        >>> from iql_torch.rl import GridWorldEnv
        >>> env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=[2])
        >>> pipe = make_pipeline(env, ["cql", "iql"])
        >>> td = pipe.env.rollout(5, pipe.policy, break_when_any_done=False)
        >>> td.shape
        torch.Size([2, 5])
        >>> from tensordict.nn import TensorDictModule
        >>> net = TensorDictModule(torch.nn.Embedding(9, 8), in_keys=["observation"], out_keys=["action_value"])
        >>> pipe = make_pipeline(env, "iql", q_module=net)
        >>> pipe.learner is None, pipe.env.rollout(3, pipe.policy, break_when_any_done=False).shape
        (True, torch.Size([2, 3]))
    """
    settings = settings or TrainSettings()
    b = base_env.batch_size[0]
    configs = resolve_algos(algos, b)
    dev = base_env.device
    if q_module is None:
        q_module = TabularQ.create(configs, base_env.n_cells, base_env.n_actions, device=dev,
                                   problem=base_env.problem)
    elif not isinstance(q_module, TabularQ) and any(c.planning_steps for c in configs):
        raise ValueError("make_pipeline: planning_steps > 0 plans on a Q-table (the TabularLearner); "
                         "a network's learner does not plan: set planning_steps=0")
    if not isinstance(q_module, TensorDictModuleBase):
        raise TypeError(f"make_pipeline: q_module must be a TensorDictModule writing 'action_value', got "
                        f"{type(q_module).__name__} (wrap a network: TensorDictModule(net, in_keys=[...], "
                        "out_keys=['action_value']))")
    if exploration is None:
        exploration = Exploration(configs, batch=b, width=base_env.width, n_actions=base_env.n_actions, rules=rules,
                                  device=dev)
    value_key = exploration.in_keys[0] if isinstance(exploration, Exploration) else "action_value"
    if value_key not in q_module.out_keys:
        raise ValueError(f"make_pipeline: the exploration reads {value_key!r} but the q_module writes "
                         f"{list(q_module.out_keys)}")
    if isinstance(exploration, EGreedyModule):
        head = QValueModule(action_space="categorical", action_value_key=value_key, action_mask_key="action_mask",
                            spec=base_env.full_action_spec)
        policy = TensorDictSequential(q_module, head, exploration)
    else:
        policy = TensorDictSequential(q_module, exploration)
    tracking = EpisodeTracking.for_env(base_env, settings)
    if backtracking not in (None, True, False):
        raise TypeError(f"make_pipeline: backtracking must be None, True or False, got {backtracking!r}")
    record = torch.tensor([c.backtracking for c in configs], device=dev)
    if backtracking is False and isinstance(q_module, TabularQ) and bool(record.any()):
        b0 = int(record.nonzero()[0, 0])
        raise ValueError(f"make_pipeline: backtracking=False, but env {b0}'s config backtracks (its reverse sweeps "
                         "read the chains): leave backtracking at None, or pick a config without backtracking")
    if backtracking is True:
        record = torch.ones_like(record)
    chains = None
    if backtracking is not False and bool(record.any()):
        chains = Backtracking(b, int(base_env.problem.max_steps.max()), record)
    env = TransformedEnv(base_env, tracking)
    learner = None
    if isinstance(q_module, TabularQ):
        problem = base_env.problem
        if any(c.planning_steps for c in configs):  # the model is of one map and goal
            problem.check_fixed_goals("planning (planning_steps > 0)")
        learner = TabularLearner(q_module, configs, problem.tables, problem.map_index, exploration, chains,
                                 max_steps=int(problem.max_steps.max()), problem=problem)
    return Pipeline(env, policy, q_module, exploration, tracking, chains, learner, configs, settings)


def train_torchrl(base_env, algos="iql", settings: TrainSettings | None = None, *, seed=0,
                  rules: HeuristicRules | None = None,
                  progress: Callable[[float, str], None] | None = None, progress_every: int = 250,
                  q_module: TabularQ | None = None) -> TrainResult:
    """Train a Q-table with a TorchRL ``Collector`` until every env has finished.

    Seeds the env first (env b gets ``seed + b``, or pass per-env seeds), then collects
    one step per batch (online tabular learning: see the module docstring) and hands it to
    the :class:`TabularLearner`, which also feeds the :class:`Backtracking` chains.
    ``progress``, if given, is called as ``progress(fraction, text)`` at the start, every
    ``progress_every`` batches and at the end (``iql_torch.experiments.ProgressBar`` is
    one); the fraction is the mean over envs of the episode budget used (1 for a finished
    env). ``q_module``: a :class:`TabularQ` to start from (default: a fresh table); a
    network is refused (this driver learns tables; use ``make_pipeline(q_module=...)``).
    The settings' ``max_env_steps`` is :class:`EpisodeTracking`'s (the same numbers as the
    fused trainer); their ``time_limit`` is checked after every batch (the result's
    ``time_cut``, ``metrics["time_limited"]``).

    Example:
        >>> from iql_torch.rl import GridWorldEnv
        >>> env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=[1])
        >>> seen = []
        >>> res = train_torchrl(env, "iql", TrainSettings(max_episodes=200), seed=1,
        ...                     progress=lambda f, text: seen.append((f, text)), progress_every=5)
        >>> res.greedy.moves.tolist(), seen[0], seen[-1]
        ([2], (0.0, 'runs finished 0/1, converged 0'), (1.0, 'runs finished 1/1, converged 1'))
        >>> fractions = [f for f, _ in seen]
        >>> len(fractions) > 3 and fractions == sorted(fractions) and 0 < fractions[2] < 1
        True
    """
    from torchrl.collectors import Collector

    if progress_every < 1:
        raise ValueError(f"train_torchrl: progress_every must be >= 1, got {progress_every}")
    if q_module is not None and not isinstance(q_module, TabularQ):
        raise TypeError(f"train_torchrl trains a TabularQ, got q_module={type(q_module).__name__}: for a network "
                        "use make_pipeline(env, algo, q_module=net) and your own learner")
    b = base_env.batch_size[0]
    base_env.set_seeds(per_env_seeds(seed, b, base_env.device))
    pipe = make_pipeline(base_env, algos, settings, rules, q_module=q_module)
    tracker = pipe.tracking.tracker
    if progress is not None:
        progress(*_progress(tracker))
    start = time.perf_counter()
    deadline, cut = Deadline(pipe.settings.time_limit), False
    # the tabular policy needs no InitTracker or primers: say so, rather than let TorchRL guess
    collector = Collector(pipe.env, pipe.policy, frames_per_batch=b, total_frames=-1,
                          auto_register_policy_transforms=False)
    try:
        for i, td in enumerate(collector):
            pipe.learner.update(td)
            if bool(tracker.finished.all()):
                break
            if deadline.over():
                cut = True
                break
            if progress is not None and (i + 1) % progress_every == 0:
                progress(*_progress(tracker))
    finally:
        collector.shutdown()
    wall = time.perf_counter() - start
    if progress is not None:
        progress(*_progress(tracker))
    return make_result(pipe.q.table, pipe.configs, tracker, base_env.problem, base_env.state.cell, wall,
                       pipe.settings, time_cut=cut)


def _progress(tracker) -> tuple[float, str]:
    """(fraction of the episode budget used, mean over envs; a finished env counts 1, text)."""
    return run_progress(tracker.episode - 1, tracker.total_steps, tracker.finished, tracker.converged,
                        tracker.max_episodes, tracker.max_env_steps)

"""The TorchRL-native driver: ``TransformedEnv`` + policy modules + ``Collector``.

:func:`make_pipeline` assembles the pieces; :class:`TabularLearner` applies the TD
updates and the reverse sweeps to each collected step; :func:`train_torchrl` runs it to
the end and reports exactly what the fused trainer reports for the same seeds.

Online tabular learning updates after every env step, so the collector must yield one
step per batch (``frames_per_batch`` equal to the number of envs).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.envs import Compose, TransformedEnv

from iql_torch.core.explore import HeuristicRules
from iql_torch.learn import AlgoConfig, TDLearner, resolve_algos
from iql_torch.train import TrainResult, TrainSettings, make_result, per_env_seeds

from .exploration import Exploration
from .keys import resolve_keys
from .tabular import TabularQ
from .transforms import Backtracking, EpisodeTracking

__all__ = ["TabularLearner", "Pipeline", "make_pipeline", "train_torchrl"]


class TabularLearner:
    """Applies one collected step to the Q-table: TD updates, then reverse sweeps.

    Args:
        q: the :class:`TabularQ` whose table is updated in place.
        configs: one ``AlgoConfig`` per env.
        tables, map_index: the env's ``GridTables`` and map index (``env.problem.tables``,
            ``env.problem.map_index``: legal moves in the sweep).
        exploration: the policy's exploration module (for Expected-SARSA's epsilon).
        backtracking: the env's :class:`Backtracking` transform, if any env sweeps.
        in_keys: the keys read, for the roles :attr:`IN_ROLES` = ``("observation",
            "action", "learning", "reward", "terminated", "truncated", "action_mask")``
            (the last four and the next observation from ``"next"``); default: the role
            names (see :mod:`iql_torch.rl.keys`).

    ``update(td)`` takes what the collector yields, [B] or [B, 1].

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

    def __init__(self, q: TabularQ, configs: Sequence[AlgoConfig], tables, map_index, exploration: Exploration,
                 backtracking: Backtracking | None = None, *, in_keys=None):
        self.q, self.tables, self.map_index = q, tables, map_index
        self.exploration, self.backtracking = exploration, backtracking
        self.in_keys = resolve_keys(self.IN_ROLES, in_keys, "TabularLearner in_keys")
        self._in = dict(zip(self.IN_ROLES, self.in_keys))
        self.learner = TDLearner(configs, 1, q.table.device, record=False)
        if self.learner.any_backtrack and backtracking is None:
            raise ValueError("some configs use backtracking: pass the env's Backtracking transform")

    def update(self, td: TensorDictBase) -> None:
        """Learn from one collected step of every env (TD updates, then any reverse sweeps).

        Example:
            >>> from iql_torch.rl import GridWorldEnv
            >>> pipe = make_pipeline(GridWorldEnv(torch.zeros(1, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 0)), "iql")
            >>> pipe.learner.update(pipe.env.step(pipe.env.reset().set("action", torch.tensor([0]))))
            >>> round(pipe.q.table[0, 0, 0].item(), 4)   # at the goal: TD update -0.1, then the sweep's -0.09
            -0.19
        """
        b, k = self.q.table.shape[0], self._in
        if td.batch_dims == 2:
            if td.shape[1] != 1:
                raise ValueError(
                    f"TabularLearner learns online: collect one step per batch (frames_per_batch={b}), got {tuple(td.shape)}"
                )
            td = td[:, 0]
        if td.shape != (b,):
            raise ValueError(f"expected a batch of {b} transitions, got {tuple(td.shape)}")
        q = self.q.table
        s, a, live = td[k["observation"]], td[k["action"]], td[k["learning"]]
        nxt = td["next"]
        eps = self.exploration.epsilon(td)
        self.learner.apply_pending(q, live, s, a)
        self.learner.observe(
            q, live, s, a, nxt[k["reward"]].reshape(b), nxt[k["observation"]],
            nxt[k["terminated"]].reshape(b), nxt[k["truncated"]].reshape(b), nxt[k["action_mask"]], eps,
        )
        if self.backtracking is not None:
            rows = self.backtracking.pop_ready()
            self.learner.sweep(q, rows, self.tables.legal, self.map_index, memory=self.backtracking.memory)


@dataclass
class Pipeline:
    """The assembled TorchRL pieces (see :func:`make_pipeline`).

    Example:
        >>> from iql_torch.rl import GridWorldEnv
        >>> pipe = make_pipeline(GridWorldEnv(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1)), "iql")
        >>> type(pipe.env).__name__, pipe.backtracking is not None, pipe.q.table.shape
        ('TransformedEnv', True, torch.Size([1, 4, 8]))
    """

    env: TransformedEnv
    policy: TensorDictSequential
    q: TabularQ
    exploration: Exploration
    tracking: EpisodeTracking
    backtracking: Backtracking | None
    learner: TabularLearner
    configs: list[AlgoConfig]
    settings: TrainSettings


def make_pipeline(base_env, algos: "str | AlgoConfig | Sequence[str | AlgoConfig]", settings: TrainSettings | None = None,
                  rules: HeuristicRules | None = None) -> Pipeline:
    """Wrap a ``GridWorldEnv`` with the tracking / backtracking transforms and build the policy.

    Example:
        >>> from iql_torch.rl import GridWorldEnv
        >>> env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=[2])
        >>> pipe = make_pipeline(env, ["cql", "iql"])
        >>> td = pipe.env.rollout(5, pipe.policy, break_when_any_done=False)
        >>> td.shape
        torch.Size([2, 5])
    """
    settings = settings or TrainSettings()
    b = base_env.batch_size[0]
    configs = resolve_algos(algos, b)
    dev = base_env.device
    q = TabularQ.create(configs, base_env.n_cells, base_env.n_actions, device=dev, problem=base_env.problem)
    exploration = Exploration(configs, batch=b, width=base_env.width, n_actions=base_env.n_actions, rules=rules, device=dev)
    tracking = EpisodeTracking.for_env(base_env, settings)
    record = torch.tensor([c.backtracking for c in configs], device=dev)
    transforms = [tracking]
    backtracking = None
    problem = base_env.problem
    if bool(record.any()):
        backtracking = Backtracking(record, int(problem.max_steps.max()))
        transforms.append(backtracking)
    env = TransformedEnv(base_env, Compose(*transforms))
    policy = TensorDictSequential(q, exploration)
    learner = TabularLearner(q, configs, problem.tables, problem.map_index, exploration, backtracking)
    return Pipeline(env, policy, q, exploration, tracking, backtracking, learner, configs, settings)


def train_torchrl(base_env, algos="iql", settings: TrainSettings | None = None, *, seed=0,
                  rules: HeuristicRules | None = None, max_batches: int | None = None,
                  progress: Callable[[float, str], None] | None = None, progress_every: int = 250) -> TrainResult:
    """Train with a TorchRL ``Collector`` until every env has finished.

    Seeds the env first (env b gets ``seed + b``, or pass per-env seeds), then collects
    one step per batch and hands it to the :class:`TabularLearner`. ``progress``, if given,
    is called as ``progress(fraction, text)`` at the start, every ``progress_every``
    batches and at the end (``iql_torch.experiments.ProgressBar`` is one); the fraction is
    the mean over envs of the episode budget used (1 for a finished env).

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
    b = base_env.batch_size[0]
    base_env.set_seeds(per_env_seeds(seed, b, base_env.device))
    pipe = make_pipeline(base_env, algos, settings, rules)
    tracker = pipe.tracking.tracker
    if progress is not None:
        progress(*_progress(tracker))
    start = time.perf_counter()
    # the tabular policy needs no InitTracker or primers: say so, rather than let TorchRL guess
    collector = Collector(pipe.env, pipe.policy, frames_per_batch=b, total_frames=-1,
                          auto_register_policy_transforms=False)
    try:
        for i, td in enumerate(collector):
            pipe.learner.update(td)
            if bool(tracker.finished.all()) or (max_batches is not None and i + 1 >= max_batches):
                break
            if progress is not None and (i + 1) % progress_every == 0:
                progress(*_progress(tracker))
    finally:
        collector.shutdown()
    wall = time.perf_counter() - start
    if progress is not None:
        progress(*_progress(tracker))
    return make_result(pipe.q.table, pipe.configs, tracker, base_env.problem, base_env.state.cell, wall,
                       pipe.settings)


def _progress(tracker) -> tuple[float, str]:
    """(fraction of the episode budget used, mean over envs; a finished env counts 1, text)."""
    e = tracker.max_episodes
    frac = torch.where(tracker.finished, 1.0, (tracker.episode - 1).clamp(0, e).to(torch.float64) / e)
    return float(frac.mean()), (f"runs finished {int(tracker.finished.sum())}/{tracker.finished.numel()}, "
                                f"converged {int(tracker.converged.sum())}")

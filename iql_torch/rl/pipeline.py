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
from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.envs import Compose, TransformedEnv

from iql_torch.learn import AlgoConfig, TDLearner, resolve_algos
from iql_torch.core.explore import HeuristicRules
from iql_torch.train import TrainResult, TrainSettings, make_result
from iql_torch.rl.exploration import Exploration
from iql_torch.rl.tabular import TabularQ
from iql_torch.rl.transforms import Backtracking, EpisodeTracking

__all__ = ["TabularLearner", "Pipeline", "make_pipeline", "train_torchrl"]


class TabularLearner:
    """Applies one collected step to the Q-table: TD updates, then reverse sweeps.

    Args:
        q: the :class:`TabularQ` whose table is updated in place.
        configs: one ``AlgoConfig`` per env.
        tables, map_index: the env's ``GridTables`` and map index (for legal moves in
            the sweep).
        exploration: the policy's exploration module (for Expected-SARSA's epsilon).
        backtracking: the env's :class:`Backtracking` transform, if any env sweeps.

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

    def __init__(self, q: TabularQ, configs: Sequence[AlgoConfig], tables, map_index, exploration: Exploration,
                 backtracking: Backtracking | None = None):
        self.q, self.tables, self.map_index = q, tables, map_index
        self.exploration, self.backtracking = exploration, backtracking
        self.learner = TDLearner(configs, 1, q.table.device, record=False)
        if self.learner.any_backtrack and backtracking is None:
            raise ValueError("some configs use backtracking: pass the env's Backtracking transform")

    def update(self, td: TensorDictBase) -> None:
        b = self.q.table.shape[0]
        if td.batch_dims == 2:
            if td.shape[1] != 1:
                raise ValueError(
                    f"TabularLearner learns online: collect one step per batch (frames_per_batch={b}), got {tuple(td.shape)}"
                )
            td = td[:, 0]
        if td.shape != (b,):
            raise ValueError(f"expected a batch of {b} transitions, got {tuple(td.shape)}")
        q = self.q.table
        s, a, live = td.get("observation"), td.get("action"), td.get("learning")
        nxt = td.get("next")
        eps = self.exploration.epsilon(td)
        self.learner.apply_pending(q, live, s, a)
        self.learner.observe(
            q, live, s, a, nxt.get("reward").reshape(b), nxt.get("observation"), nxt.get("terminated").reshape(b),
            nxt.get("truncated").reshape(b), nxt.get("action_mask"), eps,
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
    q = TabularQ.create(configs, base_env.n_cells, base_env.n_actions, device=dev)
    exploration = Exploration(configs, batch=b, width=base_env.width, n_actions=base_env.n_actions, rules=rules, device=dev)
    tracking = EpisodeTracking.for_env(base_env, settings)
    record = torch.tensor([c.backtracking for c in configs], device=dev)
    transforms = [tracking]
    backtracking = None
    if bool(record.any()):
        backtracking = Backtracking(record, int(base_env.max_steps.max()))
        transforms.append(backtracking)
    env = TransformedEnv(base_env, Compose(*transforms))
    policy = TensorDictSequential(q, exploration)
    learner = TabularLearner(q, configs, base_env.tables, base_env.map_index, exploration, backtracking)
    return Pipeline(env, policy, q, exploration, tracking, backtracking, learner, configs, settings)


def train_torchrl(base_env, algos="iql", settings: TrainSettings | None = None, *, seed=0,
                  rules: HeuristicRules | None = None, max_batches: int | None = None) -> TrainResult:
    """Train with a TorchRL ``Collector`` until every env has finished.

    Seeds the env first (env b gets ``seed + b``, or pass per-env seeds), then collects
    one step per batch and hands it to the :class:`TabularLearner`.

    Example:
        >>> from iql_torch.rl import GridWorldEnv
        >>> env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=[1])
        >>> res = train_torchrl(env, "iql", TrainSettings(max_episodes=200), seed=1)
        >>> res.greedy.moves.tolist()
        [2]
    """
    from torchrl.collectors import Collector

    from iql_torch.train import per_env_seeds

    b = base_env.batch_size[0]
    base_env.set_seeds(per_env_seeds(seed, b, base_env.device))
    pipe = make_pipeline(base_env, algos, settings, rules)
    start = time.perf_counter()
    # the tabular policy needs no InitTracker or primers: say so, rather than let TorchRL guess
    collector = Collector(pipe.env, pipe.policy, frames_per_batch=b, total_frames=-1,
                          auto_register_policy_transforms=False)
    try:
        for i, td in enumerate(collector):
            pipe.learner.update(td)
            if bool(pipe.tracking.tracker.finished.all()) or (max_batches is not None and i + 1 >= max_batches):
                break
    finally:
        collector.shutdown()
    wall = time.perf_counter() - start
    problem = base_env.problem
    return make_result(pipe.q.table, pipe.configs, pipe.tracking.tracker, problem, base_env.cell, wall, pipe.settings)

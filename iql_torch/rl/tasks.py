"""A neural run's task at run time: its env, its held-out evaluation and its random baseline.

:func:`task_run` turns the settings' task (:class:`~iql_torch.train.MapTask` or
:class:`~iql_torch.train.PoolTask`) into a :class:`MapRun` or a :class:`PoolRun`; both answer
the same questions, so :func:`~iql_torch.rl.train_neural` never asks which it has:

* ``height``, ``width`` -- the maps' size;
* ``make_env(batch, max_steps, device)`` -- the training env (env b seeded ``seed + b``);
* ``evaluate(policy)`` -- ``(success, gap)`` of the greedy policy on the held-out set;
* ``random_rate()`` -- a uniformly random policy's success on the same set (4 episodes each);
* ``restore(env, saved)`` / ``env_state(env)`` -- the env's part of a checkpoint.

On a pool the evaluation plays ``n_eval`` held-out draws (env i seeded
``seed + EVAL_SEED_OFFSET + i``, counter 0: never a training draw).

Example:
    >>> from iql_torch.train import NeuralSettings, Evaluation
    >>> run = task_run(NeuralSettings(evaluation=Evaluation(n_eval=4)))
    >>> type(run).__name__, run.height, run.eval_pairs.shape
    ('MapRun', 8, torch.Size([4, 2, 2]))
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType

from iql_torch.train import NeuralSettings
from iql_torch.world import (GridMap, load_map, load_scenarios, load_shipped, parse_pool, shipped_path,
                             shortest_path_lengths, split_pairs)

from .env import EnvState, GridWorldEnv
from .evaluation import (EVAL_SEED_OFFSET, evaluate_greedy, evaluate_pool_greedy, pool_optimum, random_policy,
                         random_success_rate)
from .pool_env import MapPoolEnv

__all__ = ["task_run", "MapRun", "PoolRun", "make_pairs", "fixed_goal_pairs", "load_grid"]


def load_grid(name: str) -> GridMap:
    """A shipped map name or a ``.map`` file, as a :class:`~iql_torch.world.GridMap` (ValueError naming it).

    Example:
        >>> load_grid("empty-8-8").width
        8
    """
    p = Path(name)
    if p.suffix == ".map" and p.is_file():
        return load_map(p)
    try:
        return load_shipped(name)[0]
    except FileNotFoundError as e:
        raise ValueError(f"MapTask.map: {name!r} is neither a .map file nor a shipped map ({e})") from None


def _rules(s: NeuralSettings) -> dict:
    return dict(n_actions=s.collection.n_actions, corner_cutting=s.collection.corner_cutting)


def make_pairs(settings: NeuralSettings, grid: GridMap) -> tuple[torch.Tensor | None, torch.Tensor]:
    """(train, held-out) (start, goal) pairs [., 2, 2] of (x, y) of a :class:`~iql_torch.train.MapTask`
    (train None for the fixed-goal task: its starts are drawn at each reset).

    Example:
        >>> from iql_torch.train import Evaluation
        >>> s = NeuralSettings(evaluation=Evaluation(n_eval=10))
        >>> train, held_out = make_pairs(s, load_grid("empty-8-8"))
        >>> train.shape[0] + held_out.shape[0], held_out.shape    # 64 cells: 64 * 63 pairs
        (4032, torch.Size([10, 2, 2]))
    """
    t, n_eval = settings.task, settings.evaluation.n_eval
    if t.goal is not None:
        return None, fixed_goal_pairs(settings, grid)
    if t.scen is None:
        return split_pairs(grid, n_eval, t.pairs_seed, n_train=t.n_train, **_rules(settings))
    path = Path(t.scen) if Path(t.scen).is_file() else shipped_path(t.scen)
    rows = load_scenarios(path, grid)
    pairs = torch.tensor([[sc.start, sc.goal] for sc in rows if sc.start != sc.goal], dtype=torch.int64)
    need = n_eval + (t.n_train or 1)
    if pairs.shape[0] < need:
        raise ValueError(f"MapTask.scen: {path.name} has {pairs.shape[0]} usable pairs, fewer than n_eval + "
                         f"n_train = {need}")
    pairs = pairs[torch.randperm(pairs.shape[0], generator=torch.Generator().manual_seed(t.pairs_seed))]
    end = None if t.n_train is None else n_eval + t.n_train
    return pairs[n_eval:end], pairs[:n_eval]


def fixed_goal_pairs(settings: NeuralSettings, grid: GridMap) -> torch.Tensor:
    """The evaluation pairs [E, 2, 2] of the fixed-goal task (``task.goal``): ``task.start`` alone
    when given, else ``n_eval`` of the starts that reach the goal (all when fewer), drawn with
    ``pairs_seed``, in cell order.

    Example:
        >>> from iql_torch.train import MapTask, Evaluation
        >>> s = NeuralSettings(task=MapTask(goal=(7, 7)), evaluation=Evaluation(n_eval=3))
        >>> fixed_goal_pairs(s, load_grid("empty-8-8")).tolist()
        [[[1, 4], [7, 7]], [[5, 6], [7, 7]], [[6, 7], [7, 7]]]
        >>> fixed_goal_pairs(NeuralSettings(task=MapTask(goal=(7, 7), start=(0, 0))), load_grid("empty-8-8")).tolist()
        [[[0, 0], [7, 7]]]
    """
    t, goal = settings.task, tuple(settings.task.goal)
    if t.start is not None:
        return torch.tensor([[t.start, goal]], dtype=torch.int64)
    w = grid.width
    free = grid.free.flatten().nonzero().flatten().tolist()
    cells = [(c % w, c // w) for c in free if (c % w, c // w) != goal]
    if not cells or not 0 <= goal[0] < w or not 0 <= goal[1] < grid.height or (goal[1] * w + goal[0]) not in free:
        raise ValueError(f"MapTask.goal {goal} is not a free cell of {t.map} ({w}x{grid.height})")
    rules = _rules(settings)
    lengths = shortest_path_lengths(grid, cells, [goal] * len(cells), diagonal=rules["n_actions"] == 8,
                                    corner_cutting=rules["corner_cutting"])
    starts = [c for c, d in zip(cells, lengths.tolist()) if math.isfinite(d)]
    if not starts:
        raise ValueError(f"MapTask.goal {goal}: no cell of {t.map} reaches it")
    order = torch.randperm(len(starts), generator=torch.Generator().manual_seed(t.pairs_seed))
    return torch.tensor([[starts[i], goal] for i in sorted(order[:settings.evaluation.n_eval].tolist())],
                        dtype=torch.int64)


class MapRun:
    """A :class:`~iql_torch.train.MapTask` at run time: one map, its training pairs (or fixed goal)
    and held-out pairs.

    Example:
        >>> run = MapRun(NeuralSettings())
        >>> run.train_pairs.shape[0] + run.eval_pairs.shape[0]
        4032
    """

    def __init__(self, settings: NeuralSettings):
        self.s = settings
        self.grid = load_grid(settings.task.map)
        self.train_pairs, self.eval_pairs = make_pairs(settings, self.grid)
        self.height, self.width = self.grid.height, self.grid.width

    def make_env(self, batch: int, max_steps: int, device) -> GridWorldEnv:
        """The training env: a pair per episode, or every episode to the fixed goal."""
        t = self.s.task
        task = dict(pairs=self.train_pairs) if t.goal is None else dict(starts=t.start, goals=t.goal)
        return GridWorldEnv(self.grid, **task, batch_size=batch, max_steps=max_steps, seed=self.s.seed, device=device,
                            **_rules(self.s))

    def prepare_eval(self, max_steps: int, device) -> None:
        """Fix the evaluation's step cap and device; the held-out pairs' optimum lengths."""
        self.eval_steps, self.device = max_steps, device
        rules = _rules(self.s)
        self.optimum = shortest_path_lengths(self.grid, self.eval_pairs[:, 0], self.eval_pairs[:, 1],
                                             diagonal=rules["n_actions"] == 8, corner_cutting=rules["corner_cutting"])

    def evaluate(self, policy) -> tuple[float, float]:
        """``(success, gap)`` of ``policy`` on the held-out pairs."""
        ev = evaluate_greedy(self.grid, self.eval_pairs, policy, max_steps=self.eval_steps, device=self.device,
                             optimum=self.optimum, **_rules(self.s))
        return ev.success, ev.gap

    def random_rate(self) -> float:
        """A uniformly random policy's success on the held-out pairs (4 episodes each)."""
        return random_success_rate(self.grid, self.eval_pairs, max_steps=self.eval_steps, seed=self.s.seed, repeats=4,
                                   **_rules(self.s))

    def restore(self, env, saved: dict) -> None:
        """Put a checkpoint's env state back."""
        env.restore(EnvState(**saved["env_state"]), saved["moved"])

    def env_state(self, env) -> dict:
        """The env's part of a checkpoint beyond its state (none on a map)."""
        return {"map_counter": None}


class PoolRun:
    """A :class:`~iql_torch.train.PoolTask` at run time: the pool and its held-out draws.

    Example:
        >>> from iql_torch.train import PoolTask, ConvNet
        >>> PoolRun(NeuralSettings(task=PoolTask("random:6x6:0.2"), net=ConvNet())).width
        6
    """

    def __init__(self, settings: NeuralSettings):
        self.s = settings
        self.pool = parse_pool(settings.task.spec, **_rules(settings))
        self.height, self.width = self.pool.height, self.pool.width
        self.eval_seed = settings.seed + EVAL_SEED_OFFSET

    def make_env(self, batch: int, max_steps: int, device) -> MapPoolEnv:
        """The training env: every reset draws a map, start and goal."""
        return MapPoolEnv(self.pool, batch_size=batch, max_steps=max_steps, seed=self.s.seed, device=device)

    def prepare_eval(self, max_steps: int, device) -> None:
        """Fix the evaluation's step cap and device; the held-out draws' optimum lengths."""
        self.eval_steps, self.device = max_steps, device
        self.optimum = pool_optimum(self.pool, episodes=self.s.evaluation.n_eval, seed=self.eval_seed)

    def evaluate(self, policy) -> tuple[float, float]:
        """``(success, gap)`` of ``policy`` on the held-out draws."""
        ev = evaluate_pool_greedy(self.pool, policy, episodes=self.s.evaluation.n_eval, seed=self.eval_seed,
                                  max_steps=self.eval_steps, device=self.device, optimum=self.optimum)
        return ev.success, ev.gap

    def random_rate(self) -> float:
        """A uniformly random policy's success on the held-out draws (4 episodes each)."""
        n = self.s.evaluation.n_eval
        seeds = (self.eval_seed + torch.arange(n)).repeat(4)
        return evaluate_pool_greedy(self.pool, random_policy(self.s.seed), episodes=4 * n, seed=seeds,
                                    max_steps=self.eval_steps, device=self.device, optimum=self.optimum.repeat(4),
                                    exploration_type=ExplorationType.RANDOM).success

    def restore(self, env, saved: dict) -> None:
        """Put a checkpoint's env state (and each env's map counter) back."""
        env.restore(EnvState(**saved["env_state"]), saved["moved"], map_counter=saved["map_counter"])

    def env_state(self, env) -> dict:
        """Each env's map counter (its map is redrawn from it on resume)."""
        return {"map_counter": env.map_counter.clone()}


_RUNS = {"map": MapRun, "pool": PoolRun}


def task_run(settings: NeuralSettings) -> MapRun | PoolRun:
    """The run-time task of ``settings.task`` (see the module docstring).

    Example:
        >>> from iql_torch.train import PoolTask, VINNet
        >>> type(task_run(NeuralSettings(task=PoolTask("random:6x6:0.2"), net=VINNet(k=2)))).__name__
        'PoolRun'
    """
    return _RUNS[settings.task.kind](settings)

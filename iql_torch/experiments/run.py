"""One reproduction: build the batch, train it, and gather its records and summaries.

:func:`prepare` builds ONE :class:`~iql_torch.world.GridProblem` of ``seeds x algorithms``
envs (seed ``base + i`` for run i of every algorithm, so runs are paired), :func:`finish`
gathers a trained batch's records, and :func:`run_reproduction` is the two around
:func:`~iql_torch.train.train_tabular`. The numbers are identical however the batch is split
(``chunks``) and on either backend; an algorithm's wall time per run is amortized over the
batch unless its runs had sub-batches of their own.

Example:
    >>> import torch
    >>> from iql_torch.world import GridMap
    >>> s = ReproduceSettings(map=GridMap(torch.zeros(5, 5, dtype=torch.bool), name="open-5"),
    ...                       start=(0, 0), goal=(4, 4), seeds=2, episodes=200, algos=("cql", "iql"))
    >>> rep = run_reproduction(s)
    >>> [row["algo"] for row in rep.summary], rep.optimum["moves"]
    (['cql', 'iql'], 4)
    >>> [r["seed"] for r in rep.runs if r["algo"] == "iql"]
    [0, 1]
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

from iql_torch.learn import ABLATIONS, ALGOS, AlgoConfig, resolve_algos
from iql_torch.train import TrainResult, TrainSettings, check_run_size, train_tabular
from iql_torch.world import GridProblem

from .inputs import endpoints, map_digest, optimum, resolve_map
from .records import run_records, summarise
from .settings import DEFAULT_ALPHA, LEARNER_OPTIONS, ReproduceSettings, dataclass_defaults

__all__ = ["algo_configs", "Reproduction", "Prepared", "prepare", "finish", "run_reproduction"]

_ALGO = ALGOS["cql"]  # the shipped configs' gamma and q_init
_REP_DEFAULTS = dataclass_defaults(ReproduceSettings)


def algo_configs(names: Iterable[str], alpha: float = DEFAULT_ALPHA, gamma: float = _ALGO.gamma,
                 q_init: "float | str" = _ALGO.q_init, **options) -> list[AlgoConfig]:
    """The named configs with the run's hyperparameters applied.

    ``alpha`` replaces the default learning rate; a config with a different one (the
    ``cql-2x-alpha`` control) keeps its ratio, so it always learns twice as fast as CQL.
    ``options``: further :class:`~iql_torch.learn.AlgoConfig` fields set on every config
    (:data:`~iql_torch.experiments.LEARNER_OPTIONS`: ``shaping``, ``trace_lambda``, ...).
    One config object per distinct name (the learners build per-env tensors per object).

    Example:
        >>> [c.alpha for c in algo_configs(["cql", "cql-2x-alpha"], alpha=0.05)]
        [0.05, 0.1]
        >>> algo_configs(["iql"], planning_steps=4)[0].planning_steps
        4
    """
    out = []
    made: dict = {}
    for c in resolve_algos(list(names), len(list(names))):
        if id(c) not in made:
            a = min(1.0, alpha * (c.alpha / DEFAULT_ALPHA))
            made[id(c)] = c.replace(alpha=a, gamma=gamma, q_init=q_init, **options)
        out.append(made[id(c)])
    return out


@dataclass
class Reproduction:
    """Everything a reproduction produced.

    Attributes:
        settings: the :class:`ReproduceSettings`.
        grid_map, start, goal, map_source: the problem.
        optimum: the planner's shortest path (:func:`optimum`).
        result: the :class:`~iql_torch.train.TrainResult` (Q-tables, metrics, histories, wall times).
        seeds: per-env seeds.
        runs: :func:`run_records` output, one per env (algorithm-major).
        summary: :func:`summarise` output for the main algorithms, ``ablation_summary``
            for the ablations (empty without them).
        timing: ``batch_wall_s`` (training, all envs), ``per_run_amortized_s`` (that / B),
            ``per_algo_s`` (per algorithm: its own sub-batches' time / its runs, or None
            where its runs shared a sub-batch with other algorithms' -- by default the
            whole batch is one run, so it is None whenever there are two or more
            algorithms), ``sub_batches`` (1: one batched run) and ``total_s`` (with setup
            and rollouts).

    Example:
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> rep.timing["sub_batches"], rep.timing["per_algo_s"]
        (1, {'cql': None, 'sarsa': None, 'iql': None})
        >>> seconds, basis = rep.time_per_run("iql")
        >>> seconds == rep.timing["per_run_amortized_s"], basis
        (True, 'batch')
    """

    settings: ReproduceSettings
    grid_map: object
    start: tuple
    goal: tuple
    map_source: str
    optimum: dict
    result: TrainResult
    seeds: list
    runs: list
    summary: list
    ablation_summary: list
    timing: dict
    max_steps: int = 0

    def time_per_run(self, algo: str) -> tuple[float, str]:
        """``(seconds, basis)``: ``algo``'s time per run and what it is.

        ``basis`` is ``"algorithm"`` when its runs had sub-batches of their own (their
        time / its runs), else ``"batch"`` (the batch time / all runs: amortized).

        Example:
            >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, chunks=3))
            >>> native = rep.result.backend == "native"  # the torch backend ignores chunks
            >>> rep.time_per_run("cql")[1] == ("algorithm" if native else "batch")
            True
        """
        own = self.timing["per_algo_s"].get(algo)
        return (own, "algorithm") if own is not None else (self.timing["per_run_amortized_s"], "batch")


@dataclass
class Prepared:
    """A reproduction's batch, built but not trained (see :func:`prepare`).

    Env ``a * seeds + i`` runs algorithm ``names[a]`` with seed ``settings.seed + i``;
    ``groups[a]`` lists algorithm ``a``'s envs.

    Example:
        >>> p = prepare(ReproduceSettings(map="empty-8-8", seeds=2, algos=("cql", "iql")))
        >>> p.groups, p.start, p.goal
        ([[0, 1], [2, 3]], (0, 0), (1, 0))
    """

    settings: ReproduceSettings
    grid_map: object
    scenarios: list
    map_source: str
    start: tuple
    goal: tuple
    names: list
    configs: list
    seeds: list
    problem: GridProblem
    optimum: dict
    train_settings: TrainSettings
    groups: list
    t_start: float = field(default_factory=time.perf_counter)

    def run_config(self) -> dict:
        """The settings that determine the numbers (for checkpoints): no device, backend, chunks, capture.

        Example:
            >>> c = prepare(ReproduceSettings(map="empty-8-8", seeds=2, algos=("iql",))).run_config()
            >>> "backend" in c, c["start"], c["goal"], c["max_steps"]
            (False, [0, 0], [1, 0], 256)
        """
        d = self.settings.as_dict()
        # a time limit may change on resume (it does not fix the numbers of the steps taken)
        for k in ("device", "backend", "chunks", "capture", "time_limit"):
            d.pop(k, None)
        for k in (*LEARNER_OPTIONS, "max_env_steps"):  # at their defaults: as in checkpoints that predate them
            if d.get(k) == _REP_DEFAULTS[k]:
                d.pop(k)
        d.update(map_sha256_16=map_digest(self.grid_map), start=list(self.start), goal=list(self.goal),
                 max_steps=int(self.problem.max_steps.max()))
        return d


def prepare(settings: ReproduceSettings) -> Prepared:
    """Resolve the map and endpoints, build the one batched problem and the planner optimum.

    Example:
        >>> p = prepare(ReproduceSettings(map="empty-8-8", seeds=2, algos=("cql", "iql")))
        >>> p.problem.batch, p.names, p.seeds
        (4, ['cql', 'iql'], [0, 1, 0, 1])
    """
    grid_map, scen, source = resolve_map(settings.map)
    start, goal = endpoints(grid_map, scen, settings.start, settings.goal)
    names = settings.algo_names()
    n = settings.seeds
    ts = TrainSettings(max_episodes=settings.episodes, repeat=settings.repeat, max_env_steps=settings.max_env_steps,
                       time_limit=settings.time_limit)
    cap = settings.max_steps or 4 * grid_map.height * grid_map.width
    distinct = algo_configs(names, settings.alpha, settings.gamma, settings.q_init, **settings.learner_options())
    check_run_size(n * len(names), grid_map.height * grid_map.width, 8, cap, ts, distinct)  # before any per-env list
    cfgs = algo_configs([a for a in names for _ in range(n)], settings.alpha, settings.gamma, settings.q_init,
                        **settings.learner_options())
    seeds = [settings.seed + i for _ in names for i in range(n)]
    problem = GridProblem.build(
        grid_map, starts=start, goals=goal, batch_size=len(cfgs), reward=settings.reward,
        max_steps=settings.max_steps, device=settings.device,
    )
    opt = optimum(grid_map, start, goal)
    groups = [list(range(k * n, (k + 1) * n)) for k in range(len(names))]
    return Prepared(settings, grid_map, scen, source, start, goal, names, cfgs, seeds, problem, opt, ts, groups)


def finish(prep: Prepared, result: TrainResult) -> Reproduction:
    """Per-run records, per-algorithm summaries and timings of a trained batch.

    Example:
        >>> prep = prepare(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("iql",)))
        >>> result = train_tabular(prep.problem, prep.configs, prep.train_settings, seed=prep.seeds, backend="torch")
        >>> rep = finish(prep, result)
        >>> rep.summary[0]["algo"], rep.summary[0]["runs"], rep.time_per_run("iql")[1]
        ('iql', 2, 'algorithm')
    """
    runs = run_records(result, prep.seeds, prep.grid_map.width, prep.optimum["octile"])
    main = [a for a in prep.names if a not in ABLATIONS]
    abl = [a for a in prep.names if a in ABLATIONS]
    timing = {
        "batch_wall_s": result.wall_time,
        "per_run_amortized_s": result.wall_time / len(prep.configs),
        "per_algo_s": {a: result.own_wall_per_env(g) for a, g in zip(prep.names, prep.groups)},
        "total_s": time.perf_counter() - prep.t_start,
        "sub_batches": len(result.chunk_times),
    }
    return Reproduction(prep.settings, prep.grid_map, prep.start, prep.goal, prep.map_source, prep.optimum, result,
                        prep.seeds, runs, summarise(runs, main), summarise(runs, abl), timing,
                        int(prep.problem.max_steps.max()))


def run_reproduction(settings: ReproduceSettings, progress: "Callable[[float, str], None] | None" = None) -> Reproduction:
    """Build the batch (seeds x algorithms envs, see :func:`prepare`), train it, and summarise.

    The batch is one batched run (``settings.chunks`` 1) or ``chunks`` sub-batches on the
    native backend (see :class:`ReproduceSettings`); ``progress(fraction, text)`` is
    called now and then.

    Example:
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> len(rep.runs), [s["algo"] for s in rep.summary], rep.optimum["moves"]
        (6, ['cql', 'sarsa', 'iql'], 1)
    """
    prep = prepare(settings)
    groups, per_group = _chunking(prep.groups, settings.chunks)
    capture = None if settings.capture == "none" else settings.capture  # "none": the command line's spelling
    result = train_tabular(prep.problem, prep.configs, prep.train_settings, seed=prep.seeds, backend=settings.backend,
                           progress=progress, groups=groups, chunks=per_group, capture=capture)
    return finish(prep, result)


def _chunking(groups: list, chunks: int) -> tuple[list | None, int]:
    """``(groups, chunks per group)`` for :func:`~iql_torch.train.train_tabular` from a total sub-batch count.

    1: one batch; a multiple of the number of algorithms: each algorithm's runs split
    evenly; anything else: contiguous parts of the whole batch.
    """
    if chunks <= 1:
        return None, 1
    if chunks % len(groups) == 0:
        return groups, chunks // len(groups)
    return None, chunks

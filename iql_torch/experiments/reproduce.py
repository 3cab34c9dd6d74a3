"""Reproduce the paper's Table I and Figs. 2-5 in one batched run.

``iql-torch reproduce`` (see :mod:`iql_torch.cli`) is a thin shell over this module:

* :class:`ReproduceSettings` -- every setting of a reproduction (map, seeds, algorithms,
  hyperparameters, backend);
* :func:`run_reproduction` -- builds ONE :class:`~iql_torch.world.problem.GridProblem` of
  ``seeds x algorithms`` envs (seed ``base + i`` for run i of every algorithm, so runs
  are paired across algorithms), trains it with :func:`train_batch`, and returns a
  :class:`Reproduction` with every per-run number and the per-algorithm summaries;
* :func:`write_outputs` -- ``table1.md`` / ``table1.csv`` (and ``ablations.md`` /
  ``.csv``), ``results.json``, ``config.toml``, ``history.npz`` and the figures
  ``fig2_paths.png`` and ``fig3_5_steps.png``.

:func:`train_batch` is the one place that picks the backend. By default the whole batch
is ONE batched run on every backend: one lockstep :class:`~iql_torch.train.FusedTrainer`
on torch, one native call on the native backend. The native trainer trains each env to
completion in a compiled loop and takes no progress callbacks, so its progress shows only
the start and the end, unless ``chunks`` (``--chunks K``) asks for K sub-batches run one
after another. Envs are independent (each env's random stream is keyed by its own seed
and step counter), so the numbers are identical however the batch is split, on either
backend. Each algorithm's own wall time is known only when its runs had sub-batches of
their own; otherwise the reported time per run is the batch time / the runs (amortized).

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

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

import torch

from iql_torch.learn import ABLATIONS, ALGOS, AlgoConfig, greedy_paths, resolve_algos
from iql_torch.experiments.configfile import write_toml
from iql_torch.world import GridProblem
from iql_torch.train import BatchRun, FusedTrainer, TrainResult, TrainSettings, capture_kwargs, per_env_seeds, resolve_backend, train_batch

__all__ = [
    "PAPER_TABLE1",
    "DEFAULT_ALPHA",
    "ReproduceSettings",
    "Reproduction",
    "ProgressBar",
    "resolve_map",
    "algo_configs",
    "optimum",
    "run_records",
    "summarise",
    "prepare",
    "finish",
    "run_reproduction",
    "write_outputs",
    "format_table",
    "environment_info",
]

#: the paper's Table I (its own 25x25 map, Python 3.6, one run after another)
PAPER_TABLE1 = {
    "cql": {"final_path": 21.5, "episodes": 1654, "time_s": 545.2},
    "sarsa": {"final_path": 23.2, "episodes": None, "time_s": 1532.0},  # "failed"
    "iql": {"final_path": 21.4, "episodes": 650, "time_s": 205.3},
}

#: the learning rate the shipped configs use; ``--alpha`` rescales every config by alpha / this
DEFAULT_ALPHA = ALGOS["cql"].alpha
#: the paper's three algorithms, the default of ``--algos``
MAIN_ALGOS = ("cql", "sarsa", "iql")


# ----------------------------------------------------------------------------- settings
@dataclass
class ReproduceSettings:
    """Every setting of one reproduction run (the CLI's options, less output and verbosity).

    Attributes:
        map: a shipped map name (``"paper-25-25"``), a path to a ``.map`` / ASCII file,
            or a :class:`~iql_torch.world.maps.GridMap`.
        start, goal: ``(x, y)``; default: the first row of the map's ``.scen`` file.
        seeds: runs per algorithm; run i of every algorithm uses seed ``seed + i``.
        seed: the base seed.
        algos: algorithm names (``cql``, ``sarsa``, ``iql`` or an ablation name).
        ablations: also run the four :data:`~iql_torch.learn.agent.ABLATIONS` in the same batch.
        episodes: the episode budget per run (the paper: 3000).
        repeat: the stop rule: this many identical successful paths in a row (the paper: 10).
        alpha: learning rate. Configs whose own alpha differs from the default (the
            ``cql-2x-alpha`` ablation) keep their ratio to it.
        gamma, q_init: discount and initial Q value of every algorithm.
        reward: ``"octile"`` or ``"paper"`` (see :class:`~iql_torch.core.grid.RewardConfig`).
        max_steps: the step cap per episode (None: 4 * H * W).
        device: torch device of the batch.
        backend: ``"auto"``, ``"torch"`` or ``"native"`` (see :func:`train_batch`).
        chunks: native backend: train the batch as this many sub-batches, one after
            another (1, the default: one native call for the whole batch). A multiple of
            the number of algorithms splits each algorithm's runs evenly, which also
            measures each algorithm's own wall time; other values cut the batch into
            contiguous parts. The numbers do not depend on it; the torch backend ignores it.
        capture: ``"none"``, ``"cuda-graph"`` or ``"compile"``: the torch backend runs
            sync-free blocks of 8 steps captured (see
            :class:`~iql_torch.train.FusedTrainer`); same numbers. Anything but
            ``"none"`` selects the torch backend under ``backend="auto"``.

    Example:
        >>> ReproduceSettings(seeds=3, ablations=True).algo_names()
        ['cql', 'sarsa', 'iql', 'iql-no-backtracking', 'iql-no-heuristic', 'iql-cql-epsilon', 'cql-2x-alpha']
    """

    map: object = "paper-25-25"
    start: tuple[int, int] | None = None
    goal: tuple[int, int] | None = None
    seeds: int = 30
    seed: int = 0
    algos: Sequence[str] = MAIN_ALGOS
    ablations: bool = False
    episodes: int = 3000
    repeat: int = 10
    alpha: float = DEFAULT_ALPHA
    gamma: float = 0.99
    q_init: float = 0.0
    reward: str = "octile"
    max_steps: int | None = None
    device: str = "cpu"
    backend: str = "auto"
    chunks: int = 1
    capture: str = "none"

    def __post_init__(self):
        self.algos = tuple(self.algos)
        if self.seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {self.seeds}")
        if self.episodes < 1 or self.repeat < 1:
            raise ValueError(f"episodes and repeat must be >= 1, got {self.episodes}, {self.repeat}")
        if not self.algos:
            raise ValueError("give at least one algorithm")
        if self.backend not in ("auto", "torch", "native"):
            raise ValueError(f"backend must be auto, torch or native, got {self.backend!r}")
        if self.chunks < 1:
            raise ValueError(f"chunks must be >= 1, got {self.chunks}")
        capture_kwargs(self.capture, self.backend)  # validates
        known = {**ALGOS, **ABLATIONS}
        for a in self.algo_names():
            if a not in known:
                raise ValueError(f"unknown algorithm {a!r}; choose from {', '.join(known)}")
        if len(set(self.algo_names())) != len(self.algo_names()):
            raise ValueError(f"an algorithm is listed twice: {', '.join(self.algo_names())}")

    def algo_names(self) -> list[str]:
        """The batch's algorithms in order (``algos`` then, with ``ablations``, the ablations).

        Example:
            >>> ReproduceSettings(algos=("iql", "cql")).algo_names()
            ['iql', 'cql']
        """
        names = list(self.algos)
        if self.ablations:
            names += [a for a in ABLATIONS if a not in names]
        return names

    def as_dict(self) -> dict:
        """Plain, JSON/TOML-friendly values (the map by name or path).

        Example:
            >>> d = ReproduceSettings(map="empty-8-8", start=(0, 0), goal=(3, 2)).as_dict()
            >>> d["map"], d["start"], d["algos"]
            ('empty-8-8', [0, 0], ['cql', 'sarsa', 'iql'])
        """
        d = dataclasses.asdict(self)
        d["map"] = getattr(self.map, "name", None) if not isinstance(self.map, (str, os.PathLike)) else os.fspath(self.map)
        d["algos"] = list(self.algos)
        for k in ("start", "goal"):
            d[k] = None if d[k] is None else list(d[k])
        return d


# ----------------------------------------------------------------------------- maps
def _scen_beside(path: Path) -> Path | None:
    from iql_torch.world import scenario_file_beside  # the one rule for which .scen goes with a map

    return scenario_file_beside(path)


def _marker_scenario(path: Path, grid_map):
    """A one-row scenario from an ASCII map's ``S`` and ``G`` markers, or None.

    None for a Moving AI file, and for an ASCII file without both markers.
    """
    from iql_torch.world import Scenario, load_ascii
    from iql_torch.world import shortest_path_lengths

    text = path.read_text(encoding="utf-8", errors="replace")
    first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    if first.lower().startswith("type"):  # a Moving AI header: load_map read it as one
        return None
    _, start, goal = load_ascii(path)
    if start is None or goal is None:
        return None
    length = float(shortest_path_lengths(grid_map, [start], [goal])[0])
    return Scenario(0, path.name, grid_map.width, grid_map.height, start, goal, length)


def resolve_map(spec) -> tuple[object, list, str]:
    """``(grid_map, scenarios, source)`` for a shipped name, a map file path or a GridMap.

    A path's scenarios come from the ``.scen`` file beside it (see
    :func:`~iql_torch.world.maps.scenario_file_beside`). An ASCII map with no ``.scen`` beside
    it but with ``S`` and ``G`` markers gets one scenario row from them (its
    ``optimal_length`` from the planner); otherwise the scenarios are ``[]``.

    Raises:
        FileNotFoundError: neither a shipped name nor an existing file.
        MapFormatError: a malformed map or scenario file.

    Example:
        >>> m, scen, src = resolve_map("paper-25-25")
        >>> (m.width, m.height, scen[0].start, src)
        (25, 25, (2, 2), 'shipped:paper-25-25')
        >>> import tempfile
        >>> f = Path(tempfile.mkdtemp()) / "tiny.txt"
        >>> _ = f.write_text("S..\\n.#.\\n..G\\n")
        >>> m, scen, _ = resolve_map(f)
        >>> scen[0].start, scen[0].goal, round(scen[0].optimal_length, 3)
        ((0, 0), (2, 2), 4.0)
    """
    from iql_torch.world import GridMap, load_map, load_scenarios, load_shipped, shipped_names

    if isinstance(spec, GridMap):
        return spec, [], f"GridMap:{spec.name}"
    s = os.fspath(spec)
    p = Path(s)
    looks_like_path = p.suffix in (".map", ".txt", ".ascii") or os.sep in s or "/" in s
    if p.is_file():
        grid_map = load_map(p)
        scen = _scen_beside(p)
        if scen is not None:
            return grid_map, load_scenarios(scen, grid_map), str(p)
        marked = _marker_scenario(p, grid_map)
        return grid_map, ([] if marked is None else [marked]), str(p)
    if not looks_like_path:
        try:
            grid_map, scen = load_shipped(s)
            return grid_map, scen, f"shipped:{s}"
        except FileNotFoundError:
            pass
    raise FileNotFoundError(
        f"map {s!r} is neither an existing file nor a shipped map (shipped: "
        f"{', '.join(n for n in shipped_names() if not n.endswith('.scen'))})"
    )


def resolve_scen(scen) -> Path:
    """The path of a scenario file given as a path or a shipped file name.

    Raises:
        FileNotFoundError: neither an existing file nor a shipped scenario file.

    Example:
        >>> resolve_scen("empty-8-8-even-1.scen").name
        'empty-8-8-even-1.scen'
    """
    from iql_torch.world import shipped_path

    p = Path(scen)
    if p.is_file():
        return p
    try:
        return shipped_path(str(scen))
    except FileNotFoundError:
        raise FileNotFoundError(f"no scenario file {scen}") from None


def map_spec_for_scen(scen_path: Path) -> str:
    """The map a scenario file is for: the file its first row names, beside it, else that map's shipped name.

    Raises:
        ValueError: the scenario file has no rows.

    Example:
        >>> Path(map_spec_for_scen(resolve_scen("empty-8-8-even-1.scen"))).name
        'empty-8-8.map'
    """
    from iql_torch.world import load_scenarios

    rows = load_scenarios(scen_path)
    if not rows:
        raise ValueError(f"{scen_path}: no scenario rows")
    cand = scen_path.with_name(Path(rows[0].map_name.replace("\\", "/")).name)
    return str(cand) if cand.is_file() else rows[0].map_stem


def map_digest(grid_map) -> str:
    """A short SHA-256 of a map's obstacle grid (to tell maps apart in checkpoints and results).

    Example:
        >>> import torch
        >>> from iql_torch.world import GridMap
        >>> len(map_digest(GridMap(torch.zeros(2, 3, dtype=torch.bool))))
        16
    """
    obs = grid_map.obstacles.to(torch.uint8).numpy()
    h = hashlib.sha256(f"{obs.shape[0]}x{obs.shape[1]}:".encode() + obs.tobytes())
    return h.hexdigest()[:16]


def endpoints(grid_map, scenarios, start=None, goal=None) -> tuple[tuple[int, int], tuple[int, int]]:
    """Start and goal: the given ones, else the first scenario row's.

    Example:
        >>> from iql_torch.world import load_shipped
        >>> endpoints(*load_shipped("paper-25-25"))
        ((2, 2), (17, 17))
        >>> endpoints(*load_shipped("paper-25-25"), start=(0, 0), goal=(3, 2))
        ((0, 0), (3, 2))
    """
    if (start is None) != (goal is None):
        raise ValueError("give both --start and --goal, or neither (to use the map's first scenario row)")
    if start is None:
        if not scenarios:
            raise ValueError(f"map {grid_map.name!r} has no scenario (no .scen file beside it, and no S and G "
                             "markers if it is an ASCII map): give --start X,Y and --goal X,Y")
        return tuple(scenarios[0].start), tuple(scenarios[0].goal)
    return tuple(int(v) for v in start), tuple(int(v) for v in goal)


def optimum(grid_map, start, goal) -> dict:
    """The exact octile shortest path (no corner cutting) from the planner.

    Returns ``{"octile", "moves", "path"}`` (path as ``[[x, y], ...]``).

    Example:
        >>> import torch
        >>> from iql_torch.world import GridMap
        >>> o = optimum(GridMap(torch.zeros(3, 3, dtype=torch.bool)), (0, 0), (2, 1))
        >>> round(o["octile"], 4), o["moves"]
        (2.4142, 2)
    """
    from iql_torch.world import path_length, shortest_path

    path = shortest_path(grid_map, tuple(start), tuple(goal))
    if path is None:
        raise ValueError(f"goal {tuple(goal)} is unreachable from start {tuple(start)}")
    path = [tuple(int(v) for v in c) for c in path]
    return {"octile": float(path_length(path)), "moves": len(path) - 1, "path": [list(c) for c in path]}


# ----------------------------------------------------------------------------- algorithms
def algo_configs(names: Iterable[str], alpha: float = DEFAULT_ALPHA, gamma: float = 0.99,
                 q_init: float = 0.0) -> list[AlgoConfig]:
    """The named configs with the run's hyperparameters applied.

    ``alpha`` replaces the default learning rate; a config with a different one (the
    ``cql-2x-alpha`` control) keeps its ratio, so it always learns twice as fast as CQL.

    Example:
        >>> [c.alpha for c in algo_configs(["cql", "cql-2x-alpha"], alpha=0.05)]
        [0.05, 0.1]
    """
    out = []
    for c in resolve_algos(list(names), len(list(names))):
        a = min(1.0, alpha * (c.alpha / DEFAULT_ALPHA))
        out.append(c.replace(alpha=a, gamma=gamma, q_init=q_init))
    return out


# ----------------------------------------------------------------------------- progress
class ProgressBar:
    """A plain-text progress bar on stderr (no dependency).

    On a terminal it redraws one line; otherwise (a log file, a pipe) it prints at most
    ``lines`` lines in all (at evenly spaced fractions). ``quiet`` prints nothing.

    Example:
        >>> import io
        >>> out = io.StringIO()
        >>> bar = ProgressBar("demo", stream=out, lines=2)
        >>> for f in (0.0, 0.3, 0.6, 1.0):
        ...     bar(f, "working")
        >>> bar.close()
        >>> print(out.getvalue().count("\\n") <= 3)
        True
    """

    def __init__(self, label: str = "", *, stream=None, quiet: bool = False, width: int = 28, lines: int = 4):
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.quiet = quiet
        self.width = width
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.lines = max(1, lines)
        self.start = None
        self._next = 0.0
        self._last = -1.0
        self._drawn = False

    def __call__(self, fraction: float, text: str = "") -> None:
        if self.quiet:
            return
        f = min(1.0, max(0.0, float(fraction)))
        if self.start is None:
            self.start = time.perf_counter()
        secs = time.perf_counter() - self.start
        if self.tty:
            filled = int(round(f * self.width))
            bar = "#" * filled + "." * (self.width - filled)
            line = f"\r{self.label} [{bar}] {f * 100:5.1f}% {secs:6.1f}s {text}"
            self.stream.write(line[: 160].ljust(100))
            self.stream.flush()
            self._drawn = True
        elif f >= self._next or (f >= 1.0 and self._last < 1.0):
            self.stream.write(f"{self.label} {f * 100:5.1f}% {secs:7.1f}s {text}\n")
            self.stream.flush()
            self._next = (math.floor(f * self.lines) + 1) / self.lines
        self._last = f

    def close(self) -> None:
        """End the bar's line (terminal) so later output starts on a new line.

        Example:
            >>> ProgressBar("demo", quiet=True).close()  # nothing drawn, nothing to end
        """
        if self.tty and self._drawn and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()
        self._drawn = False


# ----------------------------------------------------------------------------- records
def _f(x) -> float | None:
    x = float(x)
    return None if math.isnan(x) else x


def run_records(result: TrainResult, seeds: Sequence[int], width: int, opt_octile: float) -> list[dict]:
    """One dict per env: the algorithm, its seed and every per-run number.

    ``greedy_*`` are the greedy rollout of the final Q-table; ``repeated_*`` the last
    successful path of learning (the repeated one for a converged run).

    Example:
        >>> import torch
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1), batch_size=2)
        >>> b = train_batch(p, ["iql", "cql"], TrainSettings(max_episodes=100), [7, 7], backend="torch")
        >>> r = run_records(b.result, [7, 7], 3, 1 + 2 ** 0.5)
        >>> [(x["algo"], x["seed"], x["greedy_moves"], x["greedy_optimal"]) for x in r]
        [('iql', 7, 2, True), ('cql', 7, 2, True)]
    """
    from iql_torch.world import path_length

    m, g = result.metrics, result.greedy
    out = []
    for i, name in enumerate(result.algos):
        reached = bool(g.reached[i])
        # exact float64 length of the path (the rollout sums float32 step lengths)
        oct_ = float(path_length(g.path(i, width))) if reached else float(g.octile[i])
        out.append({
            "algo": name,
            "seed": int(seeds[i]),
            "converged": bool(m["converged"][i]),
            "converged_episode": int(m["converged_episode"][i]) if bool(m["converged"][i]) else None,
            "episodes": int(m["episodes"][i]),
            "successes": int(m["successes"][i]),
            "total_steps": int(m["total_steps"][i]),
            "repeated_moves": int(m["repeated_moves"][i]) if int(m["repeated_moves"][i]) >= 0 else None,
            "repeated_octile": _f(m["repeated_octile"][i]),
            "greedy_reached": reached,
            "greedy_moves": int(g.moves[i]) if reached else None,
            "greedy_octile": oct_ if reached else None,
            "greedy_optimal": reached and abs(oct_ - opt_octile) < 1e-9 * max(1.0, opt_octile),
            "greedy_path": [list(c) for c in g.path(i, width)] if reached else None,
        })
    return out


def _mean_std(xs) -> tuple[float | None, float | None]:
    xs = [float(x) for x in xs if x is not None]
    if not xs:
        return None, None
    return statistics.fmean(xs), (statistics.stdev(xs) if len(xs) > 1 else None)


def summarise(records: Sequence[dict], names: Sequence[str]) -> list[dict]:
    """Per algorithm: means and sample standard deviations over its runs.

    Final-path numbers are over runs whose greedy rollout reached the goal; repeated-path
    numbers and the convergence episode over converged runs.

    Example:
        >>> recs = [{"algo": "a", "greedy_reached": True, "greedy_moves": 3, "greedy_octile": 3.5,
        ...          "greedy_optimal": True, "converged": True, "converged_episode": 10, "repeated_moves": 3,
        ...          "repeated_octile": 3.5, "episodes": 10, "total_steps": 99}]
        >>> s = summarise(recs, ["a"])[0]
        >>> s["runs"], s["final_octile_mean"], s["final_octile_std"], s["converged"]
        (1, 3.5, None, 1)
    """
    out = []
    for name in names:
        rs = [r for r in records if r["algo"] == name]
        ok = [r for r in rs if r["greedy_reached"]]
        conv = [r for r in rs if r["converged"]]
        row = {"algo": name, "runs": len(rs), "greedy_success": len(ok),
               "greedy_optimal": sum(r["greedy_optimal"] for r in rs), "converged": len(conv)}
        for key, src, pool in (
            ("final_moves", "greedy_moves", ok), ("final_octile", "greedy_octile", ok),
            ("repeated_moves", "repeated_moves", conv), ("repeated_octile", "repeated_octile", conv),
            ("converged_episode", "converged_episode", conv), ("episodes", "episodes", rs),
            ("env_steps", "total_steps", rs),
        ):
            row[f"{key}_mean"], row[f"{key}_std"] = _mean_std(r[src] for r in pool)
        out.append(row)
    return out


# ----------------------------------------------------------------------------- the run
@dataclass
class Reproduction:
    """Everything a reproduction produced.

    Attributes:
        settings: the :class:`ReproduceSettings`.
        grid_map, start, goal, map_source: the problem.
        optimum: the planner's shortest path (:func:`optimum`).
        batch: the :class:`BatchRun` (Q-tables, metrics, histories, wall times).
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
    batch: BatchRun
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
            >>> native = rep.batch.backend == "native"  # the torch backend ignores chunks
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
        for k in ("device", "backend", "chunks", "capture"):
            d.pop(k, None)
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
    cfgs = algo_configs([a for a in names for _ in range(n)], settings.alpha, settings.gamma, settings.q_init)
    seeds = [settings.seed + i for _ in names for i in range(n)]
    problem = GridProblem.build(
        grid_map, starts=start, goals=goal, batch_size=len(cfgs), reward=settings.reward,
        max_steps=settings.max_steps, device=settings.device,
    )
    opt = optimum(grid_map, start, goal)
    ts = TrainSettings(max_episodes=settings.episodes, repeat=settings.repeat)
    groups = [list(range(k * n, (k + 1) * n)) for k in range(len(names))]
    return Prepared(settings, grid_map, scen, source, start, goal, names, cfgs, seeds, problem, opt, ts, groups)


def finish(prep: Prepared, batch: BatchRun) -> Reproduction:
    """Per-run records, per-algorithm summaries and timings of a trained batch.

    Example:
        >>> prep = prepare(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("iql",)))
        >>> batch = train_batch(prep.problem, prep.configs, prep.train_settings, prep.seeds, backend="torch")
        >>> rep = finish(prep, batch)
        >>> rep.summary[0]["algo"], rep.summary[0]["runs"], rep.time_per_run("iql")[1]
        ('iql', 2, 'algorithm')
    """
    runs = run_records(batch.result, prep.seeds, prep.grid_map.width, prep.optimum["octile"])
    main = [a for a in prep.names if a not in ABLATIONS]
    abl = [a for a in prep.names if a in ABLATIONS]
    timing = {
        "batch_wall_s": batch.wall_time,
        "per_run_amortized_s": batch.wall_time / len(prep.configs),
        "per_algo_s": {a: batch.own_wall_per_env(g) for a, g in zip(prep.names, prep.groups)},
        "total_s": time.perf_counter() - prep.t_start,
        "sub_batches": len(batch.chunk_times),
    }
    return Reproduction(prep.settings, prep.grid_map, prep.start, prep.goal, prep.map_source, prep.optimum, batch,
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
    batch = train_batch(prep.problem, prep.configs, prep.train_settings, prep.seeds, backend=settings.backend,
                        progress=progress, groups=groups, chunks=per_group, capture=settings.capture)
    return finish(prep, batch)


def _chunking(groups: list, chunks: int) -> tuple[list | None, int]:
    """``(groups, chunks per group)`` for :func:`train_batch` from a total sub-batch count.

    1: one batch; a multiple of the number of algorithms: each algorithm's runs split
    evenly; anything else: contiguous parts of the whole batch.
    """
    if chunks <= 1:
        return None, 1
    if chunks % len(groups) == 0:
        return groups, chunks // len(groups)
    return None, chunks


# ----------------------------------------------------------------------------- outputs
def _fmt(mean, std=None, digits=2) -> str:
    if mean is None:
        return "–"
    s = f"{mean:.{digits}f}"
    if std is not None:
        s += f" ± {std:.{digits}f}"
    return s


def _plural(n: int, noun: str) -> str:
    """``"1 move"``, ``"2 moves"``."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


#: the columns of ``table1.csv`` / ``ablations.csv``; ``time_per_run_basis`` says what
#: ``time_per_run_s`` is: ``algorithm`` (its own sub-batches' time / its runs) or ``batch``
#: (the whole batch's time / all runs, amortized)
TABLE_COLUMNS = [
    "algo", "runs", "greedy_success", "greedy_optimal", "final_moves_mean", "final_moves_std", "final_octile_mean",
    "final_octile_std", "repeated_moves_mean", "repeated_moves_std", "repeated_octile_mean", "repeated_octile_std",
    "optimum_moves", "optimum_octile", "converged", "converged_episode_mean", "converged_episode_std",
    "episodes_mean", "env_steps_mean", "time_per_run_s", "time_per_run_basis", "batch_wall_s",
]


def table_rows(rep: Reproduction, summary: Sequence[dict]) -> list[dict]:
    """Rows of ``table1.csv`` / ``ablations.csv`` (:data:`TABLE_COLUMNS`).

    Example:
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> row = table_rows(rep, rep.summary)[2]
        >>> row["algo"], row["runs"], row["optimum_moves"], row["time_per_run_basis"]
        ('iql', 2, 1, 'batch')
    """
    rows = []
    for s in summary:
        r = {k: s.get(k) for k in TABLE_COLUMNS}
        r["optimum_moves"] = rep.optimum["moves"]
        r["optimum_octile"] = rep.optimum["octile"]
        r["time_per_run_s"], r["time_per_run_basis"] = rep.time_per_run(s["algo"])
        r["batch_wall_s"] = rep.timing["batch_wall_s"]
        rows.append(r)
    return rows


def format_table(rep: Reproduction, summary: Sequence[dict], *, markdown: bool = True, paper: bool = False) -> str:
    """The summary as a Markdown (or plain) table; ``paper`` adds the paper's Table I columns.

    *Time / run* is the algorithm's own time per run where it was measured (its runs had
    sub-batches of their own), else the batch time / all runs, marked ``(amortized)``.

    Example:
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("iql",)))
        >>> format_table(rep, rep.summary, markdown=False).splitlines()[0].split("  ")[:3]
        ['Algorithm', 'Final path, moves', 'Final path, octile']
        >>> format_table(rep, rep.summary).splitlines()[2].split(" | ")[:3]  # one of the 2 rollouts reached the goal
        ['| iql', '1.00', '1.00']
    """
    n = rep.settings.seeds
    head = ["Algorithm", "Final path, moves", "Final path, octile", "Repeated path at conv., octile",
            "Optimal runs", "Episodes at convergence", "Converged", "Greedy success", "Time / run"]
    if paper:
        head += ["Paper: path", "Paper: episodes", "Paper: time"]
    rows = []
    for s in summary:
        row = [
            s["algo"], _fmt(s["final_moves_mean"], s["final_moves_std"]), _fmt(s["final_octile_mean"], s["final_octile_std"]),
            _fmt(s["repeated_octile_mean"], s["repeated_octile_std"]), f"{s['greedy_optimal']}/{n}",
            _fmt(s["converged_episode_mean"], s["converged_episode_std"], 0), f"{s['converged']}/{n}",
            f"{s['greedy_success']}/{n}", _time_cell(*rep.time_per_run(s["algo"])),
        ]
        if paper:
            p = PAPER_TABLE1.get(s["algo"])
            row += ([f"{p['final_path']}", "failed" if p["episodes"] is None else f"{p['episodes']}", f"{p['time_s']:g} s"]
                    if p else ["", "", ""])
        rows.append(row)
    if not markdown:
        widths = [max(len(str(r[i])) for r in [head] + rows) for i in range(len(head))]
        fmt = lambda r: "  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip()  # noqa: E731
        return "\n".join([fmt(head), fmt(["-" * w for w in widths])] + [fmt(r) for r in rows])
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _time_cell(seconds: float, basis: str) -> str:
    return f"{seconds * 1000:.1f} ms" + (" (amortized)" if basis == "batch" else "")


def _timing_note(rep: Reproduction, summary) -> str:
    """Which way the batch was trained, and what *Time / run* therefore is."""
    t, b, s = rep.timing, len(rep.runs), rep.settings
    k = t["sub_batches"]
    how = (f"one batched run of all {b} runs" if k == 1 else
           f"{k} sub-batches run one after another (`--chunks {k}`; the numbers do not depend on the split)")
    bases = {rep.time_per_run(r["algo"])[1] for r in summary}
    if bases == {"algorithm"}:
        what = ("*Time / run* is each algorithm's own training time / its runs (its runs were trained together, "
                "so this too is shared out over them).")
    elif bases == {"batch"}:
        what = f"*Time / run* is amortized: the batch time / the {b} runs, the same for every algorithm."
    else:
        what = ("*Time / run* is each algorithm's own training time / its runs where its runs had sub-batches of "
                f"their own, else (marked *amortized*) the batch time / the {b} runs.")
    return f"- Training took {t['batch_wall_s']:.2f} s on `{rep.batch.backend}` ({s.device}) as {how}. {what}"


def _markdown_doc(rep: Reproduction, summary, title: str, paper: bool) -> str:
    s, o = rep.settings, rep.optimum
    m = rep.grid_map
    lines = [
        f"# {title}", "",
        f"Map `{m.name}` ({m.width}x{m.height}, {100 * m.blocked_fraction:.1f}% blocked), start {tuple(rep.start)}, "
        f"goal {tuple(rep.goal)}; exact optimum (planner, octile, no corner cutting): **{o['octile']:.3f}** "
        f"({_plural(o['moves'], 'move')}).",
        f"{_plural(s.seeds, 'run')} per algorithm (seeds {s.seed}..{s.seed + s.seeds - 1}, paired across algorithms), "
        f"up to {_plural(s.episodes, 'episode')}, stop rule: the same successful path {_plural(s.repeat, 'time')} "
        "in a row; "
        f"alpha {s.alpha}, gamma {s.gamma}, Q0 {s.q_init}, reward `{s.reward}`.",
        "",
        format_table(rep, summary, paper=paper),
        "",
        "- *Final path*: the greedy rollout of the final Q-table, mean ± sample std over the runs whose rollout "
        "reached the goal (*Greedy success*). *Optimal runs*: rollouts whose octile length equals the optimum.",
        "- *Repeated path at conv.*: the path repeated when the stop rule fired (converged runs only); it can differ "
        "from the final greedy path because learning continues during the repeats.",
        "- *Episodes at convergence*: mean ± std over converged runs; *Converged*: runs whose stop rule fired "
        f"within {_plural(s.episodes, 'episode')}.",
        _timing_note(rep, summary),
    ]
    if paper:
        lines.append("- *Paper* columns: the paper's Table I (its own map, Python 3.6, one run at a time); its "
                     "path length unit is not stated.")
    return "\n".join(lines) + "\n"


def _write_csv(path: Path, rows: Sequence[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=TABLE_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else (f"{v:.6g}" if isinstance(v, float) else v)) for k, v in r.items()})
    path.write_text(buf.getvalue(), encoding="utf-8")


def _git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def environment_info(device: str, backend: str) -> dict:
    """Versions and machine facts recorded with every result.

    Example:
        >>> sorted(environment_info("cpu", "torch"))[:3]
        ['backend', 'device', 'git_commit']
    """
    try:  # the installed version, without importing torchrl (slow to import)
        from importlib.metadata import version

        trl = version("torchrl")
    except Exception:  # pragma: no cover - torchrl is a dependency, but never fail a report on it
        trl = None
    return {
        "iql_torch": _pkg_version(),
        "torch": torch.__version__,
        "torchrl": trl,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "device": str(device),
        "backend": backend,
        "threads": torch.get_num_threads(),
        "git_commit": _git_commit(),
        "git_dirty": _git_dirty(),
    }


def _pkg_version() -> str | None:
    try:
        from importlib.metadata import version
        return version("iql_torch")
    except Exception:  # not installed: a source checkout on PYTHONPATH
        pass
    try:
        from iql_torch.experiments.configfile import loads_toml

        return loads_toml((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]["version"]
    except Exception:
        return None


def _git_dirty() -> bool | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        return bool(out.stdout.strip()) if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def results_dict(rep: Reproduction) -> dict:
    """The content of ``results.json`` (timings only under ``"timing"``).

    Example:
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("iql",)))
        >>> d = results_dict(rep)
        >>> d["format"], d["map"]["start"], d["map"]["goal"], len(d["runs"])
        ('iql_torch.reproduce/1', [0, 0], [1, 0], 2)
    """
    s = rep.settings
    m = rep.grid_map
    return {
        "format": "iql_torch.reproduce/1",
        "settings": {**s.as_dict(), "algo_names": s.algo_names(), "max_steps_effective": rep.max_steps},
        "algo_configs": {a: _config_dict(c) for a, c in zip(s.algo_names(), algo_configs(s.algo_names(), s.alpha, s.gamma, s.q_init))},
        "map": {"name": m.name, "source": rep.map_source, "width": m.width, "height": m.height,
                "blocked_fraction": m.blocked_fraction, "sha256_16": map_digest(m),
                "start": list(rep.start), "goal": list(rep.goal)},
        "optimum": rep.optimum,
        "summary": rep.summary,
        "ablation_summary": rep.ablation_summary,
        "runs": rep.runs,
        "environment": environment_info(s.device, rep.batch.backend),
        "timing": rep.timing,
    }


def _config_dict(c: AlgoConfig) -> dict:
    d = dataclasses.asdict(c)
    return d


def _clean(obj):
    """JSON-safe: NaN/inf -> None, tuples -> lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _copy_config_file(out: Path, name: str, content: bytes) -> Path:
    """Write a config file's bytes as ``out / config_used<suffix>`` (atomically)."""
    path = out / f"config_used{Path(name).suffix or '.toml'}"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(content)
    os.replace(tmp, path)
    return path


def write_outputs(rep: Reproduction, out_dir, *, config: dict | None = None, figures: bool = True,
                  fig_seed_index: int = 0, config_file: "tuple[str, bytes] | None" = None) -> list[Path]:
    """Write tables, ``results.json``, ``config.toml``, ``history.npz`` and figures into ``out_dir``.

    ``config`` is the effective configuration to save (default: the settings).
    ``config_file`` is ``(name, content)`` of the config file the run was given (read
    when the run started); it is copied verbatim as ``config_used<suffix of name>``
    (``config_used.toml`` for a name without a suffix). Returns the written paths.

    Example:
        >>> import tempfile
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> files = write_outputs(rep, tempfile.mkdtemp(), config_file=("my.yaml", b"seeds: 2\\n"))
        >>> [f.name for f in files]  # doctest: +NORMALIZE_WHITESPACE
        ['table1.md', 'table1.csv', 'results.json', 'config_used.yaml', 'config.toml', 'history.npz',
         'fig2_paths.png', 'fig3_5_steps.png']
        >>> files[3].read_bytes()
        b'seeds: 2\\n'
    """
    import numpy as np

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    paper = rep.grid_map.name == "paper-25-25"
    _write_atomic(out / "table1.md", _markdown_doc(rep, rep.summary, "Table I (reproduction)", paper))
    _write_csv(out / "table1.csv", table_rows(rep, rep.summary))
    written += [out / "table1.md", out / "table1.csv"]
    if rep.ablation_summary:
        _write_atomic(out / "ablations.md", _markdown_doc(rep, rep.ablation_summary, "Ablations", False))
        _write_csv(out / "ablations.csv", table_rows(rep, rep.ablation_summary))
        written += [out / "ablations.md", out / "ablations.csv"]
    _write_atomic(out / "results.json", json.dumps(_clean(results_dict(rep)), indent=1) + "\n")
    written.append(out / "results.json")
    header = "effective configuration (defaults < config file < flags)\nrerun with: iql-torch reproduce --config config.toml"
    if config_file is not None:
        used = _copy_config_file(out, *config_file)
        written.append(used)
        header += f"\nthe config file given, {config_file[0]}, is copied verbatim as {used.name}"
    cfg = config if config is not None else rep.settings.as_dict()
    write_toml(out / "config.toml", cfg, header=header)
    written.append(out / "config.toml")
    m = rep.batch.result.metrics
    if "steps_history" in m:
        np.savez_compressed(
            out / "history.npz", steps=m["steps_history"].numpy(), success=m["success_history"].numpy(),
            episodes=m["episodes"].numpy(), algos=np.array(rep.batch.result.algos), seeds=np.array(rep.seeds),
        )
        written.append(out / "history.npz")
    if figures:
        written.append(plot_paths(rep, out / "fig2_paths.png", seed_index=fig_seed_index))
        main = [a for a in rep.settings.algo_names() if a not in ABLATIONS]
        written.append(plot_steps(rep, out / "fig3_5_steps.png", main, seed_index=fig_seed_index))
        abl = [a for a in rep.settings.algo_names() if a in ABLATIONS]
        if abl:
            written.append(plot_steps(rep, out / "fig_ablations_steps.png", abl, seed_index=fig_seed_index))
    return written


# ----------------------------------------------------------------------------- figures
def _figure(width: float, height: float):
    """A matplotlib Figure drawn by the Agg canvas (no pyplot, no global backend change)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save_png(fig, path, **kw) -> Path:
    """Save a figure as a small palette PNG (256 colours; Pillow ships with matplotlib)."""
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", **kw)
    try:
        from PIL import Image

        buf.seek(0)
        img = Image.open(buf).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
        img.save(path, format="PNG", optimize=True)
    except ImportError:  # pragma: no cover
        path.write_bytes(buf.getvalue())
    return path


def _colour(k: int):
    from iql_torch.world import PATH_COLOURS

    return tuple(c / 255 for c in PATH_COLOURS[k % len(PATH_COLOURS)])


def _env_index(rep: Reproduction, algo: str, seed_index: int) -> int:
    return rep.settings.algo_names().index(algo) * rep.settings.seeds + seed_index


def plot_paths(rep: Reproduction, path, algos: Sequence[str] | None = None, seed_index: int = 0) -> Path:
    """Fig. 2: the map with each algorithm's greedy path of one seed, and the planner's optimum.

    Start red dot, goal yellow square (as in the paper); paths are drawn slightly offset
    from each other so that identical paths stay visible. Returns the PNG's path.

    Example:
        >>> import tempfile
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> png = plot_paths(rep, Path(tempfile.mkdtemp()) / "paths.png", algos=["iql"])
        >>> png.read_bytes()[:4]
        b'\\x89PNG'
    """
    import numpy as np

    from iql_torch.world import START, GOAL, render_rgb

    m = rep.grid_map
    algos = [a for a in rep.settings.algo_names() if a not in ABLATIONS] if algos is None else list(algos)
    seed_index = min(max(0, seed_index), rep.settings.seeds - 1)
    g = rep.batch.result.greedy
    fig = _figure(6.4, 6.4 * m.height / m.width + 0.9)
    ax = fig.add_subplot()
    ax.imshow(render_rgb(m, scale=1), extent=(-0.5, m.width - 0.5, m.height - 0.5, -0.5), interpolation="nearest")
    ax.set_xticks(np.arange(-0.5, m.width, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, m.height, 1), minor=True)
    ax.grid(which="minor", color="#c8c8c8", lw=0.3)
    ax.tick_params(which="both", length=0, labelsize=7)
    opt = np.array(rep.optimum["path"])
    ax.plot(opt[:, 0], opt[:, 1], color="0.35", lw=1.2, ls="--",
            label=f"optimum (planner): {_plural(rep.optimum['moves'], 'move')}, {rep.optimum['octile']:.2f}")
    k_n = len(algos)
    for k, algo in enumerate(algos):
        i = _env_index(rep, algo, seed_index)
        cells = np.array(g.path(i, m.width), dtype=float)
        off = (k - (k_n - 1) / 2) * 0.14
        label = (f"{algo}: {_plural(int(g.moves[i]), 'move')}, {float(g.octile[i]):.2f}" if bool(g.reached[i])
                 else f"{algo}: greedy rollout does not reach the goal")
        ax.plot(cells[:, 0] + off, cells[:, 1] + off, color=_colour(k), lw=2.0, alpha=0.9, label=label)
    (sx, sy), (gx, gy) = rep.start, rep.goal
    ax.plot([sx], [sy], "o", color=tuple(c / 255 for c in START), ms=10, mec="k", mew=0.8, zorder=5)
    ax.plot([gx], [gy], "s", color=tuple(c / 255 for c in GOAL), ms=11, mec="k", mew=0.8, zorder=5)
    ax.set_title(f"{m.name}: greedy paths of the final Q-tables, seed {rep.settings.seed + seed_index}", fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.03), ncol=2, fontsize=8, frameon=False)
    return _save_png(fig, path, bbox_inches="tight")


def _moving_average(v, w: int):
    """Centred moving average of a 1-D array (shorter windows at the ends)."""
    import numpy as np

    if w <= 1:
        return v
    c = np.concatenate([[0.0], np.cumsum(v)])
    i = np.arange(len(v))
    lo, hi = np.maximum(0, i - w // 2), np.minimum(len(v), i + (w - w // 2))
    return (c[hi] - c[lo]) / (hi - lo)


def plot_steps(rep: Reproduction, path, algos: Sequence[str], seed_index: int = 0, smooth: int | None = None) -> Path:
    """Figs. 3-5: steps per episode for each algorithm: mean and 10-90 percentile band over
    runs, one run's raw curve, and how many runs are still learning.

    A run that converged stops (the paper's stop rule), so it contributes only up to its
    last episode; late in training the mean and band are over the runs still learning.
    The mean and band are smoothed over ``smooth`` episodes (default: 1/150 of the
    longest run); the one-run curve is raw, as in the paper's figures. Returns the PNG's path.

    Example:
        >>> import tempfile
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> png = plot_steps(rep, Path(tempfile.mkdtemp()) / "steps.png", ["cql", "iql"])
        >>> png.name, png.stat().st_size > 0
        ('steps.png', True)
    """
    import numpy as np

    m = rep.batch.result.metrics
    hist = m["steps_history"].numpy()
    eps = m["episodes"].numpy()
    n = rep.settings.seeds
    seed_index = min(max(0, seed_index), n - 1)
    fig = _figure(7.0, 2.5 * len(algos) + 0.6)
    axes = [fig.add_subplot(len(algos), 1, k + 1) for k in range(len(algos))]
    for k, (algo, ax) in enumerate(zip(algos, axes)):
        pos = rep.settings.algo_names().index(algo)
        idx = np.arange(pos * n, (pos + 1) * n)
        e_max = max(1, int(eps[idx].max()))
        h = hist[idx, :e_max].astype(float)
        alive = np.arange(e_max)[None, :] < eps[idx][:, None]
        h[~alive] = np.nan
        x = np.arange(1, e_max + 1)
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(h, 0)
                lo, hi = np.nanpercentile(h, [10, 90], 0)
        c = _colour(k)
        w = smooth if smooth is not None else max(1, e_max // 150)
        mean, lo, hi = (_moving_average(v, w) for v in (mean, lo, hi))
        sm = f" ({w}-episode moving average)" if w > 1 else ""
        ax.fill_between(x, np.maximum(lo, 1), np.maximum(hi, 1), color=c, alpha=0.3, lw=0,
                        label=f"10-90 percentile{sm}")
        ax.plot(x, np.maximum(mean, 1), color=c, lw=1.2, label=f"mean{sm}")
        i = pos * n + seed_index
        ax.plot(np.arange(1, eps[i] + 1), np.maximum(hist[i, : eps[i]], 1), color="k", lw=0.3, alpha=0.35,
                label=f"seed {rep.settings.seed + seed_index} (raw)")
        ax.axhline(rep.optimum["moves"], color="0.3", lw=0.6, ls=":",
                   label=f"optimum, {_plural(rep.optimum['moves'], 'move')}")
        ax.set_yscale("log")
        ax.set_ylabel("steps")
        ax.set_xlim(1, e_max)
        s = next((r for r in rep.summary + rep.ablation_summary if r["algo"] == algo), None)
        conv = f"{s['converged']}/{n} converged" if s else ""
        if s and s["converged_episode_mean"] is not None:
            conv += f", mean episode {s['converged_episode_mean']:.0f}"
        ax.set_title(f"{algo}: {conv}", fontsize=9)
        tw = ax.twinx()
        tw.plot(x, alive.sum(0), color="0.55", lw=0.8, drawstyle="steps-post")
        tw.set_ylim(0, n * 1.05)
        tw.set_ylabel("runs learning", color="0.45", fontsize=8)
        tw.tick_params(labelsize=7, colors="0.45")
        ax.tick_params(labelsize=7)
        if k == 0:
            ax.legend(fontsize=7, loc="upper right", ncol=2, frameon=False)
    axes[-1].set_xlabel("episode")
    fig.text(0.01, 0.005, "Runs stop at convergence (the paper's stop rule), so each contributes only up to its last "
             "episode;\nlate episodes are averaged over the runs still learning (grey line, right axis).",
             fontsize=7, va="bottom")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return _save_png(fig, path)

"""Run-level settings and defaults of every training driver, and per-env seeds.

:class:`TrainSettings` is the one home of the run's settings (episode budget, stop rule,
history, sweep timing); :data:`SYNC_EVERY` and :data:`CHECK_EVERY` are the torch loop's
defaults for how often it talks to the host; :func:`bounded_threads` picks a thread count
the machine has (:data:`DEFAULT_THREADS` unless asked); :func:`check_memory` refuses a run
whose estimated memory (:func:`estimate_memory`) exceeds :func:`available_memory`.

Example:
    >>> TrainSettings(max_episodes=50).repeat, SYNC_EVERY, per_env_seeds(7, 2).tolist()
    (10, 8, [7, 8])
"""

from __future__ import annotations

import numbers
import os
import time
from dataclasses import dataclass

import torch

from iql_torch.core.schema import check_fields, setting
from iql_torch.learn import HISTORY_CHUNK, MemoryLimitError, trace_tables

from .limits import available_memory, check_bytes, check_work, format_bytes

__all__ = ["TrainSettings", "Deadline", "per_env_seeds", "SYNC_EVERY", "CHECK_EVERY", "DEFAULT_THREADS", "usable_cpus",
           "bounded_threads", "estimate_memory", "available_memory", "check_memory", "check_run_size",
           "check_planning_work"]

SYNC_EVERY = 8
"""The sync-free mode's block length: steps between two bookings of episode ends. The
torch loop's default ``sync_every`` off the CPU, and the block of a captured run
(``--capture``)."""

CHECK_EVERY = 32
"""Steps between two termination checks (and progress calls) of the torch loop's ``run``."""


DEFAULT_THREADS = {"native": None, "torch": 1}
"""The command line's thread count per backend when none is asked for (None: every usable
CPU). Measured with ``benchmarks/threads.py`` (paper-25-25, IQL) on a 2-core VM:

* native, quiet machine (load < 1): 2 threads 1.6-1.9x faster than 1 (B = 5 / 90 / 1024:
  45 / 59 / 61 against 29 / 31 / 33 M env-steps/s); the same VM loaded by other jobs (load
  4-6): 1 thread 1.2x faster. The native loop's envs are independent, so it gets every CPU;
* torch: 2 threads never faster (B = 90 / 1024: equal; B = 5: 0.85x quiet, up to 10x
  slower loaded: two OpenMP threads on two busy cores stall), so 1."""


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; ``os.cpu_count()`` where unknown).

    Example:
        >>> usable_cpus() >= 1
        True
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def bounded_threads(requested: int | None = None, backend: str = "torch") -> tuple[int, str | None]:
    """``(threads, note)``: ``requested`` (None: ``backend``'s :data:`DEFAULT_THREADS`) capped
    at :func:`usable_cpus`; ``note`` says so when it was capped (else None).

    Example:
        >>> n, note = bounded_threads(10**6)
        >>> n == usable_cpus(), note.startswith("--threads 1000000 is more than")
        (True, True)
        >>> bounded_threads(None, "torch"), bounded_threads(None, "native") == (usable_cpus(), None)
        ((1, None), True)
        >>> bounded_threads(0)
        Traceback (most recent call last):
        ...
        ValueError: --threads must be an int >= 1, got 0
    """
    if requested is None:
        if backend not in DEFAULT_THREADS:
            raise ValueError(f"backend must be one of {sorted(DEFAULT_THREADS)}, got {backend!r}")
        requested = DEFAULT_THREADS[backend] or usable_cpus()
    n = requested
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise ValueError(f"--threads must be an int >= 1, got {requested!r}")
    cap = usable_cpus()
    if n <= cap:
        return int(n), None
    return cap, f"--threads {n} is more than the {cap} CPU(s) this process may use; using {cap}"


@dataclass(frozen=True)
class TrainSettings:
    """Run-level settings shared by every env of a batch.

    Attributes:
        max_episodes: the episode budget per env (failure if not converged by then).
        repeat: the stop rule's count of identical successful paths (the paper: 10).
        stop_on_converge: an env that converged stops learning (the paper's rule).
        history: record steps and success of every episode (for the figures).
        sweep_fraction: the torch loop sweeps waiting envs once this share of the
            live envs is waiting (or all are); only speed depends on it.
        max_env_steps: a per-env budget of env steps over all its episodes (None: none).
            The step that spends it truncates the running episode (as the step cap does:
            no success, no sweep, unless that step reaches the goal) and the env
            finishes, as out of episodes; the same numbers on every driver.
        time_limit: wall-clock seconds of training per batch (None: none). Checked
            between chunks (every ``check_every`` torch steps, native chunks of episodes,
            TorchRL batches); envs not finished then are reported in
            ``metrics["time_limited"]``. Not deterministic.

    Example:
        >>> TrainSettings().max_episodes
        3000
        >>> TrainSettings(repeat=0)
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: repeat must be an integer >= 1, got 0
        >>> TrainSettings(max_env_steps=0)
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: max_env_steps must be None or an integer in [1, 2**62], got 0
    """

    max_episodes: int = setting(3000, help="episode budget per run", bounds="[1, inf)", flag="--episodes", metavar="E")
    repeat: int = setting(10, help="stop rule: this many identical successful paths in a row", bounds="[1, inf)",
                          metavar="N")
    stop_on_converge: bool = setting(True, help="an env that converged stops learning", cli=False, sweep=False)
    history: bool = setting(True, help="record steps and success of every episode", cli=False, sweep=False)
    sweep_fraction: float = setting(0.25, help="share of waiting envs that triggers a sweep (speed only)",
                                    bounds="[0, 1]", f32=False, cli=False, sweep=False)
    max_env_steps: int | None = setting(None, kind="int", help="budget of env steps per run, over all its episodes "
                                        "(default: none)", bounds="[1, 2**62]", metavar="N",
                                        sweep=False)
    time_limit: float | None = setting(None, kind="float", help="wall-clock budget of the training, in seconds, for "
                                       "the whole batch (default: none; results then depend on the machine)",
                                       bounds="(0, inf)", f32=False, metavar="SECONDS", sweep=False,
                                       result=False)

    def __post_init__(self):
        check_fields(self)  # each field's kind and bounds, as declared above


class Deadline:
    """A batch's time limit: :meth:`over` once ``spent`` seconds (training before, e.g. a
    resumed run's) plus the time since this was made exceed ``limit`` (None: never).

    Example:
        >>> Deadline(None).over(), Deadline(5.0, spent=6.0).over(), Deadline(60.0).over()
        (False, True, False)
    """

    def __init__(self, limit: float | None, spent: float = 0.0):
        self.limit = limit
        self.t0 = time.perf_counter() - spent

    def over(self) -> bool:
        """Whether the training time so far exceeds the limit."""
        return self.limit is not None and time.perf_counter() - self.t0 > self.limit

    def left(self) -> float:
        """Seconds left before the limit (inf without one; <= 0 once over)."""
        return float("inf") if self.limit is None else self.limit - (time.perf_counter() - self.t0)


def per_env_seeds(seed, batch: int, device=None) -> torch.Tensor:
    """int64 [B] seeds: ``seed + arange(B)`` for an int, or the given per-env seeds.

    Example:
        >>> per_env_seeds(10, 3).tolist(), per_env_seeds([5, -1], 2).tolist()
        ([10, 11, 12], [5, -1])
    """
    if isinstance(seed, numbers.Integral) and not isinstance(seed, bool):
        return (int(seed) + torch.arange(batch, dtype=torch.int64)).to(device)
    if isinstance(seed, bool):
        raise ValueError(f"a seed must be an integer, got {seed!r}")
    t = torch.as_tensor(seed).flatten()
    if t.is_floating_point() or t.dtype == torch.bool or t.is_complex() or t.numel() != batch:
        raise ValueError(f"seeds must be an int or {batch} integers, got {seed!r}")
    return t.to(torch.int64).to(device)




def estimate_memory(problem, settings: TrainSettings, backend: str, threads: int = 1,
                    configs=None) -> dict[str, int]:
    """Bytes a run allocates to train ``problem`` on ``backend`` (``torch`` / ``native``), by part.

    Parts: ``q`` (Q-tables, and the result's copy), ``chains`` (backtracking memory: torch
    per env, native per thread), ``visits`` (per-episode visit counts), ``history`` (the
    first chunk of per-episode history; it grows with the episodes run, see
    :class:`~iql_torch.learn.EpisodeTracker`), ``per_env`` (counters, metrics),
    ``tables`` (the native trainer's own copy of the step tables) and ``total``; given the
    run's ``configs`` (AlgoConfigs), also ``model`` (the planning model of
    ``planning_steps > 0``: 25 bytes per env, cell and action, and the native loop's heaps)
    and ``traces`` (Watkins traces' ring buffers, torch loop).

    Example:
        >>> import torch
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(10, 10, dtype=torch.bool), starts=(0, 0), goals=(9, 9), batch_size=4)
        >>> m = estimate_memory(p, TrainSettings(), "torch")
        >>> m["q"] == 2 * 4 * 100 * 8 * 4, m["total"] == sum(v for k, v in m.items() if k != "total")
        (True, True)
    """
    b, s, a = problem.batch, problem.n_cells, problem.n_actions
    cap = int(problem.max_steps.max()) if b else 1
    return _estimate(b, s, a, problem.tables.n_maps, cap, settings, backend, threads, configs)


def _estimate(b: int, s: int, a: int, m: int, cap: int, settings: TrainSettings, backend: str, threads: int,
              configs) -> dict[str, int]:
    h = min(settings.max_episodes, HISTORY_CHUNK) if settings.history else 0
    small_cells = s <= 32767
    out = {"q": 2 * b * s * a * 4, "history": b * h * 5}
    if backend == "torch":
        out["chains"] = b * (cap + 1) * ((2 if small_cells else 4) + 1 + 4)
        out["visits"] = b * s * (2 if cap + 1 <= 32767 else 4)
        out["per_env"] = b * 40 * 8
        out["tables"] = 0
    else:
        w = max(1, min(threads, b))
        out["chains"] = w * min(cap, 1 << 16) * 9
        out["visits"] = w * s * 9  # visits, headings and start cells of each thread
        out["per_env"] = b * 16 * 8
        out["tables"] = m * s * (a * 4 + 1)
    if configs is not None:
        configs = list(configs)
        if any(c.planning_steps for c in configs):
            out["model"] = b * s * a * 25 + (max(1, min(threads, b)) * 4 * s * a * 16 if backend == "native" else 0)
        if backend == "torch" and any(c.trace_lambda > 0 for c in configs):
            window = int(trace_tables(configs, cap)[0].max())
            out["traces"] = b * (window * 24 + s * 8)
    out["total"] = sum(out.values())
    return out


def _largest_parts(est: dict, most: int | None = None) -> tuple[list[tuple[int, str]], str]:
    """An estimate's non-zero parts, largest first, and their text for a message ("q-tables 8.00 MB, ...")."""
    parts = sorted(((v, k) for k, v in est.items() if k != "total" and v), reverse=True)
    text = ", ".join(f"{'q-tables' if k == 'q' else k.replace('_', ' ')} {format_bytes(v)}" for v, k in parts[:most])
    return parts, text


_DRIVERS = {"q": "--seeds, the algorithms and the map's size", "chains": "--seeds and --max-steps",
            "visits": "--seeds and the map's size", "history": "--seeds", "per_env": "--seeds",
            "tables": "the map's size", "model": "--seeds, the map's size or --planning-steps 0",
            "traces": "--seeds, the map's size or --trace-lambda"}


def check_memory(problem, settings: TrainSettings, backend: str, threads: int = 1,
                 limit: int | None = None, configs=None) -> dict[str, int]:
    """Raise :class:`~iql_torch.learn.MemoryLimitError` (one line: the estimate, what is
    available, the options that drive it) if :func:`estimate_memory` exceeds ``limit``
    (bytes; default :func:`available_memory`); else return the estimate.

    Example:
        >>> import torch
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(10, 10, dtype=torch.bool), starts=(0, 0), goals=(9, 9), batch_size=4)
        >>> check_memory(p, TrainSettings(), "torch", limit=1000)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.learn.tracker.MemoryLimitError: this run needs about 0.04 MB (q-tables 0.03 MB, ...) but 0.00 MB is available (the limit given): lower --seeds, the algorithms and the map's size
    """
    est = estimate_memory(problem, settings, backend, threads, configs)
    avail, where = (limit, "the limit given") if limit is not None else available_memory()
    if avail is not None and est["total"] > avail:
        parts, text = _largest_parts(est)
        raise MemoryLimitError(f"this run needs about {format_bytes(est['total'])} ({text}) but {format_bytes(avail)} is "
                               f"available ({where}): lower {_DRIVERS[parts[0][1]]}")
    return est


PY_BYTES_PER_ENV = 400
"""What building a batch costs per env beside the estimate's tensors: the per-env Python
lists of configs and seeds, and the problem's per-env tensors (measured: about 250 bytes)."""


def check_run_size(batch: int, n_cells: int, n_actions: int, max_steps: int, settings: TrainSettings, configs,
                   option: str = "--seeds", threads: int = 1) -> dict[str, int]:
    """Refuse a batch of ``batch`` envs before it is built: its memory and its planning work.

    What :func:`check_memory` checks once the problem exists, from the sizes alone (the least
    of both backends' estimates, plus :data:`PY_BYTES_PER_ENV` per env), so that nothing per
    env is allocated first; ``configs``: the run's distinct AlgoConfigs. The planning work
    (:func:`~iql_torch.train.limits.check_work`) is the env-step budget (``batch`` x
    ``max_episodes`` x ``max_steps``, or ``max_env_steps`` per env) x ``planning_steps`` x
    ``n_actions``. ``option``: what the message names (``--seeds``, ``--rows``). Returns the
    memory estimate.

    Example:
        >>> from iql_torch.learn import ALGOS
        >>> check_run_size(10**9, 64, 8, 256, TrainSettings(), [ALGOS["iql"]])  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.learn.tracker.MemoryLimitError: --seeds: a batch of 1000000000 envs (q-tables 4096.00 GB, ...) needs about ... but the limit is ...
        >>> check_run_size(5, 4096, 8, 16384, TrainSettings(max_episodes=3),
        ...                [ALGOS["iql"].replace(planning_steps=10**7)])  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.train.limits.WorkLimitError: --planning-steps: 5 envs x up to 49152 env steps x 10000000 planning updates x 8 actions needs about 2e+13 operations but the limit is ...
    """
    configs = list(configs)
    cap = max(1, int(max_steps))
    ests = [_estimate(batch, n_cells, n_actions, 1, cap, settings, be, threads, configs) for be in ("torch", "native")]
    est = min(ests, key=lambda e: e["total"])
    need = est["total"] + batch * PY_BYTES_PER_ENV
    _, text = _largest_parts(est, 3)
    check_bytes(option, need, f"a batch of {batch} envs ({text})", f"{option}, the algorithms or the map's size")
    check_planning_work(batch, n_actions, cap, settings, configs)
    return est


#: what one planning update of the torch loop (a Python iteration of several tensor calls for the
#: whole batch) adds, in operations: counted low (measured about 85 us on one CPU core, 1000 planning
#: steps over 3 episodes of the hostile-input table's 8x8 case in 65 s) because the env-step budget
#: it multiplies is an upper bound that episodes ending at their goal rarely reach
TORCH_PLAN_UPDATE_OPS = 20_000


def check_planning_work(batch: int, n_actions: int, max_steps: int, settings: TrainSettings, configs,
                        backend: str = "native") -> int:
    """Refuse (:class:`~iql_torch.train.limits.WorkLimitError`, naming ``--planning-steps``) a run
    whose planning could exceed the work limit: ``batch`` x the env-step budget per env
    (``max_episodes`` x ``max_steps``, or ``max_env_steps``) x ``planning_steps`` x ``n_actions``;
    on the torch ``backend`` each of the env-step budget x ``planning_steps`` updates (one
    Python iteration for the whole batch) adds :data:`TORCH_PLAN_UPDATE_OPS`. Returns that
    count (0 without planning).

    Example:
        >>> from iql_torch.learn import ALGOS
        >>> check_planning_work(5, 8, 256, TrainSettings(max_episodes=3), [ALGOS["iql"].replace(planning_steps=10)])
        307200
        >>> check_planning_work(5, 8, 256, TrainSettings(max_episodes=3), [ALGOS["iql"].replace(planning_steps=10**6)],
        ...                     backend="torch")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.train.limits.WorkLimitError: --planning-steps: 5 envs x up to 768 env steps x 1000000 planning updates x 8 actions, on the torch loop 768000000 updates of about 20000 operations each, needs about 2e+13 operations ...
    """
    plan = max((c.planning_steps for c in configs), default=0)
    if not plan:
        return 0
    per_env = settings.max_episodes * max(1, int(max_steps))
    if settings.max_env_steps is not None:
        per_env = min(per_env, settings.max_env_steps)
    ops = batch * per_env * plan * n_actions
    what = f"{batch} envs x up to {per_env} env steps x {plan} planning updates x {n_actions} actions"
    if backend == "torch":
        ops += per_env * plan * TORCH_PLAN_UPDATE_OPS
        what += f", on the torch loop {per_env * plan} updates of about {TORCH_PLAN_UPDATE_OPS} operations each,"
    return check_work("--planning-steps", ops, what, "--planning-steps, --episodes or --max-env-steps")

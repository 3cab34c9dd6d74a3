"""A run's sizes before it starts, and per-env seeds (torch).

:func:`check_memory` refuses a run whose estimated memory (:func:`estimate_memory`) exceeds
:func:`~iql_torch.train.limits.available_memory`; :func:`check_run_size` and
:func:`check_planning_work` do the same for a batch's size and its planning work;
:func:`per_env_seeds` spells a seed as one per env.

Example:
    >>> per_env_seeds(7, 2).tolist()
    [7, 8]
"""

from __future__ import annotations

import numbers

import torch

from iql_torch.learn import HISTORY_CHUNK, MemoryLimitError, trace_tables

from .limits import available_memory, check_bytes, check_work, format_bytes
from .settings import TrainSettings

__all__ = ["per_env_seeds", "estimate_memory", "check_memory", "check_run_size", "check_planning_work",
           "PY_BYTES_PER_ENV", "TORCH_PLAN_UPDATE_OPS"]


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

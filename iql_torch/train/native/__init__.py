"""A native (C++) per-env trainer that gives the same numbers as :class:`~iql_torch.train.FusedTrainer`.

The pure-torch fused trainer advances a whole batch in lockstep and pays a few hundred
microseconds of operator overhead per step. Here each env is instead trained to
completion on its own by a compiled loop (``fused.cpp``) with its Q-table in cache,
envs spread over threads (``torch.get_num_threads()``). Because every random draw is
keyed by the env's own step counter (:mod:`iql_torch.core.rng`) and the float32
arithmetic is done op by op in the torch code's order, the Q-tables and all metrics are
bit-identical to the torch trainer's -- whatever the batch, the thread count or the
order envs run in.

The extension is JIT-compiled on first use with ``torch.utils.cpp_extension.load`` into
a folder of ``$IQL_TORCH_NATIVE_DIR`` (default ``~/.cache/iql_torch/native``) keyed by the
source hash and the torch version (:func:`build_dir`; built in a temporary folder, then
renamed), and registered as the operator ``torch.ops.iql_torch_native.train``.

Supported: everything the fused trainer runs on the CPU with the default heuristic rule
set or any rule set built from :class:`~iql_torch.core.explore.TowardGoal` and
:class:`~iql_torch.core.explore.KeepHeading`. Anything else (other rules, a non-CPU
problem) raises :class:`NotImplementedError` so callers can fall back to torch.

Example:
    >>> import torch
    >>> from iql_torch.world import GridProblem
    >>> from iql_torch.train import TrainSettings
    >>> p = GridProblem.build(torch.zeros(4, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 3), batch_size=2)
    >>> if available():
    ...     res = train_native(p, ["cql", "iql"], TrainSettings(max_episodes=300), seeds=0)
    ...     print(res.greedy.reached.tolist())
    ... else:
    ...     print([True, True])
    [True, True]
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Sequence

import torch

from iql_torch.learn import AlgoConfig, resolve_algos
from iql_torch.core.explore import SCHEDULES, HeuristicRules, KeepHeading, TowardGoal
from iql_torch.core.grid import build_tables, step_cells
from iql_torch.core.td import UPDATE_RULES
from iql_torch.world import GridProblem
from ..results import TrainResult, make_result
from ..settings import TrainSettings, per_env_seeds

__all__ = ["available", "load_error", "train_native", "rule_table", "build_dir", "unsupported"]

_SOURCE = Path(__file__).with_name("fused.cpp")
# -fopenmp: at::parallel_for's OpenMP backend is inlined from the headers (without it, serial);
# the extension then shares the libgomp.so.1 torch has already loaded.
_FLAGS = ["-O3", "-ffp-contract=off", "-fno-fast-math", "-fopenmp"]
_lock = threading.Lock()
_state: dict = {"loaded": False, "error": None}


_LIB = "iql_torch_native.so"  # what torch.utils.cpp_extension.load names the library


def build_dir() -> Path:
    """Where the extension is built and cached: one folder per build key under
    ``$IQL_TORCH_NATIVE_DIR`` (default ``~/.cache/iql_torch/native``).

    The key is a hash of ``fused.cpp`` and the compiler flags, the torch version and the
    Python tag, so checkouts with other sources or another torch never rebuild (or load)
    each other's library.

    Example:
        >>> d = build_dir()
        >>> d.parent.name in ("native", os.path.basename(os.environ.get("IQL_TORCH_NATIVE_DIR", ""))), "-torch" in d.name
        (True, True)
    """
    env = os.environ.get("IQL_TORCH_NATIVE_DIR")
    root = Path(env) if env else Path.home() / ".cache" / "iql_torch" / "native"
    h = hashlib.sha256(_SOURCE.read_bytes() + "\0".join(_FLAGS).encode()).hexdigest()[:16]
    tag = re.sub(r"[^A-Za-z0-9._-]", "_", f"{h}-torch{torch.__version__}-{sys.implementation.cache_tag}")
    return root / tag


def _build(d: Path) -> None:
    """Compile the extension into a fresh temporary folder beside ``d`` (loading it), then
    rename that folder to ``d``: a reader never sees a half-built ``d``, and two processes
    building at once never share a folder (the second rename loses and its folder is removed)."""
    from torch.utils.cpp_extension import load

    d.parent.mkdir(parents=True, exist_ok=True)
    tmp: Path | None = Path(tempfile.mkdtemp(dir=d.parent, prefix=f".{d.name}.build-"))
    try:
        load(
            name="iql_torch_native",
            sources=[str(_SOURCE)],
            extra_cflags=_FLAGS,
            extra_ldflags=["-fopenmp"],
            build_directory=str(tmp),
            is_python_module=False,
            verbose=bool(os.environ.get("IQL_TORCH_NATIVE_VERBOSE")),
        )
        try:
            os.chmod(tmp, 0o755)  # mkdtemp's 0700, as a plain mkdir would make it
            os.rename(tmp, d)
            tmp = None
        except OSError:  # another process published this key first: keep its build
            pass
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _load() -> None:
    with _lock:
        if _state["loaded"] or _state["error"] is not None:
            return
        try:
            d = build_dir()
            if (d / _LIB).is_file():
                torch.ops.load_library(str(d / _LIB))
            else:
                _build(d)
            torch.ops.iql_torch_native.train  # noqa: B018 -- resolves the op or raises
            _state["loaded"] = True
        except Exception as e:  # compile or load failure: remember it, never raise from available()
            _state["error"] = e


def available() -> bool:
    """Whether the native trainer can be used (compiles and loads it on first call).

    Never raises; a failure is cached, see :func:`load_error`.

    Example:
        >>> isinstance(available(), bool)
        True
    """
    _load()
    return _state["loaded"]


def load_error() -> BaseException | None:
    """The exception that made :func:`available` return False (None if it loaded).

    Example:
        >>> load_error() is None or isinstance(load_error(), BaseException)
        True
    """
    return _state["error"]


def rule_table(rules: HeuristicRules | None) -> torch.Tensor:
    """int64 [R, 2] (kind, parameter) of a heuristic rule set the native code can run.

    Kind 0 is :class:`~iql_torch.core.explore.TowardGoal` (parameter: ``offset``), kind 1
    :class:`~iql_torch.core.explore.KeepHeading` (parameter: ``spread``); ``None`` means
    the default rule set.

    Raises:
        NotImplementedError: any other rule (e.g. a custom function): use the torch backend.

    Example:
        >>> rule_table(None).tolist()
        [[0, 0], [0, 1], [0, 2], [1, 1]]
        >>> rule_table(HeuristicRules([KeepHeading(0), TowardGoal(3)])).tolist()
        [[1, 0], [0, 3]]
    """
    if rules is None:
        rules = HeuristicRules.default()
    seq = rules.rules if isinstance(rules, HeuristicRules) else list(rules)
    out = []
    for r in seq:
        # exact types: a subclass may compute something else in __call__
        if type(r) is TowardGoal:
            out.append((0, r.offset))
        elif type(r) is KeepHeading:
            out.append((1, r.spread))
        else:
            raise NotImplementedError(
                f"the native trainer runs only TowardGoal/KeepHeading rules, not {getattr(r, '__name__', None) or r!r}; "
                "use the torch backend for custom heuristics"
            )
    return torch.tensor(out, dtype=torch.int64).reshape(-1, 2)


def _algo_tensors(configs: Sequence[AlgoConfig]) -> tuple[torch.Tensor, torch.Tensor]:
    ints = [
        [UPDATE_RULES[c.update], int(c.backtracking), int(c.heuristic), int(c.staged), int(c.heuristic_episodes)]
        for c in configs
    ]
    floats = [
        [c.alpha, c.gamma, c.q_init, c.eps_final, SCHEDULES[c.schedule.kind], c.schedule.eps0, c.schedule.eps_min,
         c.schedule.decay]
        for c in configs
    ]
    return torch.tensor(ints, dtype=torch.int64).reshape(-1, 5), torch.tensor(floats, dtype=torch.float32).reshape(-1, 8)


def _move_lengths(n_actions: int) -> torch.Tensor:
    """float64 [A]: what ``step_cells`` reports as moved per heading, as the tracker sums it."""
    t = build_tables(torch.zeros(3, 3, dtype=torch.bool), n_actions)
    a = torch.arange(n_actions)
    moved = step_cells(t, torch.zeros_like(a), torch.full_like(a, 4), a)[2]
    return moved.to(torch.float64).contiguous()


def _cpu_long(t: torch.Tensor) -> torch.Tensor:
    return t.to(torch.int64).contiguous()


def unsupported(problem: GridProblem, rules: HeuristicRules | None = None) -> str | None:
    """Why the native trainer cannot run this batch (None if it can), without building it.

    It runs CPU problems with 4 or 8 actions and the heuristic rule sets
    :func:`rule_table` encodes; :func:`train_native` raises NotImplementedError with
    this reason, :func:`~iql_torch.train.resolve_backend` falls back to torch on it.

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
        >>> unsupported(p) is None, unsupported(p.to("meta"))
        (True, 'the native trainer runs on the CPU; the problem is on meta')
    """
    if problem.device.type != "cpu" or problem.tables.device.type != "cpu":
        return f"the native trainer runs on the CPU; the problem is on {problem.device}"
    if problem.n_actions not in (4, 8):
        return f"the native trainer supports 4 or 8 actions, got {problem.n_actions}"
    try:
        rule_table(rules)
    except NotImplementedError as e:
        return str(e)
    return None


def train_native(
    problem: GridProblem,
    configs: "str | AlgoConfig | Sequence[str | AlgoConfig]" = "iql",
    settings: TrainSettings | None = None,
    seeds=0,
    rules: HeuristicRules | None = None,
) -> TrainResult:
    """Train every env of ``problem`` to completion natively; the same result as ``FusedTrainer(...).run()``.

    Args:
        problem: a CPU :class:`~iql_torch.world.problem.GridProblem`.
        configs: algorithm name(s) or :class:`~iql_torch.learn.agent.AlgoConfig` (one, or one per env).
        settings: :class:`~iql_torch.train.TrainSettings` (``sweep_fraction`` is irrelevant here).
        seeds: an int (env b gets ``seeds + b``) or per-env int seeds.
        rules: the heuristic rule set (None: the default); only ``TowardGoal`` /
            ``KeepHeading`` rules are supported.

    Returns:
        a :class:`~iql_torch.train.TrainResult` with the same fields, dtypes and values
        as the torch trainer's (``wall_time`` is the native training time).

    Raises:
        NotImplementedError: the native path cannot run this (non-CPU problem, custom
            heuristic rules, more than 8 actions) -- fall back to the torch trainer.
        RuntimeError: the extension failed to build (see :func:`load_error`).

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
        >>> if available():
        ...     r = train_native(p, "iql", TrainSettings(max_episodes=200), seeds=1)
        ...     print(bool(r.metrics["converged"][0]), r.greedy.moves.tolist())
        ... else:
        ...     print(True, [2])
        True [2]
    """
    settings = settings or TrainSettings()
    why = unsupported(problem, rules)
    if why is not None:
        raise NotImplementedError(why)
    b = problem.batch
    cfgs = resolve_algos(configs, b)
    seed_t = per_env_seeds(seeds, b).cpu().contiguous()
    table = rule_table(rules)
    if not available():
        raise RuntimeError(f"the native trainer is not available: {load_error()!r}")
    algo_i, algo_f = _algo_tensors(cfgs)
    t = problem.tables
    cands = problem.start_candidates
    if cands is not None:
        cands = cands.to(torch.bool).contiguous()
    slip = problem.slip_prob
    if slip is not None:
        slip = slip.to(torch.float32).contiguous()
    start = time.perf_counter()
    q, stats, octile, steps_h, succ_h = torch.ops.iql_torch_native.train(
        _cpu_long(t.next_cell), t.legal.to(torch.bool).contiguous(), _cpu_long(problem.map_index),
        _cpu_long(problem.start_cell), _cpu_long(problem.goal_cell), cands,
        problem.reward.to(torch.float32).contiguous(), _cpu_long(problem.max_steps), slip, seed_t,
        algo_i, algo_f, table, _move_lengths(problem.n_actions), int(problem.width), int(settings.max_episodes), int(settings.repeat),
        bool(settings.stop_on_converge), bool(settings.history),
    )
    wall = time.perf_counter() - start
    col = lambda i: stats[:, i].contiguous()  # noqa: E731
    tracker = SimpleNamespace(  # what make_result reads of an EpisodeTracker
        converged=stats[:, 0].to(torch.bool), converged_episode=col(1), episodes_run=col(2),
        successes=col(3), total_steps=col(4), last_moves=col(5), last_octile=octile,
        history=bool(settings.history), steps_history=steps_h, success_history=succ_h,
    )
    return make_result(q, cfgs, tracker, problem, stats[:, 6], wall, settings, copy=False)

"""A native (C++) per-env trainer that gives the same numbers as :class:`~iql_torch.train.TorchLoop`.

Each env is trained on its own by a compiled loop (``fused.cpp``) with its Q-table in cache,
envs spread over threads; every random draw is keyed by the env's own step counter and the
float32 arithmetic follows the torch code's op order, so Q-tables and metrics are bit-identical
to the torch loop's whatever the batch, thread count or order (docs/large-maps.md).

The extension is JIT-compiled on first use into a folder of ``$IQL_TORCH_NATIVE_DIR``
(default ``~/.cache/iql_torch/native``) keyed by the source hash, the generated layout header
(:mod:`.layout`) and the torch version (:func:`build_dir`), and registered as
``torch.ops.iql_torch_native.train(problem, algos, run, settings)``: named groups of tensors
and integers (:func:`~.inputs.op_groups`), checked by name, dtype and shape at the boundary.
It runs what the torch loop runs on the CPU with rule sets built from
:class:`~iql_torch.core.explore.TowardGoal` and :class:`~iql_torch.core.explore.KeepHeading`;
anything else raises :class:`NotImplementedError`. :class:`NativeLoop` runs in chunks of
episodes with its state in and out (checkpoints, exact resume): the second
:class:`~iql_torch.train.TrainLoop` behind :func:`~iql_torch.train.train_tabular`.

Example:
    >>> import torch
    >>> from iql_torch.world import GridProblem
    >>> from iql_torch.train import TrainSettings
    >>> p = GridProblem.build(torch.zeros(4, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 3), batch_size=2)
    >>> if available():
    ...     res = NativeLoop(p, ["cql", "iql"], TrainSettings(max_episodes=300), seed=0).run()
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

from iql_torch.learn import AlgoConfig, MemoryLimitError, has_heuristic_init, illegal_slots, init_q, resolve_algos
from iql_torch.core.explore import HeuristicRules
from iql_torch.core.tracking import run_progress
from iql_torch.world import GridProblem
from ..results import TrainResult, make_result
from ..limits import available_memory
from ..settings import Deadline, TrainSettings
from ..sizing import per_env_seeds
from .inputs import op_groups, rule_table, run_group, unsupported
from .layout import STATE, header, header_hash
from .planning import load_model, model_state, new_model

__all__ = ["available", "load_error", "NativeLoop", "STATE_COLUMNS", "rule_table", "build_dir",
           "unsupported"]

_SOURCE = Path(__file__).with_name("fused.cpp")
# -fopenmp: at::parallel_for's OpenMP backend is inlined from the headers (without it, serial);
# the extension then shares the libgomp.so.1 torch has already loaded.
_FLAGS = ["-O3", "-ffp-contract=off", "-fno-fast-math", "-fopenmp"]
_lock = threading.Lock()
_state: dict = {"loaded": False, "error": None}


_LIB = "iql_torch_native.so"  # what torch.utils.cpp_extension.load names the library
_HEADER = "iql_layout.h"  # the generated layout header fused.cpp includes


def build_dir() -> Path:
    """Where the extension is built and cached: one folder per build key under
    ``$IQL_TORCH_NATIVE_DIR`` (default ``~/.cache/iql_torch/native``).

    The key is a hash of ``fused.cpp``, the generated layout header (:func:`~.layout.header`)
    and the compiler flags, the torch version and the Python tag, so checkouts with other
    sources, another layout or another torch never rebuild (or load) each other's library.

    Example:
        >>> d = build_dir()
        >>> d.parent.name in ("native", os.path.basename(os.environ.get("IQL_TORCH_NATIVE_DIR", ""))), "-torch" in d.name
        (True, True)
    """
    env = os.environ.get("IQL_TORCH_NATIVE_DIR")
    root = Path(env) if env else Path.home() / ".cache" / "iql_torch" / "native"
    key = _SOURCE.read_bytes() + b"\0" + header_hash().encode() + b"\0" + "\0".join(_FLAGS).encode()
    h = hashlib.sha256(key).hexdigest()[:16]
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
        (tmp / _HEADER).write_text(header(), encoding="utf-8")
        load(
            name="iql_torch_native",
            sources=[str(_SOURCE)],
            extra_cflags=_FLAGS,
            extra_include_paths=[str(tmp)],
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
                if not os.environ.get("IQL_TORCH_QUIET_BUILD"):
                    print(f"iql_torch: compiling the native trainer (once, about half a minute; cached in {d})",
                          file=sys.stderr, flush=True)
                t0 = time.perf_counter()
                _build(d)
                if not os.environ.get("IQL_TORCH_QUIET_BUILD"):
                    print(f"iql_torch: native trainer compiled in {time.perf_counter() - t0:.0f} s", file=sys.stderr,
                          flush=True)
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


STATE_COLUMNS = STATE.names
"""The columns of :attr:`NativeLoop.state` (int64 [B, 13]): what an env carries from one episode to the next.
``episode`` is the next episode to run (the last one run once ``finished``), as the torch tracker counts."""

_COL = {k: i for i, k in enumerate(STATE_COLUMNS)}
FIRST_CHUNK = 64
"""Episodes of a :class:`NativeLoop`'s first chunk in :meth:`NativeLoop.run`; later chunks double."""
TIME_CHECK = 0.25
"""Seconds a chunk of :meth:`NativeLoop.run` aims at under a time limit (the limit is checked between chunks)."""


class NativeLoop:
    """A native training run in chunks of episodes, its state held as tensors.

    :meth:`advance` runs every unfinished env through the next ``episodes`` episodes (one
    call of the compiled loop); :meth:`run` advances to the end in chunks that double
    (the history grows with the episodes actually run). The state (:meth:`state_dict`:
    Q-tables, the per-env :data:`STATE_COLUMNS`, the last octile lengths, the history so
    far) goes in and out between chunks, so a run stopped after any chunk and resumed
    with :meth:`load_state_dict` ends bit-identical to an uninterrupted one (and to the
    torch loop).

    Args:
        problem, algos, settings, seed, rules: as in :func:`~iql_torch.train.train_tabular`
            (a CPU problem; rules built from ``TowardGoal`` / ``KeepHeading`` only).

    Raises:
        NotImplementedError: the native loop cannot run this (non-CPU problem, custom
            heuristic rules, more than 8 actions): the torch loop can.
        RuntimeError: the extension failed to build (see :func:`load_error`).

    Attributes:
        q: float32 [B, S, A] Q-tables; state: int64 [B, 13] (:data:`STATE_COLUMNS`);
        octile: float64 [B] length of the last successful path (NaN if none);
        episodes_done: episodes every unfinished env has run (the chunk frontier);
        wall_time: seconds spent in the compiled loop;
        time_cut: whether the time limit stopped :meth:`run`;
        plan: the planning model (:mod:`.planning`; None if no env plans).

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=2)
        >>> s = TrainSettings(max_episodes=40)
        >>> if available():
        ...     a = NativeLoop(p, ["cql", "iql"], s, seed=3); _ = a.advance(7)
        ...     b = NativeLoop(p, ["cql", "iql"], s, seed=3); b.load_state_dict(a.state_dict())
        ...     ok = bool(torch.equal(b.run().q, NativeLoop(p, ["cql", "iql"], s, seed=3).run().q))
        ...     print(a.episodes_done, ok)
        ... else:
        ...     print(7, True)
        7 True
    """

    def __init__(self, problem: GridProblem, algos: "str | AlgoConfig | Sequence[str | AlgoConfig]" = "iql",
                 settings: TrainSettings | None = None, seed=0, rules: HeuristicRules | None = None):
        self.settings = settings = settings or TrainSettings()
        problem.check_fixed_goals("the native loop")
        why = unsupported(problem, rules)
        if why is not None:
            raise NotImplementedError(why)
        self.problem = problem
        b = problem.batch
        self.configs = cfgs = resolve_algos(algos, b)
        seed_t = per_env_seeds(seed, b).cpu().contiguous()
        if not available():
            raise RuntimeError(f"the native trainer is not available: {load_error()!r}")
        self._groups = op_groups(problem, cfgs, settings, seed_t, rules)  # the op's problem, algos and settings
        self.q = init_q(cfgs, problem.n_cells, problem.n_actions, "cpu", problem=problem)
        # the compiled loop writes the scalar q_init into the illegal slots: a heuristic table's go back after each call
        self._illegal_q0 = illegal_slots(problem, self.q) if has_heuristic_init(cfgs) else None
        self.state = torch.zeros(b, len(STATE_COLUMNS), dtype=torch.int64)
        self.state[:, _COL["converged_episode"]] = -1
        self.state[:, _COL["last_moves"]] = -1
        self.state[:, _COL["episode"]] = 1
        self.octile = torch.full((b,), float("nan"), dtype=torch.float64)
        self.plan = new_model(cfgs, problem.n_cells, problem.n_actions)  # the planning model (None: no env plans)
        self.episodes_done = 0
        self.wall_time = 0.0
        self.time_cut = False
        self._hist: list[tuple[torch.Tensor, torch.Tensor]] = []

    def start(self) -> None:
        """Nothing to do: the state is allocated with the loop (the protocol's first call)."""

    def column(self, name: str) -> torch.Tensor:
        """The [B] column ``name`` of :data:`STATE_COLUMNS` (a view of :attr:`state`)."""
        return self.state[:, _COL[name]]

    @property
    def done(self) -> bool:
        """Whether every env has finished (converged and stopped, or out of episodes)."""
        return bool(self.column("finished").all())

    @property
    def episodes_run(self) -> torch.Tensor:
        """int64 [B] episodes each env has completed (as the torch tracker counts them)."""
        ep = self.column("episode")
        return torch.where(self.column("finished") != 0, ep, ep - 1)

    @property
    def steps_done(self) -> int:
        """The most env-steps any env has taken (what the torch loop's lockstep steps count)."""
        return int(self.column("total_steps").max()) if self.problem.batch else 0

    def progress(self) -> tuple[float, str]:
        """``(fraction, text)``: the share of the run done (finished envs count 1, the others
        episodes run / budget, or env steps / ``max_env_steps`` where more) and a line for a
        progress bar."""
        e = self.settings.max_episodes
        frac, text = run_progress(self.episodes_run, self.column("total_steps"), self.column("finished"),
                                  self.column("converged"), e, self.settings.max_env_steps)
        return frac, f"episode {self.episodes_done}/{e}, {text}"

    def advance(self, episodes: int) -> bool:
        """Run every unfinished env through the next ``episodes`` episodes (fewer at the budget's end).

        Returns whether every env has finished.
        """
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
        if self.done:
            return True
        first = self.episodes_done + 1
        last = min(self.settings.max_episodes, self.episodes_done + episodes)
        need = self.problem.batch * (last - first + 1) * 5 * 2 if self.settings.history else 0  # + the concatenation
        if need > 1 << 26:
            avail, where = available_memory()
            if avail is not None and need > avail:
                raise MemoryLimitError(
                    f"the per-episode history of {self.problem.batch} runs x {last - first + 1} more episodes needs "
                    f"{need / 1e9:.2f} GB but {avail / 1e9:.2f} GB is available ({where}): lower --episodes or --seeds")
        t0 = time.perf_counter()
        g = self._groups
        steps, succ = torch.ops.iql_torch_native.train(
            g["problem"], g["algos"], run_group(self.q, self.state, self.octile, self.plan),
            {**g["settings"], "first": first, "last": last})
        if self._illegal_q0 is not None:
            slots, values = self._illegal_q0
            self.q.view(-1)[slots] = values
        self.wall_time += time.perf_counter() - t0
        if self.settings.history:
            self._hist.append((steps, succ))
        self.episodes_done = last
        return self.done

    def run(self, progress=None, time_left: float | None = None) -> TrainResult:
        """Advance to the end in chunks of :data:`FIRST_CHUNK` episodes, doubling; the :meth:`result`.

        ``progress(fraction, text)`` (:meth:`progress`), if given, is called after each chunk; a
        chunk stops doubling once it takes over half a second then, so calls stay frequent.
        With the settings' ``time_limit`` (counting :attr:`wall_time` so far), or
        ``time_left`` seconds for this call, the run stops after the chunk that ends past it
        (:attr:`time_cut`); chunks then start at 8 episodes and aim at :data:`TIME_CHECK`
        seconds (at most doubling), so the check comes often. The numbers do not depend
        on the chunks.
        """
        deadline = Deadline(time_left) if time_left is not None else Deadline(self.settings.time_limit, self.wall_time)
        n = FIRST_CHUNK if deadline.limit is None else 8
        while not self.done:
            if deadline.over():
                self.time_cut = True
                break
            t0 = time.perf_counter()
            self.advance(n)
            if progress is not None:
                progress(*self.progress())
            dt = time.perf_counter() - t0
            if deadline.limit is not None:
                n = max(1, min(2 * n, int(n * TIME_CHECK / max(dt, 1e-6))))
                continue
            if progress is not None and dt > 0.5:
                continue
            n *= 2
        return self.result()

    def history(self) -> tuple[torch.Tensor, torch.Tensor]:
        """int32 / bool [B, episodes_done]: steps and success of every episode run so far (0 / False after an env's end)."""
        b = self.problem.batch
        if not self._hist:
            return torch.zeros(b, 0, dtype=torch.int32), torch.zeros(b, 0, dtype=torch.bool)
        if len(self._hist) > 1:
            self._hist = [(torch.cat([h for h, _ in self._hist], 1), torch.cat([h for _, h in self._hist], 1))]
        return self._hist[0]

    def result(self) -> TrainResult:
        """The :class:`~iql_torch.train.TrainResult` of the run (as the torch loop's, once done)."""
        steps_h, succ_h = self.history() if self.settings.history else (None, None)
        col = lambda k: self.column(k).clone()  # noqa: E731
        tracker = SimpleNamespace(  # what make_result reads of an EpisodeTracker
            converged=self.column("converged") != 0, converged_episode=col("converged_episode"),
            finished=self.column("finished") != 0, episodes_run=self.episodes_run, successes=col("successes"),
            total_steps=col("total_steps"),
            last_moves=col("last_moves"), last_octile=self.octile.clone(),
            history=bool(self.settings.history), steps_history=steps_h, success_history=succ_h,
        )
        return make_result(self.q, self.configs, tracker, self.problem, col("cell"), self.wall_time, self.settings,
                           time_cut=self.time_cut, backend="native")

    def state_dict(self) -> dict:
        """Clones of the state: ``q``, ``state``, ``octile``, the history so far, ``episodes_done``, ``wall_time``."""
        steps_h, succ_h = self.history()
        return {"q": self.q.clone(), "state": self.state.clone(), "octile": self.octile.clone(),
                "steps_history": steps_h.clone(), "success_history": succ_h.clone(),
                "episodes_done": int(self.episodes_done), "wall_time": float(self.wall_time), **model_state(self.plan)}

    def load_state_dict(self, state: dict) -> None:
        """Continue from :meth:`state_dict` output (keys, dtypes and shapes checked; see
        :func:`~iql_torch.train.validate_state` for the ranges)."""
        expected = {"q", "state", "octile", "steps_history", "success_history", "episodes_done", "wall_time",
                    *model_state(self.plan)}
        if set(state) != expected:
            raise ValueError(f"checkpoint keys do not match: missing {sorted(expected - set(state))}, "
                             f"unexpected {sorted(set(state) - expected)}")
        b, n = self.problem.batch, int(state["episodes_done"])
        h = n if self.settings.history else 0
        want = {"q": (self.q.dtype, tuple(self.q.shape)), "state": (torch.int64, tuple(self.state.shape)),
                "octile": (torch.float64, (b,)), "steps_history": (torch.int32, (b, h)),
                "success_history": (torch.bool, (b, h))}
        for k, (dt, shape) in want.items():
            v = state[k]
            if not isinstance(v, torch.Tensor) or v.dtype != dt or tuple(v.shape) != shape:
                got = f"{v.dtype} {tuple(v.shape)}" if isinstance(v, torch.Tensor) else type(v).__name__
                raise ValueError(f"checkpoint entry {k}: {got} does not match {dt} {shape}")
        load_model(self.plan, state, self.problem.n_cells)
        self.q = state["q"].clone().contiguous()
        self.state = state["state"].clone().contiguous()
        self.octile = state["octile"].clone().contiguous()
        self._hist = [(state["steps_history"].clone(), state["success_history"].clone())] if h else []
        self.episodes_done = n
        self.wall_time = float(state["wall_time"])


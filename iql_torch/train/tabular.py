"""The one way to train tabular learners: :func:`train_tabular`, over the :class:`TrainLoop` protocol.

* :class:`TrainLoop` -- what a training loop offers (``start``, ``advance`` some episodes,
  ``state_dict`` / ``load_state_dict``, ``result``, ``progress``); the torch loop
  (:class:`~iql_torch.train.TorchLoop`) and the native loop
  (:class:`~iql_torch.train.NativeLoop`) implement it;
* :func:`train_tabular` -- train a batch on the backend
  :func:`~iql_torch.train.resolve_backend` picks, as one run, in sub-batches, or with
  periodic checkpoints and exact resume (:class:`Checkpoint`);
* :func:`subset_problem` -- some envs of a problem as a problem of their own.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol, Sequence, runtime_checkable

import torch

from iql_torch.core.explore import HeuristicRules
from iql_torch.learn import AlgoConfig, GreedyPaths, resolve_algos
from iql_torch.world import GridProblem

from .backend import plan_run
from .checkpoint import (
    TrainingInterrupted, _check_fixed_entries, _deferred_sigint, check_checkpoint_config, load_checkpoint,
    q_init_record, save_checkpoint, validate_state,
)
from .loop import TorchLoop
from .native import NativeLoop
from .results import TrainResult
from .settings import Deadline, TrainSettings
from .sizing import per_env_seeds

__all__ = ["TrainLoop", "Checkpoint", "train_tabular", "subset_problem"]

Progress = Callable[[float, str], None]

FIRST_CHUNK = {"torch": 1, "native": 8}
"""Episodes of a checkpointed run's first chunk per backend; later chunks double while one takes under 0.5 s."""


@runtime_checkable
class TrainLoop(Protocol):
    """A training loop over a batch of tabular learners, advanced in pieces.

    Its numbers do not depend on the pieces: a loop advanced ``a`` then ``b`` episodes
    (or stopped, saved with :meth:`state_dict` and continued by a fresh loop's
    :meth:`load_state_dict`) ends with the Q-tables and metrics of one run to the end.

    Example:
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
        >>> isinstance(TorchLoop(p, "iql"), TrainLoop)
        True
    """

    done: bool
    steps_done: int
    time_cut: bool
    episodes_run: torch.Tensor

    def start(self):
        """Allocate the state (every env starts its first episode); nothing if already started."""

    def advance(self, episodes: int) -> bool:
        """Run every env still learning through about ``episodes`` more episodes; whether all are done."""

    def state_dict(self) -> dict:
        """The state that changes during training (tensors and counts)."""

    def load_state_dict(self, state: dict) -> None:
        """Continue from :meth:`state_dict` output."""

    def result(self) -> TrainResult:
        """The :class:`~iql_torch.train.TrainResult` of the run so far."""

    def progress(self) -> tuple[float, str]:
        """``(fraction done, text)`` for a progress bar."""


@dataclass(frozen=True)
class Checkpoint:
    """Where and how often :func:`train_tabular` writes checkpoints, and whether it resumes one.

    Attributes:
        path: the checkpoint file (written atomically; a directory is refused).
        every: env steps (the busiest env's) between two writes, at the end of a chunk of
            episodes (the last write is at the run's end).
        resume: continue the run in ``path`` (its ``config`` and backend must be this run's).
        config: the run's settings as a dict, recorded in the file and compared on resume.
        stop_after: stop once that many steps were taken in this call (for tests and
            ``--stop-after``): the result is then the state so far, with ``stopped`` set.

    Example:
        >>> Checkpoint("ck.pt", every=100).path
        PosixPath('ck.pt')
    """

    path: Path
    every: int = 20000
    resume: bool = False
    config: dict = field(default_factory=dict)
    stop_after: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "path", Path(self.path))
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 1:
            raise ValueError(f"checkpoint-every must be >= 1 step, got {self.every}")


def subset_problem(problem: GridProblem, index) -> GridProblem:
    """The envs ``index`` of a problem as a problem of their own (sharing the map tables).

    Example:
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=[(0, 0), (1, 0), (2, 0)], goals=(2, 2))
        >>> subset_problem(p, [2, 0]).start_cell.tolist()
        [2, 0]
    """
    idx = torch.as_tensor(index, dtype=torch.int64, device=problem.device)
    b = problem.batch
    changes = {}
    for f in dataclasses.fields(problem):
        if f.name in ("tables", "obstacles"):  # shared by every env
            continue
        v = getattr(problem, f.name)
        if isinstance(v, torch.Tensor) and v.dim() > 0 and v.shape[0] == b:
            changes[f.name] = v[idx]
        elif isinstance(v, list) and len(v) == b:  # per-env labels
            changes[f.name] = [v[int(i)] for i in idx.tolist()]
    return dataclasses.replace(problem, **changes)


def train_tabular(
    problem: GridProblem,
    algos: "str | AlgoConfig | Sequence[str | AlgoConfig]" = "iql",
    settings: TrainSettings | None = None,
    *,
    seed=0,
    backend: str = "auto",
    capture: str | None = None,
    progress: Progress | None = None,
    checkpoint: "Checkpoint | str | Path | None" = None,
    rules: HeuristicRules | None = None,
    groups: Sequence[Sequence[int]] | None = None,
    chunks: int = 1,
) -> TrainResult:
    """Train a batch of tabular learners on the chosen backend; identical numbers on either.

    Args:
        problem: the batch of grid problems (:class:`~iql_torch.world.problem.GridProblem`).
        algos: a name (``"cql"``, ``"sarsa"``, ``"iql"``, ablation names), an
            :class:`~iql_torch.learn.AlgoConfig`, or one per env.
        settings: :class:`~iql_torch.train.TrainSettings` (default: its defaults).
        seed: an int (env b gets ``seed + b``) or per-env seeds.
        backend: ``"auto"`` / ``"torch"`` / ``"native"`` (:func:`~iql_torch.train.resolve_backend`;
            on resume, ``"auto"`` is the checkpoint's backend).
        capture: None, or ``"cuda-graph"`` / ``"compile"``: the torch loop in the sync-free
            mode (blocks of :data:`~iql_torch.train.SYNC_EVERY` steps) with captured blocks;
            ``backend="auto"`` then means torch.
        progress: ``progress(fraction, text)``, called now and then, last with 1.0.
        checkpoint: a :class:`Checkpoint` (or a path: ``Checkpoint(path)``): periodic
            checkpoints and exact resume; Ctrl-C (or a KeyboardInterrupt raised by
            ``progress``) writes one of the state after the last chunk and raises
            :class:`~iql_torch.train.TrainingInterrupted`.
        rules: the heuristic rule set (default: the reconstruction of the paper's).
        groups, chunks: env index groups (e.g. one per algorithm), each trained as
            ``chunks`` sub-batches one after another on the native backend, which gives
            per-group wall times (``result.chunk_times``). Default: one run of all envs.

    Raises:
        MemoryLimitError: the run's estimated memory exceeds what is available
            (:func:`~iql_torch.train.check_memory`), before anything is allocated.

    Example:
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=3)
        >>> s = TrainSettings(max_episodes=20)
        >>> a = train_tabular(p, ["iql", "cql", "sarsa"], s, backend="torch")
        >>> b = train_tabular(p, ["iql", "cql", "sarsa"], s, groups=[[0], [1, 2]])
        >>> bool(torch.equal(a.q, b.q)), a.backend
        (True, 'torch')
    """
    settings = settings or TrainSettings()
    if capture is not None and capture not in ("cuda-graph", "compile"):
        raise ValueError(f"capture must be None, 'cuda-graph' or 'compile', got {capture!r}")
    b = problem.batch
    cfgs = resolve_algos(algos, b)
    seeds = per_env_seeds(seed, b).cpu().tolist()
    if checkpoint is not None:
        ck = checkpoint if isinstance(checkpoint, Checkpoint) else Checkpoint(checkpoint)
        return _train_checkpointed(problem, cfgs, settings, seeds, ck, backend, capture, progress, rules)
    used, graph = plan_run(problem, settings, backend, capture, configs=cfgs, rules=rules)
    if used == "torch":
        loop = TorchLoop(problem, cfgs, settings, seed=seeds, rules=rules, **graph)  # its checks before any progress
        if progress is not None:
            progress(0.0, "")
        res = loop.run(progress=progress, check_every=64)
        if progress is not None:
            progress(1.0, _done_text(res.metrics["converged"], b))
        return res
    return _train_native_parts(problem, cfgs, settings, seeds, rules, progress, groups, chunks)


def _split(groups: Sequence[Sequence[int]], per_group: int) -> list[list[int]]:
    """Each group cut into ``per_group`` contiguous parts (fewer for a small group), sizes within one."""
    out = []
    for g in groups:
        g = list(g)
        if not g:
            continue
        k = max(1, min(per_group, len(g)))
        q, r = divmod(len(g), k)
        cuts = [i * q + min(i, r) for i in range(k + 1)]
        out += [g[cuts[i] : cuts[i + 1]] for i in range(k)]
    return out


def _train_native_parts(problem, cfgs, settings, seeds, rules, progress, groups, chunks) -> TrainResult:
    """The native loop over sub-batches (``groups`` x ``chunks``), one after another, merged in env order."""
    b = problem.batch
    parts = _split(groups if groups is not None else [list(range(b))], chunks)
    if sorted(i for p in parts for i in p) != list(range(b)):
        raise ValueError("groups must cover every env exactly once")
    results, times, done, converged = [], [], 0, 0
    deadline = Deadline(settings.time_limit)  # the batch's, over its sub-batches
    if progress is not None:
        progress(0.0, f"runs 0/{b}" + ("" if len(parts) == 1 else f" ({len(parts)} native sub-batches)"))
    for part in parts:
        t0 = time.perf_counter()
        run = NativeLoop(subset_problem(problem, part), [cfgs[i] for i in part], settings, [seeds[i] for i in part],
                         rules)
        on_chunk = None
        if progress is not None:
            def on_chunk(frac, _text, run=run, done=done, converged=converged, n=len(part)):
                fin, conv = int((run.column("finished") != 0).sum()), int((run.column("converged") != 0).sum())
                progress((done + frac * n) / b, f"episode {run.episodes_done}/{settings.max_episodes}, "
                         f"runs finished {done + fin}/{b}, converged {converged + conv}")
        # one part keeps its own clock (started once the loop is built); sub-batches share the batch's
        r = run.run(on_chunk, time_left=None if deadline.limit is None or len(parts) == 1 else deadline.left())
        times.append((part, time.perf_counter() - t0))
        results.append((part, r))
        done += len(part)
        converged += int(r.metrics["converged"].sum())
        if progress is not None:
            progress(done / b, f"runs {done}/{b}, converged {converged}")
    return _merge(problem, cfgs, settings, results, times)


def _done_text(converged: torch.Tensor, b: int) -> str:
    return f"runs {b}/{b}, converged {int(converged.sum())}"


def _merge(problem, cfgs, settings, results, times) -> TrainResult:
    """One TrainResult from sub-batch results, in env order.

    An env's numbers and its greedy rollout do not depend on its batch, so the pieces are
    put together as they are: per-episode histories padded with zeros (episodes not run)
    to the widest, greedy paths padded with each path's last cell.
    """
    wall = sum(t for _, t in times)
    names, asdict = [c.name for c in cfgs], dataclasses.asdict(settings)
    if len(results) == 1 and results[0][0] == list(range(problem.batch)):
        r = results[0][1]
        return TrainResult(r.q, names, r.metrics, r.greedy, wall, asdict, r.time_cut, "native", times)
    order = torch.empty(problem.batch, dtype=torch.int64)
    pos = 0
    for part, _ in results:
        order[torch.as_tensor(part)] = torch.arange(pos, pos + len(part))
        pos += len(part)

    def cat(ts: list[torch.Tensor], edge: bool = False) -> torch.Tensor:
        if ts[0].dim() > 1:  # [n, T]: pad each to the widest T
            w = max(t.shape[1] for t in ts)
            ts = [torch.cat([t, t[:, -1:].expand(-1, w - t.shape[1]) if edge else t.new_zeros(len(t), w - t.shape[1])], 1)
                  for t in ts]  # (an empty history: a sub-batch the time limit never started)
        return torch.cat(ts)[order]

    q = torch.cat([r.q for _, r in results])[order]
    metrics = {k: cat([r.metrics[k] for _, r in results]) for k in results[0][1].metrics}
    gs = [r.greedy for _, r in results]
    greedy = GreedyPaths(cat([g.cells for g in gs], edge=True), cat([g.reached for g in gs]),
                         cat([g.moves for g in gs]), cat([g.octile for g in gs]))
    return TrainResult(q, names, metrics, greedy, wall, asdict, any(r.time_cut for _, r in results), "native", times)


def _open(ck: Checkpoint, problem, cfgs, settings, seeds, backend, capture, rules) -> tuple[TrainLoop, bool]:
    """The loop of a checkpointed run: fresh, or resumed from ``ck.path`` (checked against this
    run first); and whether a checkpoint of it is on disk."""
    data = None
    if ck.resume:
        data = load_checkpoint(ck.path)
        check_checkpoint_config(data["config"], ck.config, ck.path)
        if backend == "auto" and capture is None:  # a captured run is the torch loop
            backend = data["backend"]
    used, graph = plan_run(problem, settings, backend, capture, configs=cfgs, rules=rules)
    if data is not None and "q_init" in data:
        now = q_init_record(cfgs)
        if data["q_init"] != now:
            raise ValueError(f"{ck.path} was written by a run with q_init {data['q_init']}; this run has {now}")
    if data is not None and data["backend"] != used:
        raise ValueError(f"{ck.path} was written by the {data['backend']} backend; this run uses {used} "
                         f"(resume it with --backend {data['backend']})")
    if used == "native":
        loop = NativeLoop(problem, cfgs, settings, seeds, rules)
    else:
        loop = TorchLoop(problem, cfgs, settings, seed=seeds, rules=rules, **graph)
    loop.start()
    if data is not None:
        validate_state(used, data["state"], problem, settings, ck.path)
        _check_fixed_entries(data["state"], loop.state_dict(), ck.path)
        try:
            loop.load_state_dict(data["state"])
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{ck.path}: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    return loop, data is not None


def _train_checkpointed(problem, cfgs, settings, seeds, ck: Checkpoint, backend, capture, progress, rules) -> TrainResult:
    """Advance a loop in chunks of episodes, writing ``ck`` every ``ck.every`` steps; exact resume.

    Chunks double from :data:`FIRST_CHUNK` while one takes under half a second; the
    settings' ``time_limit`` (training time, a resumed run's before included) ends the run
    with its result (``time_cut``) after the chunk that passes it.
    """
    loop, on_disk = _open(ck, problem, cfgs, settings, seeds, backend, capture, rules)
    native = isinstance(loop, NativeLoop)
    report = (lambda: None) if progress is None else (lambda: progress(*loop.progress()))  # noqa: E731
    begin = saved = loop.steps_done
    deadline = Deadline(settings.time_limit, loop.wall_time)
    chunk = FIRST_CHUNK["native" if native else "torch"]
    consistent = True  # False while a chunk runs: a KeyboardInterrupt then may leave a half-done step
    with _deferred_sigint() as sigint:
        try:
            report()
            while not loop.done and not loop.time_cut:
                if ck.stop_after is not None and loop.steps_done - begin >= ck.stop_after:
                    break
                consistent = False
                t0 = time.perf_counter()
                loop.advance(chunk)
                if time.perf_counter() - t0 < 0.5:
                    chunk *= 2
                if native:  # the torch loop checks its own time limit
                    loop.time_cut = deadline.over() and not loop.done
                consistent = True
                if loop.steps_done - saved >= ck.every:
                    save_checkpoint(ck.path, loop, ck.config)
                    saved, on_disk = loop.steps_done, True
                report()
                if sigint:
                    raise KeyboardInterrupt
        except KeyboardInterrupt:
            if consistent:
                save_checkpoint(ck.path, loop, ck.config)
                saved, on_disk = loop.steps_done, True
            if not on_disk:
                raise
            raise TrainingInterrupted(ck.path, saved) from None
    save_checkpoint(ck.path, loop, ck.config)
    res = loop.result()
    res.stopped = not loop.done and not loop.time_cut
    if progress is not None and not res.stopped:
        progress(1.0, _done_text(res.metrics["converged"], problem.batch))
    return res

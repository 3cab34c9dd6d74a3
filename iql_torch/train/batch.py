"""Train a batch on the backend :func:`~iql_torch.train.resolve_backend` picks.

* :func:`train_batch` -- train a batch (as one run or in sub-batches) and return a
  :class:`BatchRun` with the result and per-sub-batch wall times;
* :func:`subset_problem` -- some envs of a problem as a problem of their own.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence

import torch

from iql_torch.learn import AlgoConfig, GreedyPaths, resolve_algos
from iql_torch.world import GridProblem

from .backend import plan_run
from .loop import TorchLoop
from .native import NativeLoop
from .results import TrainResult
from .settings import Deadline, TrainSettings, per_env_seeds

__all__ = ["BatchRun", "train_batch", "subset_problem"]


def subset_problem(problem: GridProblem, index) -> GridProblem:
    """The envs ``index`` of a problem as a problem of their own (sharing the map tables).

    Example:
        >>> import torch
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


@dataclass
class BatchRun:
    """One trained batch: the result, the backend used and per-sub-batch wall times.

    Attributes:
        result: the :class:`~iql_torch.train.TrainResult` of the whole batch.
        backend: ``"native"`` or ``"torch"``.
        wall_time: training seconds of the whole batch (sum over sub-batches).
        chunk_times: ``[(env indices, seconds), ...]``, one per sub-batch (one entry when
            the batch ran as one batched run).

    Example:
        >>> r = BatchRun(None, "native", 3.0, [([0, 1], 1.0), ([2, 3], 2.0)])
        >>> r.wall_per_env([2, 3]), r.own_wall_per_env([0, 1]), r.own_wall_per_env([1, 2])
        (1.0, 0.5, None)
    """

    result: TrainResult
    backend: str
    wall_time: float
    chunk_times: list = field(default_factory=list)

    def wall_per_env(self, index: Iterable[int]) -> float:
        """Seconds per env over envs ``index``: their sub-batches' time, shared out per env.

        With one sub-batch this is the batch's time / B for every env (amortized).

        Example:
            >>> BatchRun(None, "torch", 2.0, [([0, 1, 2, 3], 2.0)]).wall_per_env([0])
            0.5
        """
        want = set(int(i) for i in index)
        t = n = 0.0
        for envs, secs in self.chunk_times:
            k = len(want.intersection(envs))
            if k:
                t += secs * k / len(envs)
                n += k
        return t / n if n else float("nan")

    def own_wall_per_env(self, index: Iterable[int]) -> float | None:
        """Seconds per env of envs ``index`` when they were trained on their own, else None.

        "On their own": every sub-batch holding one of them holds none of the other envs;
        the result is then those sub-batches' time / the envs (a measured time). None when
        they shared a sub-batch with other envs (e.g. one batched run of several
        algorithms), where only the amortized :meth:`wall_per_env` is known.

        Example:
            >>> r = BatchRun(None, "native", 3.0, [([0, 1, 2, 3], 3.0)])
            >>> r.own_wall_per_env([0, 1]), r.own_wall_per_env([0, 1, 2, 3])
            (None, 0.75)
        """
        want = set(int(i) for i in index)
        t = 0.0
        for envs, secs in self.chunk_times:
            hit = want.intersection(envs)
            if hit and len(hit) != len(envs):
                return None
            if hit:
                t += secs
        return t / len(want) if want else None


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


def train_batch(
    problem: GridProblem,
    configs: "Sequence[AlgoConfig | str]",
    settings: TrainSettings,
    seeds,
    *,
    backend: str = "auto",
    progress: "Callable[[float, str], None] | None" = None,
    groups: Sequence[Sequence[int]] | None = None,
    chunks: int = 1,
    capture: str = "none",
) -> BatchRun:
    """Train a batch on the chosen backend; identical numbers on either.

    Args:
        problem, configs, settings, seeds: as for :class:`~iql_torch.train.TorchLoop`.
        backend: ``auto`` / ``torch`` / ``native`` (see :func:`resolve_backend`).
        progress: ``progress(fraction, text)``, called now and then.
        groups: env index groups (e.g. one per algorithm); on the native backend each
            group is run as ``chunks`` sub-batches, one after another, which gives
            per-group wall times. Default: one group of all envs, so with ``chunks=1``
            the whole batch is one native run (progress after each chunk of episodes).
        chunks: sub-batches per group (native only; the torch backend always trains
            the batch as one lockstep run and reports progress as it goes).
        capture: ``"none"``, or ``"cuda-graph"`` / ``"compile"``: the torch backend in
            the sync-free mode (blocks of :data:`~iql_torch.train.SYNC_EVERY` steps) with
            captured blocks; ``backend="auto"`` then means torch.

    Raises:
        MemoryLimitError: the run's estimated memory exceeds what is available
            (:func:`~iql_torch.train.check_memory`), before anything is allocated.

    Example:
        >>> import torch
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=3)
        >>> s = TrainSettings(max_episodes=20)
        >>> a = train_batch(p, ["iql", "cql", "sarsa"], s, 0, backend="torch")
        >>> b = train_batch(p, ["iql", "cql", "sarsa"], s, 0, groups=[[0], [1, 2]])
        >>> bool(torch.equal(a.result.q, b.result.q))
        True
    """
    b = problem.batch
    cfgs = resolve_algos(list(configs) if not isinstance(configs, (str, AlgoConfig)) else configs, b)
    seed_t = per_env_seeds(seeds, b).cpu()
    used, graph = plan_run(problem, settings, backend, capture, configs=cfgs)
    if used == "torch":
        trainer = TorchLoop(problem, cfgs, settings, seed=seed_t.tolist(), backend="torch", **graph)
        cb = None
        if progress is not None:
            progress(0.0, "")

            def cb(tr):
                progress(*_torch_progress(tr))

        res = trainer.run(progress=cb, check_every=64)
        if progress is not None:
            progress(1.0, _done_text(res.metrics["converged"], b))
        return BatchRun(res, "torch", res.wall_time, [(list(range(b)), res.wall_time)])

    parts = _split(groups if groups is not None else [list(range(b))], chunks)
    if sorted(i for p in parts for i in p) != list(range(b)):
        raise ValueError("groups must cover every env exactly once")
    results, times, done = [], [], 0
    converged = 0
    deadline = Deadline(settings.time_limit)  # the batch's, over its sub-batches
    if progress is not None:
        progress(0.0, f"runs 0/{b}" + ("" if len(parts) == 1 else f" ({len(parts)} native sub-batches)"))
    for part in parts:
        sub = subset_problem(problem, part)
        t0 = time.perf_counter()
        run = NativeLoop(sub, [cfgs[i] for i in part], settings, seeds=seed_t[part].tolist())
        on_chunk = None
        if progress is not None:
            def on_chunk(nr, done=done, converged=converged, n=len(part)):
                fin, conv = int((nr.column("finished") != 0).sum()), int((nr.column("converged") != 0).sum())
                progress((done + nr.progress() * n) / b, f"episode {nr.episodes_done}/{settings.max_episodes}, "
                         f"runs finished {done + fin}/{b}, converged {converged + conv}")
        r = run.run(on_chunk, time_left=None if deadline.limit is None else deadline.left())
        times.append((part, time.perf_counter() - t0))
        results.append((part, r))
        done += len(part)
        converged += int(r.metrics["converged"].sum())
        if progress is not None:
            progress(done / b, f"runs {done}/{b}, converged {converged}")
    res = _merge(problem, cfgs, settings, results, sum(t for _, t in times))
    return BatchRun(res, "native", res.wall_time, times)


def _torch_progress(trainer: TorchLoop) -> tuple[float, str]:
    tr = trainer.tracker
    e = tr.max_episodes
    used = (tr.episode - 1).clamp(0, e).to(torch.float64) / e
    if tr.max_env_steps is not None:  # or the share of the step budget, where more
        used = torch.maximum(used, tr.total_steps.to(torch.float64) / tr.max_env_steps)
    frac = torch.where(tr.finished, 1.0, used)
    done = int(tr.finished.sum())
    return float(frac.mean()), f"runs finished {done}/{tr.finished.numel()}, converged {int(tr.converged.sum())}"


def _done_text(converged: torch.Tensor, b: int) -> str:
    return f"runs {b}/{b}, converged {int(converged.sum())}"


def _merge(problem, cfgs, settings, results, wall) -> TrainResult:
    """One TrainResult from sub-batch results, in env order.

    An env's numbers and its greedy rollout do not depend on its batch, so the pieces are
    put together as they are: per-episode histories padded with zeros (episodes not run)
    to the widest, greedy paths padded with each path's last cell.
    """
    if len(results) == 1 and results[0][0] == list(range(problem.batch)):
        r = results[0][1]
        return TrainResult(r.q, [c.name for c in cfgs], r.metrics, r.greedy, wall, dataclasses.asdict(settings),
                           r.time_cut)
    b = problem.batch
    order = torch.empty(b, dtype=torch.int64)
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
    return TrainResult(q, [c.name for c in cfgs], metrics, greedy, wall, dataclasses.asdict(settings),
                       any(r.time_cut for _, r in results))
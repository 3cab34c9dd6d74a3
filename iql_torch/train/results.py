"""What a training run produced: :class:`TrainResult`, assembled alike by every driver.

Example:
    >>> import torch
    >>> from iql_torch.learn import EpisodeTracker, resolve_algos
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(1, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 0))
    >>> tr = EpisodeTracker(1, p.n_cells, p.width, p.n_actions, max_episodes=3, repeat=10)
    >>> q = torch.zeros(1, p.n_cells, p.n_actions)
    >>> r = make_result(q, resolve_algos("cql", 1), tr, p, p.start_cell, 0.0, TrainSettings(max_episodes=3))
    >>> r.algos, r.metrics["episodes"].tolist(), r.greedy.reached.tolist()
    (['cql'], [0], [True])
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Iterable

import torch

from iql_torch.learn import GreedyPaths, greedy_paths
from iql_torch.world import GridProblem

from .settings import TrainSettings

__all__ = ["TrainResult", "make_result"]


@dataclass
class TrainResult:
    """What a training run produced, per env.

    Attributes:
        q: the final Q-tables [B, S, A].
        algos: the env's algorithm names.
        metrics: per-env tensors: ``converged``, ``converged_episode`` (-1 if not),
            ``episodes`` (run), ``successes``, ``total_steps``, ``repeated_moves`` and
            ``repeated_octile`` (the last successful path, i.e. the repeated one at
            convergence), and ``steps_history`` / ``success_history`` [B, E] if recorded (E: the most
            episodes any env ran); with a ``time_limit``, ``time_limited`` (bool: the env had
            not finished when the time limit stopped the run).
        greedy: :class:`~iql_torch.learn.GreedyPaths` of the final greedy policies.
        wall_time: seconds of training (without the final rollout).
        settings: the run's :class:`~iql_torch.train.TrainSettings` as a dict.
        time_cut: whether the time limit stopped the run (``settings["time_limit"]``).
        backend: the loop that trained it, ``"torch"`` or ``"native"``.
        chunk_times: ``[(env indices, seconds), ...]``, one per sub-batch trained on its
            own (one entry when the batch ran as one run; empty if not recorded).
        stopped: the run was stopped before its end (a checkpoint's ``stop_after``): the
            result of the state so far, which its checkpoint continues.

    Example:
        >>> from iql_torch.world import GridProblem
        >>> from iql_torch.train import TorchLoop
        >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
        >>> r = TorchLoop(p, "iql", TrainSettings(max_episodes=5)).run()
        >>> r.algos, sorted(r.metrics)[:3], r.q.shape
        (['iql'], ['converged', 'converged_episode', 'episodes'], torch.Size([1, 4, 8]))
    """

    q: torch.Tensor
    algos: list[str]
    metrics: dict[str, torch.Tensor]
    greedy: GreedyPaths
    wall_time: float
    settings: dict = field(default_factory=dict)
    time_cut: bool = False
    backend: str = "torch"
    chunk_times: list = field(default_factory=list)
    stopped: bool = False

    def wall_per_env(self, index: Iterable[int]) -> float:
        """Seconds per env over envs ``index``: their sub-batches' time, shared out per env.

        With one sub-batch this is the batch's time / B for every env (amortized).

        Example:
            >>> r = TrainResult(None, [], {}, None, 3.0, chunk_times=[([0, 1], 1.0), ([2, 3], 2.0)])
            >>> r.wall_per_env([2, 3]), r.wall_per_env([0])
            (1.0, 0.5)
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
            >>> r = TrainResult(None, [], {}, None, 3.0, chunk_times=[([0, 1, 2, 3], 3.0)])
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


def make_result(q, configs, tracker, problem: GridProblem, cell, wall_time: float,
                settings: TrainSettings, copy: bool = True, time_cut: bool = False,
                backend: str = "torch") -> TrainResult:
    """Assemble a :class:`TrainResult` (shared by every driver, so all report alike).

    ``tracker`` is an :class:`~iql_torch.learn.EpisodeTracker` or anything with
    its metric attributes (the native driver passes its own). Random-start envs are
    rolled out greedily from their lowest-numbered start candidate (a fixed,
    driver-independent choice). ``copy=False`` hands the given tensors over instead of
    cloning them (a driver whose state ends with the run). ``time_cut``: the time limit
    stopped the run; with ``settings.time_limit`` the metric ``time_limited`` is then
    the envs not ``tracker.finished`` (else all False). ``backend``: the loop's name.

    Example:
        >>> from iql_torch.learn import EpisodeTracker, resolve_algos
        >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
        >>> q = torch.zeros(1, 3, 8); q[0, :, 0] = 1.0  # always east
        >>> tr = EpisodeTracker(1, 3, 3, 8, max_episodes=4, repeat=10, history=False)
        >>> r = make_result(q, resolve_algos("iql", 1), tr, p, p.start_cell, 1.5, TrainSettings(max_episodes=4))
        >>> r.greedy.moves.tolist(), "steps_history" in r.metrics, r.settings["max_episodes"]
        ([2], False, 4)
    """
    tr = tracker
    keep = (lambda t: t.clone()) if copy else (lambda t: t)  # noqa: E731
    m = {
        "converged": keep(tr.converged),
        "converged_episode": keep(tr.converged_episode),
        "episodes": keep(tr.episodes_run),
        "successes": keep(tr.successes),
        "total_steps": keep(tr.total_steps),
        "repeated_moves": keep(tr.last_moves),
        "repeated_octile": keep(tr.last_octile),
    }
    if settings.time_limit is not None:
        m["time_limited"] = ~tr.finished if time_cut else torch.zeros_like(tr.finished)
    if tr.history:  # [B, the most episodes any env ran]: storage past that is empty, whatever the driver
        n = int(m["episodes"].max()) if m["episodes"].numel() else 0
        m["steps_history"] = keep(tr.steps_history[:, :n].contiguous())
        m["success_history"] = keep(tr.success_history[:, :n].contiguous())
    problem.check_fixed_goals("a TrainResult (greedy paths to each env's goal)")
    start = problem.start_cell
    if bool((start < 0).any()):
        start = torch.where(start < 0, problem.start_candidates.to(torch.int8).argmax(-1), start)
    greedy = greedy_paths(q, problem, start)
    return TrainResult(keep(q), [c.name for c in configs], m, greedy, wall_time, asdict(settings), time_cut, backend,
                       [(list(range(problem.batch)), wall_time)])

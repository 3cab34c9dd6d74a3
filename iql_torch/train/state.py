"""The torch loop's state: one dataclass (:class:`LoopState`) and the per-env :class:`Phase`.

Everything that changes while the torch loop trains is a field of :class:`LoopState`
(directly, or inside its tracker and learner), so that its checkpoint
(:meth:`LoopState.state_dict`) and the storage a captured block must keep fixed
(:meth:`LoopState.tensors`) are derived from the fields alone. :class:`StepTables` holds
the step's lookup tables, built with the state but constant (no checkpoint).

Example:
    >>> import torch
    >>> from iql_torch.learn import resolve_algos
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=2)
    >>> cfgs = resolve_algos(["cql", "iql"], 2)
    >>> s = LoopState.new(p, cfgs, TrainSettings(max_episodes=5), count_visits=True)
    >>> s.phase.tolist(), s.q.shape, "learner.memory.length" in s.state_dict()
    ([0, 0], torch.Size([2, 9, 8]), True)
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass
from typing import Iterator, Sequence

import torch

from iql_torch.core.bits import pack
from iql_torch.core.explore import GoalHeadings, HeuristicTable
from iql_torch.learn import AlgoConfig, EpisodeTracker, Explorer, TDLearner, init_q
from iql_torch.world import GridProblem

from .settings import TrainSettings

__all__ = ["Phase", "LoopState", "StepTables"]


class Phase(enum.IntEnum):
    """Where each env of the torch loop stands: ``LoopState.phase``, int8 [B].

    * ``ACTING``: in an episode; each step it picks an action, moves and learns.
    * ``FINISHED``: stopped learning (converged with ``stop_on_converge``, or out of
      episodes: the tracker's stop rule); final.
    * ``SWEEPING``: its episode ended at the goal with backtracking and is booked; its
      chain waits for its reverse sweep (the host loop sweeps the waiting envs
      together) or is being swept, one chain position per step (the sync-free loop).
      ``LoopState.sweep_pos`` is the next chain position to update.
    * ``SWEPT``: its sweep is done (sync-free loop); it starts again at the next booking.
    * ``ENDED``: its episode ended away from the goal (a truncation), not booked yet.
    * ``ENDED_AT_GOAL``: its episode ended at the goal, not booked yet.

    Transitions: a step takes ``ACTING`` to ``ENDED`` / ``ENDED_AT_GOAL``. A booking
    (every step in the host loop, every ``sync_every`` steps in the sync-free loop) runs
    the stop rule on those and takes them to ``ACTING`` (the next episode starts),
    ``FINISHED``, or, at the goal with backtracking, ``SWEEPING``. The sweep takes
    ``SWEEPING`` to ``SWEPT``; the host loop's batched sweep, or the sync-free loop's
    next booking, takes ``SWEEPING`` / ``SWEPT`` to ``ACTING`` or ``FINISHED``.

    The values are ordered so that the loop's masks are one comparison each:
    ``phase >= ENDED`` (episode ends to book) and ``phase >= SWEEPING`` (envs that wait,
    for their sweep or their booking).

    Example:
        >>> [p.name for p in Phase if p >= Phase.SWEEPING]
        ['SWEEPING', 'SWEPT', 'ENDED', 'ENDED_AT_GOAL']
    """

    ACTING = 0
    FINISHED = 1
    SWEEPING = 2
    SWEPT = 3
    ENDED = 4
    ENDED_AT_GOAL = 5


# (checkpoint key, owner, attribute, tensor) of one state tensor
Slot = tuple[str, object, str, torch.Tensor]


@dataclass
class LoopState:
    """Everything the torch loop changes while it trains (B envs, S cells, A actions).

    Attributes:
        q: float32 [B, S, A] Q-tables.
        cell: int64 [B] current cells.
        t: int64 [B] steps taken in the current episode.
        counter: int64 [B] steps taken in all (keys each env's random stream).
        phase: int8 [B] :class:`Phase` of each env.
        sweep_pos: int64 [B] the next chain position of a ``SWEEPING`` env's sweep
            (-1 elsewhere).
        tracker: the :class:`~iql_torch.learn.EpisodeTracker` (visits, path
            identity, the stop rule, metrics).
        learner: the :class:`~iql_torch.learn.TDLearner` (SARSA's pending update,
            the backtracking chains, the planning model and queue when some env plans;
            its per-env step sizes ride along).
        steps_done: lockstep steps taken.
        wall_time: seconds spent training.

    Example:
        >>> import torch
        >>> from iql_torch.learn import resolve_algos
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
        >>> a = LoopState.new(p, resolve_algos("cql", 1), TrainSettings(), count_visits=False)
        >>> b = LoopState.new(p, resolve_algos("cql", 1), TrainSettings(), count_visits=False)
        >>> a.q += 1.0; a.steps_done = 3
        >>> b.load_state_dict(a.state_dict())
        >>> bool(torch.equal(b.q, a.q)), b.steps_done
        (True, 3)
    """

    q: torch.Tensor
    cell: torch.Tensor
    t: torch.Tensor
    counter: torch.Tensor
    phase: torch.Tensor
    sweep_pos: torch.Tensor
    tracker: EpisodeTracker
    learner: TDLearner
    steps_done: int = 0
    wall_time: float = 0.0

    @classmethod
    def new(cls, problem: GridProblem, configs: Sequence[AlgoConfig], settings: TrainSettings, *,
            count_visits: bool, headings: GoalHeadings | None = None) -> "LoopState":
        """A fresh state for ``problem``: Q at each config's ``q_init``, every env ``ACTING``
        (at cell 0: the trainer starts the first episodes).

        ``count_visits``: keep per-episode visit counts (the heuristic reads them);
        ``headings``: the goal headings the tracker looks up (built if None).
        """
        b, dev = problem.batch, problem.device
        cap = int(problem.max_steps.max())
        s = settings
        tracker = EpisodeTracker(
            b, problem.n_cells, problem.width, problem.n_actions, s.max_episodes, s.repeat,
            s.stop_on_converge, s.history, dev, count_visits=count_visits, max_visits=cap + 1,
            headings=headings, max_env_steps=s.max_env_steps,
        )
        i64 = lambda: torch.zeros(b, dtype=torch.int64, device=dev)  # noqa: E731
        return cls(
            q=init_q(configs, problem.n_cells, problem.n_actions, dev, problem=problem),
            cell=i64(), t=i64(), counter=i64(),
            phase=torch.full((b,), int(Phase.ACTING), dtype=torch.int8, device=dev),
            sweep_pos=torch.full((b,), -1, dtype=torch.int64, device=dev),
            tracker=tracker,
            learner=TDLearner(configs, cap, dev, n_cells=problem.n_cells, problem=problem, n_actions=problem.n_actions),
        )

    def tensors(self) -> list[Slot]:
        """``(key, owner, attribute, tensor)`` of every state tensor, in field order.

        A tensor field is itself; the tracker and the learner give their public tensor
        attributes and the fields of their dataclasses (path, streak, chains). These
        are the checkpoint's tensors and the storage a captured block keeps fixed.

        Example:
            >>> import torch
            >>> from iql_torch.learn import resolve_algos
            >>> from iql_torch.world import GridProblem
            >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
            >>> s = LoopState.new(p, resolve_algos("iql", 1), TrainSettings(), count_visits=True)
            >>> [k for k, *_ in s.tensors()][:7]
            ['q', 'cell', 't', 'counter', 'phase', 'sweep_pos', 'tracker.episode']
        """
        out: list[Slot] = []
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, torch.Tensor):
                out.append((f.name, self, f.name, v))
            elif isinstance(v, (EpisodeTracker, TDLearner)):
                out += _members(f.name, v)
        return out

    def state_dict(self) -> dict:
        """Clones of every state tensor (:meth:`tensors`' keys), ``steps_done`` and ``wall_time``."""
        out = {name: v for name, v in self._scalars()}
        out.update({key: v.clone() for key, _, _, v in self.tensors()})
        return out

    def load_state_dict(self, state: dict) -> None:
        """Copy :meth:`state_dict` output into this state (same keys, shapes and dtypes), in place."""
        expected = {name for name, _ in self._scalars()} | {key for key, *_ in self.tensors()}  # no clones
        saved = state.get("tracker.steps_history")
        if isinstance(saved, torch.Tensor) and saved.dim() == 2 and self.tracker.history:
            self.tracker.set_history_capacity(saved.shape[1])  # the history storage grows as episodes run
        if set(state) != expected:
            raise ValueError(f"checkpoint keys do not match: missing {sorted(expected - set(state))}, "
                             f"unexpected {sorted(set(state) - expected)}")
        for key, _, _, v in self.tensors():
            if state[key].shape != v.shape or state[key].dtype != v.dtype:
                raise ValueError(f"checkpoint entry {key}: {state[key].dtype} {tuple(state[key].shape)} "
                                 f"does not match {v.dtype} {tuple(v.shape)}")
            v.copy_(state[key])
        for name, v in self._scalars():
            setattr(self, name, type(v)(state[name]))

    def _scalars(self) -> list[tuple[str, int | float]]:
        """The plain-number fields (``steps_done``, ``wall_time``)."""
        return [(f.name, getattr(self, f.name)) for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), (int, float))]


def _members(prefix: str, obj) -> Iterator[Slot]:
    """The state tensors of a learn object or core dataclass (public attributes only: ``_`` ones are caches)."""
    names = [f.name for f in dataclasses.fields(obj)] if dataclasses.is_dataclass(obj) else list(vars(obj))
    for k in names:
        if k.startswith("_"):
            continue
        v = getattr(obj, k)
        if isinstance(v, torch.Tensor):
            yield f"{prefix}.{k}", obj, k, v
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            yield from _members(f"{prefix}.{k}", v)


@dataclass
class StepTables:
    """The torch loop's lookup tables (constant) and its epsilon cache.

    Attributes:
        legal_bits: uint8 [M * S] legal moves of every map's cells as bit sets.
        map_base: int64 [B] each env's first row in ``legal_bits`` (None with one map).
        headings: the goal headings of the envs' goals (shared with the tracker).
        heuristic: the tabulated heuristic rules (None without heuristic envs, or
            rules that cannot be tabulated).
        eps: each env's epsilon, cached between episode ends (None: to compute).

    Example:
        >>> import torch
        >>> from iql_torch.learn import Explorer, resolve_algos
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
        >>> t = StepTables.build(p, Explorer(resolve_algos("iql", 1), 8))
        >>> t.legal_bits.tolist(), t.map_base, t.heuristic is not None
        ([193, 112, 7, 28], None, True)
    """

    legal_bits: torch.Tensor
    map_base: torch.Tensor | None
    headings: GoalHeadings
    heuristic: HeuristicTable | None
    eps: torch.Tensor | None = None

    @classmethod
    def build(cls, problem: GridProblem, explorer: Explorer) -> "StepTables":
        """The tables of ``problem`` for the explorer's configs and rules."""
        t = problem.tables
        headings = GoalHeadings(t.n_actions, t.height, t.width, problem.goal_cell)
        return cls(
            legal_bits=pack(t.legal).view(-1),
            map_base=None if t.n_maps == 1 else problem.map_index * t.n_cells,
            headings=headings,
            heuristic=explorer.heuristic_table(t.height, t.width, problem.goal_cell, headings),
        )

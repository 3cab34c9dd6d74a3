"""Env-side transforms: per-env episode state and the backtracking memory.

State lives per batch element and is reset by the ``_reset`` mask, like TorchRL's
``StepCounter``. Both transforms are thin shells over the torch-only
:class:`~iql_torch.learn.agent.EpisodeTracker` and :class:`~iql_torch.core.backtrack.ChainMemory`
that the fused trainer uses too.
"""

from __future__ import annotations

from typing import Iterator

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from iql_torch.learn import EpisodeTracker
from iql_torch.core.backtrack import ChainMemory, ReverseStep, reverse_steps

__all__ = ["EpisodeTracking", "Backtracking"]

_KEYS = ("episode", "converged", "visits", "prev_action", "learning")


def _mask(td: TensorDictBase | None, batch: int, device) -> torch.Tensor:
    m = None if td is None else td.get("_reset", None)
    if m is None:
        return torch.ones(batch, dtype=torch.bool, device=device)
    return m.reshape(batch)


class EpisodeTracking(Transform):
    """Per-env episode index, visit counts, previous action and the paper's stop rule.

    Writes, at every reset and step: ``episode`` (1-based), ``converged``, ``visits``
    (visits to the current cell in this episode, this one included), ``prev_action``
    (the goal heading at an episode's start) and ``learning`` (False once the env has
    finished: converged with ``stop_on_converge``, or out of episodes). An env that has
    finished keeps stepping (TorchRL envs step in lockstep) but is no longer tracked, so
    its metrics stay those of the moment it finished. Metrics: :attr:`tracker`.

    Args:
        batch, n_cells, width, n_actions: the env's sizes.
        max_episodes, repeat, stop_on_converge, history: see ``TrainSettings``.

    Example:
        >>> from iql_torch.rl import GridWorldEnv
        >>> from torchrl.envs import TransformedEnv
        >>> base = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=[2])
        >>> env = TransformedEnv(base, EpisodeTracking.for_env(base))
        >>> env.reset()["episode"].tolist()
        [1, 1]
    """

    def __init__(self, batch: int, n_cells: int, width: int, n_actions: int, *, max_episodes: int = 3000,
                 repeat: int = 10, stop_on_converge: bool = True, history: bool = True, device=None):
        super().__init__(in_keys=[], out_keys=list(_KEYS))
        self.batch, self.width, self.n_actions = batch, width, n_actions
        self.tracker = EpisodeTracker(batch, n_cells, width, n_actions, max_episodes, repeat, stop_on_converge,
                                      history, device)

    @classmethod
    def for_env(cls, env, settings=None) -> "EpisodeTracking":
        """Sized for ``env`` (a ``GridWorldEnv``), with ``TrainSettings`` (default ones)."""
        from iql_torch.train import TrainSettings

        s = settings or TrainSettings()
        return cls(env.batch_size[0], env.n_cells, env.width, env.n_actions, max_episodes=s.max_episodes,
                   repeat=s.repeat, stop_on_converge=s.stop_on_converge, history=s.history, device=env.device)

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        tr = self.tracker
        td.set("episode", tr.episode.clone())
        td.set("converged", tr.converged.clone())
        td.set("visits", tr.visits_here.clone())
        td.set("prev_action", tr.prev_action.clone())
        td.set("learning", ~tr.finished)
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tr = self.tracker
        mask = _mask(tensordict, self.batch, tr.episode.device) & ~tr.finished
        goal = tensordict_reset.get("goal")
        tr.start(mask, tensordict_reset.get("observation"), goal[..., 1] * self.width + goal[..., 0])
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        tr = self.tracker
        live = ~tr.finished
        tr.step(live, tensordict.get("action"), next_tensordict.get("observation"), next_tensordict.get("moved"))
        done = next_tensordict.get("done").reshape(self.batch) & live
        if bool(done.any()):
            tr.end(done, next_tensordict.get("terminated").reshape(self.batch))
        return self._write(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        b, dev = (self.batch,), observation_spec.device
        observation_spec["episode"] = Unbounded(shape=b, dtype=torch.int64, device=dev)
        observation_spec["converged"] = Binary(n=self.batch, shape=b, dtype=torch.bool, device=dev)
        observation_spec["visits"] = Unbounded(shape=b, dtype=torch.int64, device=dev)
        observation_spec["prev_action"] = Categorical(n=self.n_actions, shape=b, dtype=torch.int64, device=dev)
        observation_spec["learning"] = Binary(n=self.batch, shape=b, dtype=torch.bool, device=dev)
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict


class Backtracking(Transform):
    """Keeps each env's chain of (s, a, r) (the memory matrix M) for the reverse sweep.

    On every step, envs that record (``record`` mask, and still ``learning``) append
    ``(observation, action, next reward)``; an env whose episode terminates at the goal
    becomes *ready*. A learner takes the ready envs with :meth:`pop_ready`, sweeps their
    chains in reverse (a tabular learner: ``TDLearner.sweep(..., memory=t.memory)``; a
    neural one: :meth:`reverse_batches`, last transition first) and clears them. Chains
    of truncated episodes are dropped at reset; a ready chain survives the env's
    auto-reset until it has been swept, or is dropped at the next step if nobody swept
    it (a rollout without a learner). A learner must therefore run after every step
    (``frames_per_batch`` = batch size; :class:`TabularLearner` checks it).

    Args:
        record: bool [B], which envs keep chains (True for all by default).
        capacity: the longest chain (the env's step cap).

    Example:
        >>> t = Backtracking(torch.tensor([True, False]), capacity=8)
        >>> t.memory.length.tolist(), t.pop_ready().tolist()
        ([0, 0], [])
    """

    def __init__(self, record: torch.Tensor, capacity: int):
        super().__init__(in_keys=[], out_keys=[])
        self.record = record.to(torch.bool)
        b = self.record.shape[0]
        self.memory = ChainMemory.empty(b, capacity, self.record.device)
        self.ready = torch.zeros(b, dtype=torch.bool, device=self.record.device)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        b = self.record.shape[0]
        learning = tensordict.get("learning", None)
        rec = self.record if learning is None else self.record & learning.reshape(b)
        if bool(self.ready.any()):
            # nobody swept these chains (a plain rollout, no learner): their episodes are over
            self.memory.clear(self.ready)
            self.ready.zero_()
        self.memory.append(rec, tensordict.get("observation"), tensordict.get("action"),
                           next_tensordict.get("reward").reshape(b))
        self.ready |= rec & next_tensordict.get("terminated").reshape(b)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self.memory.clear(_mask(tensordict, self.record.shape[0], self.record.device) & ~self.ready)
        return tensordict_reset

    def pop_ready(self) -> torch.Tensor:
        """int64 [N] envs whose chain ended at the goal and awaits its sweep; marks them taken."""
        rows = self.ready.nonzero().flatten()
        self.ready.zero_()
        return rows

    def reverse_batches(self, rows: torch.Tensor) -> Iterator[ReverseStep]:
        """The chains of ``rows`` as batched transitions, last one first (see ``reverse_steps``)."""
        return reverse_steps(self.memory, rows)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict

"""The env-side transform: per-env episode state (:class:`EpisodeTracking`).

State lives per batch element and is reset by the ``_reset`` mask, like TorchRL's
``StepCounter``. The transform is a thin shell over the torch-only
:class:`~iql_torch.learn.EpisodeTracker` that the fused trainer uses too. It declares the
keys it reads (``in_keys``) and writes (``out_keys``); pass ``in_keys`` / ``out_keys`` to
rename them (see :mod:`iql_torch.rl.keys`). The reverse chains are no env transform: see
:class:`~iql_torch.rl.chains.Backtracking`, applied to collected data.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from iql_torch.learn import EpisodeTracker

from .keys import resolve_keys
from .specs import bookkeeping_specs

__all__ = ["EpisodeTracking", "Bookkeeping"]


def _publish(parent, td: TensorDictBase, moved_key="moved") -> TensorDictBase:
    """Write the base env's book-keeping (``"rng"``, ``moved_key``) into ``td``, where the base is a GridWorldEnv."""
    from .env import GridWorldEnv

    env = None if parent is None else parent.base_env
    if isinstance(env, GridWorldEnv):
        s = env.state
        td.set("rng", torch.stack((s.rng_seed, s.rng_counter), -1))
        td.set(moved_key, env.last_moved)
    return td


class Bookkeeping(Transform):
    """Publish a :class:`~iql_torch.rl.GridWorldEnv`'s book-keeping as keys: ``"rng"`` and ``"moved"``.

    The env's observation spec holds its observations only; its random-stream key
    (``(rng_seed, rng_counter)``, int64 ``[B, 2]``) and the last step's length (float32
    ``[B]``) stay in its state. This transform writes them at every reset and step, and adds
    their specs to the transformed env's observation spec, for code that reads them off the
    data (:class:`EpisodeTracking` publishes them too, so ``make_pipeline``'s env needs no
    extra transform).

    Example:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from iql_torch.rl import GridWorldEnv
        >>> base = GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1), seed=5)
        >>> env = TransformedEnv(base, Bookkeeping())
        >>> "rng" in base.observation_spec.keys(), "rng" in env.observation_spec.keys()
        (False, True)
        >>> out = env.rollout(2, lambda td: td.set("action", torch.tensor([7])))
        >>> out["next", "rng"][0].tolist(), [round(m, 3) for m in out["next", "moved"][0].tolist()]
        ([[5, 1], [5, 2]], [1.414, 0.0])
    """

    def __init__(self):
        super().__init__(in_keys=[], out_keys=["rng", "moved"])

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return _publish(self.parent, tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return _publish(self.parent, next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Add the specs of ``"rng"`` and ``"moved"`` (:func:`~iql_torch.rl.specs.bookkeeping_specs`).

        Example:
            >>> import torch
            >>> from torchrl.envs import TransformedEnv
            >>> from iql_torch.rl import GridWorldEnv
            >>> env = TransformedEnv(GridWorldEnv(torch.zeros(2, 2, dtype=torch.bool), goals=(1, 1)), Bookkeeping())
            >>> env.observation_spec["rng"].shape
            torch.Size([1, 2])
        """
        for key, spec in bookkeeping_specs(observation_spec.shape[0], observation_spec.device).items():
            observation_spec[key] = spec
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """A no-op: the transform acts on env steps and resets only."""
        return tensordict


def _mask(td: TensorDictBase | None, batch: int, device) -> torch.Tensor:
    m = None if td is None else td.get("_reset", None)
    if m is None:
        return torch.ones(batch, dtype=torch.bool, device=device)
    return m.reshape(batch)


class EpisodeTracking(Transform):
    """Per-env episode index, visit counts, previous action and the paper's stop rule.

    Publishes the env's book-keeping, which its observation spec leaves out: ``"rng"``
    (each env's ``(rng_seed, rng_counter)``, what the exploration modules draw with) and
    the ``moved`` role's key (the last step's length, ``env.last_moved``), read off the
    :class:`~iql_torch.rl.GridWorldEnv` at the base of the transformed env. Then it writes,
    at every reset and step: ``episode`` (1-based), ``converged``, ``visits``
    (visits to the current cell in this episode, this one included), ``prev_action``
    (the goal heading at an episode's start) and ``learning`` (False once the env has
    finished: converged with ``stop_on_converge``, or out of episodes). An env that has
    finished keeps stepping (TorchRL envs step in lockstep) but is no longer tracked, so
    its metrics stay those of the moment it finished. Metrics: :attr:`tracker`.

    Args:
        batch, n_cells, width, n_actions: the env's sizes.
        max_episodes, repeat, stop_on_converge, history, max_env_steps: see ``TrainSettings``.
            The env knows nothing of ``max_env_steps``: at the step that spends an env's
            budget this transform sets its ``truncated`` and ``done`` (as ``StepCounter``
            does), so the learner learns it as a truncation, the env finishes and
            ``learning`` turns False (its later steps are not learned from).
        in_keys: the keys read, for the roles :attr:`IN_ROLES` = ``("observation",
            "goal", "action", "moved", "done", "terminated")`` (``goal`` an (x, y) pair;
            ``moved`` the step's length, zero on a bump); default: the role names.
        out_keys: the keys written, for :attr:`OUT_ROLES` = ``("episode", "converged",
            "visits", "prev_action", "learning")``; default: the role names.

    Example:
        >>> from iql_torch.rl import GridWorldEnv
        >>> from torchrl.envs import TransformedEnv
        >>> base = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=[2])
        >>> env = TransformedEnv(base, EpisodeTracking.for_env(base))
        >>> env.reset()["episode"].tolist()
        [1, 1]
        >>> EpisodeTracking.for_env(base, out_keys={"visits": "n_visits"}).out_keys
        ['episode', 'converged', 'n_visits', 'prev_action', 'learning']
    """

    IN_ROLES = ("observation", "goal", "action", "moved", "done", "terminated")
    OUT_ROLES = ("episode", "converged", "visits", "prev_action", "learning")

    def __init__(self, batch: int, n_cells: int, width: int, n_actions: int, *, max_episodes: int = 3000,
                 repeat: int = 10, stop_on_converge: bool = True, history: bool = True, device=None,
                 in_keys=None, out_keys=None, max_env_steps: int | None = None):
        ins = resolve_keys(self.IN_ROLES, in_keys, "EpisodeTracking in_keys")
        outs = resolve_keys(self.OUT_ROLES, out_keys, "EpisodeTracking out_keys")
        super().__init__(in_keys=ins, out_keys=outs)
        self._in, self._out = dict(zip(self.IN_ROLES, ins)), dict(zip(self.OUT_ROLES, outs))
        self.batch, self.width, self.n_actions = batch, width, n_actions
        self.tracker = EpisodeTracker(batch, n_cells, width, n_actions, max_episodes, repeat, stop_on_converge,
                                      history, device, max_env_steps=max_env_steps)

    @classmethod
    def for_env(cls, env, settings=None, **keys) -> "EpisodeTracking":
        """Sized for ``env`` (a ``GridWorldEnv``), with ``TrainSettings`` (default ones).

        ``keys``: ``in_keys`` / ``out_keys``, passed on.

        Example:
            >>> from iql_torch.rl import GridWorldEnv
            >>> from iql_torch.train import TrainSettings
            >>> env = GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1), batch_size=3)
            >>> t = EpisodeTracking.for_env(env, TrainSettings(max_episodes=5))
            >>> t.batch, t.tracker.max_episodes
            (3, 5)
        """
        from iql_torch.train import TrainSettings

        s = settings or TrainSettings()
        return cls(env.batch_size[0], env.n_cells, env.width, env.n_actions, max_episodes=s.max_episodes,
                   repeat=s.repeat, stop_on_converge=s.stop_on_converge, history=s.history, device=env.device,
                   max_env_steps=s.max_env_steps, **keys)

    def _values(self) -> dict:
        """The episode state now, as the tensors :meth:`_write` sets (keyed by role)."""
        tr = self.tracker
        return {"episode": tr.episode.clone(), "converged": tr.converged.clone(), "visits": tr.visits_here.clone(),
                "prev_action": tr.prev_action.clone(), "learning": ~tr.finished}

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        for role, value in self._values().items():
            td.set(self._out[role], value)
        return td

    def resume(self, tracker: EpisodeTracker) -> None:
        """Continue from a saved tracker (e.g. ``copy.deepcopy(t.tracker)`` in a checkpoint).

        The next full reset (no ``"_reset"`` mask, e.g. a ``Collector`` starting) then
        writes the tracker's state as it is instead of starting episodes: use with
        :meth:`GridWorldEnv.restore <iql_torch.rl.GridWorldEnv.restore>` for an exact resume.

        Example:
            >>> import copy
            >>> from iql_torch.rl import GridWorldEnv
            >>> from torchrl.envs import TransformedEnv
            >>> base = GridWorldEnv(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
            >>> t = EpisodeTracking.for_env(base); env = TransformedEnv(base, t)
            >>> td = env.step(env.reset().set("action", torch.tensor([0])))
            >>> saved, state = copy.deepcopy(t.tracker), base.state
            >>> t2 = EpisodeTracking.for_env(base); env2 = TransformedEnv(base, t2)
            >>> t2.resume(saved); base.restore(state)
            >>> env2.reset()["visits"].tolist(), t2.tracker.moves.tolist()    # mid-episode, as saved
            ([1], [1])
        """
        if not isinstance(tracker, EpisodeTracker) or tracker.episode.shape != (self.batch,):
            raise ValueError(f"EpisodeTracking.resume needs an EpisodeTracker of batch {self.batch}")
        self.tracker, self._resuming = tracker, True

    def _publish(self, td: TensorDictBase) -> TensorDictBase:
        return _publish(self.parent, td, self._in["moved"])

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset = self._publish(tensordict_reset)
        tr, k = self.tracker, self._in
        resuming, self._resuming = getattr(self, "_resuming", False), False
        if resuming and (tensordict is None or tensordict.get("_reset", None) is None):
            return self._write(tensordict_reset)
        self._start(_mask(tensordict, self.batch, tr.episode.device), tensordict_reset[k["observation"]],
                    tensordict_reset[k["goal"]])
        return self._write(tensordict_reset)

    def _start(self, mask: torch.Tensor, observation: torch.Tensor, goal: torch.Tensor) -> None:
        """Start the episodes of the envs in ``mask`` that have not finished (``goal``: (x, y) [B, 2])."""
        tr = self.tracker
        tr.start(mask & ~tr.finished, observation, goal[..., 1] * self.width + goal[..., 0])

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict = self._publish(next_tensordict)
        k, keys = self._in, self._done_keys()
        done, truncated, cut = self._track(tensordict[k["action"]], next_tensordict[k["observation"]],
                                           next_tensordict[k["moved"]], next_tensordict[k["terminated"]],
                                           next_tensordict.get(keys[0]), next_tensordict.get(keys[1], None))
        if cut:
            next_tensordict.set(keys[0], done)
            next_tensordict.set(keys[1], truncated)
        return self._write(next_tensordict)

    def _track(self, action, observation, moved, terminated, done, truncated):
        """Track one step of every env; ``(done, truncated, cut)``: the done flags with the envs whose step
        spent their step budget marked done and truncated (``cut``: whether any budget is set)."""
        tr = self.tracker
        live = ~tr.finished
        term = terminated.reshape(self.batch)
        cut = tr.spends_budget(term)
        tr.step(live, action, observation, moved)
        if cut is not None:
            cut = cut & live
            done, truncated = done | cut.reshape(done.shape), truncated | cut.reshape(truncated.shape)
        ended = done.reshape(self.batch) & live
        if bool(ended.any()):
            tr.end(ended, term)
        return done, truncated, cut is not None

    def _done_keys(self) -> tuple:
        """The ``done`` key read and the ``truncated`` key beside it (e.g. ``"done"`` and ``"truncated"``)."""
        done_key = self._in["done"]
        return done_key, (done_key[:-1] + ("truncated",)) if isinstance(done_key, tuple) else "truncated"

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Add the specs of the keys written (:attr:`out_keys`) to the env's observation spec.

        Example:
            >>> from iql_torch.rl import GridWorldEnv
            >>> from torchrl.envs import TransformedEnv
            >>> base = GridWorldEnv(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
            >>> spec = TransformedEnv(base, EpisodeTracking.for_env(base)).observation_spec
            >>> spec["visits"].dtype, spec["prev_action"].space.n
            (torch.int64, 8)
        """
        b, dev, k = (self.batch,), observation_spec.device, self._out
        keep = bookkeeping_specs(self.batch, dev)
        observation_spec["rng"] = keep["rng"]
        observation_spec[self._in["moved"]] = keep["moved"]
        observation_spec[k["episode"]] = Unbounded(shape=b, dtype=torch.int64, device=dev)
        observation_spec[k["converged"]] = Binary(n=self.batch, shape=b, dtype=torch.bool, device=dev)
        observation_spec[k["visits"]] = Unbounded(shape=b, dtype=torch.int64, device=dev)
        observation_spec[k["prev_action"]] = Categorical(n=self.n_actions, shape=b, dtype=torch.int64, device=dev)
        observation_spec[k["learning"]] = Binary(n=self.batch, shape=b, dtype=torch.bool, device=dev)
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """A no-op: the transform acts on env steps and resets only (``_step``, ``_reset``)."""
        return tensordict

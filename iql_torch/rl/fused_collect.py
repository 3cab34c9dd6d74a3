"""A collector without the TorchRL machinery, for a pipeline over our own envs (:class:`FusedCollector`).

A ``Collector`` over ``make_pipeline``'s env steps a ``TransformedEnv`` (the
:class:`~iql_torch.rl.GridWorldEnv` or :class:`~iql_torch.rl.MapPoolEnv` and
:class:`~iql_torch.rl.EpisodeTracking`) and the policy (a Q module and an
:class:`~iql_torch.rl.Exploration` module) one TensorDict at a time. :class:`FusedCollector`
makes the same calls on plain tensors: the env's step and partial reset
(``_step_tensors``, ``_reset_tensors``: :func:`iql_torch.core.grid.transition` and the
episode draws), the tracker's step and episode start (:class:`~iql_torch.learn.EpisodeTracker`),
the Q network's module on the observation tensors and the exploring choice
(:class:`~iql_torch.learn.Explorer`), each env drawing from its own ``(seed, counter)`` stream
as before. It builds the ``[B, T]`` TensorDict of a block once, at its end, with the keys,
dtypes and values a ``Collector`` (``track_traj_ids=False``) yields for the same state: the two
give the same transitions, block after block.

:func:`fused_unsupported` says why a pipeline needs the ``Collector`` (another env or
transform, a Q module that is no plain ``TensorDictModule``, an exploration module of
another kind, renamed keys); :meth:`Pipeline.collector <iql_torch.rl.Pipeline.collector>`
picks the collector.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from .env import GridWorldEnv
from .exploration import Exploration, FrameEpsilon
from .pool_env import MapPoolEnv
from .transforms import EpisodeTracking

__all__ = ["FusedCollector", "fused_unsupported"]

_ENVS = (GridWorldEnv, MapPoolEnv)
_DONE = ("done", "terminated", "truncated")


def fused_unsupported(pipe) -> str | None:
    """Why :class:`FusedCollector` cannot collect for ``pipe`` (a :class:`~iql_torch.rl.Pipeline`); None if it can.

    Example:
        >>> from iql_torch.rl import GridWorldEnv, make_pipeline
        >>> env = GridWorldEnv(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
        >>> fused_unsupported(make_pipeline(env, "cql")) is None
        True
        >>> from torchrl.modules import EGreedyModule
        >>> fused_unsupported(make_pipeline(env, "cql", exploration=EGreedyModule(env.full_action_spec)))
        'the exploration module is a EGreedyModule, not one of iql_torch.rl.exploration'
    """
    env, q, ex, tracking = pipe.env, pipe.q, pipe.exploration, pipe.tracking
    base = env.base_env
    if type(base) not in _ENVS:
        return f"the env is a {type(base).__name__}, not a GridWorldEnv or MapPoolEnv"
    if env.transform is not tracking or type(tracking) is not EpisodeTracking:
        return "the env has transforms besides the pipeline's EpisodeTracking"
    if tracking.in_keys != list(EpisodeTracking.IN_ROLES) or tracking.out_keys != list(EpisodeTracking.OUT_ROLES):
        return "EpisodeTracking's keys are renamed"
    if not isinstance(ex, Exploration) or type(ex).forward not in (Exploration.forward, FrameEpsilon.forward) \
            or type(ex).epsilon not in (Exploration.epsilon, FrameEpsilon.epsilon):
        return f"the exploration module is a {type(ex).__name__}, not one of iql_torch.rl.exploration"
    if ex.in_keys != list(Exploration.IN_ROLES) or ex.out_keys != ["action"]:
        return "the exploration module's keys are renamed"
    if not isinstance(q, TensorDictModule) or type(q).forward is not TensorDictModule.forward \
            or list(q.out_keys) != ["action_value"] or not all(isinstance(k, str) for k in q.in_keys):
        return f"the Q module is a {type(q).__name__}, not a TensorDictModule writing 'action_value' alone"
    if not set(q.in_keys) <= set(base.observation_spec.keys()):
        return f"the Q module reads {list(q.in_keys)}, not all of them the env's observations"
    return None


def check_frames_per_batch(frames_per_batch, who: str) -> None:
    """Refuse a ``frames_per_batch`` that is no positive int, naming ``who`` asks.

    Example:
        >>> check_frames_per_batch(8.0, "FusedCollector")
        Traceback (most recent call last):
        ...
        ValueError: FusedCollector: frames_per_batch must be a positive int, got 8.0
    """
    if isinstance(frames_per_batch, bool) or not isinstance(frames_per_batch, int) or frames_per_batch < 1:
        raise ValueError(f"{who}: frames_per_batch must be a positive int, got {frames_per_batch!r}")


class FusedCollector:
    """Blocks of ``frames_per_batch`` frames (``[B, T]``) for a pipeline over our own env, as a ``Collector`` yields.

    ``iter(c)`` yields block after block (endlessly); :meth:`collect` gives one. The first
    block starts with the env's ``reset()`` (the transformed env's: as a ``Collector`` does, so a
    restored env and a resumed tracker continue where they were); each block continues where the
    last one ended. Random numbers come from each env's stream only (the global torch generator is
    not used). Raises ``ValueError`` (saying why) for a pipeline it cannot collect for
    (:func:`fused_unsupported`), or a ``frames_per_batch`` that is no positive multiple of the envs.

    Example:
        >>> from iql_torch.rl import GridWorldEnv, make_pipeline
        >>> from torchrl.collectors import Collector
        >>> make = lambda: make_pipeline(GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), goals=(2, 2),
        ...                                           batch_size=2, seed=4), "cql")
        >>> a, b = make(), make()
        >>> fused = FusedCollector(a, frames_per_batch=8).collect()
        >>> stock = next(iter(Collector(b.env, b.policy, frames_per_batch=8, total_frames=-1, track_traj_ids=False,
        ...                             auto_register_policy_transforms=False)))
        >>> fused.shape, all(torch.equal(fused[k], stock[k]) for k in stock.keys(True, True))
        (torch.Size([2, 4]), True)
    """

    def __init__(self, pipe, frames_per_batch: int):
        why = fused_unsupported(pipe)
        if why is not None:
            raise ValueError(f"FusedCollector: {why}; collect with TorchRL's Collector")
        self.pipe, self.base, self.tracking = pipe, pipe.env.base_env, pipe.tracking
        self.batch = b = self.base.batch_size[0]
        check_frames_per_batch(frames_per_batch, "FusedCollector")
        if frames_per_batch % b:
            raise ValueError(f"FusedCollector: frames_per_batch ({frames_per_batch}) must be a multiple of the "
                             f"{b} envs")
        self.steps = frames_per_batch // b
        self._root: dict | None = None

    def __iter__(self):
        while True:
            yield self.collect()

    def shutdown(self) -> None:
        """Nothing to stop (no workers): as ``Collector.shutdown``."""

    def _first(self) -> dict:
        td = self.pipe.env.reset()
        return {k: td.get(k) for k in td.keys()}

    def _epsilons(self) -> torch.Tensor | None:
        """A frame schedule's epsilon at each step of the block, [T, B] (None: read per step, off the episodes)."""
        ex = self.pipe.exploration
        if not isinstance(ex, FrameEpsilon) or ex.staged:
            return None
        frames = ex._frames + torch.arange(self.steps, device=ex._frames.device)
        return ex._epsilon((self.steps, self.batch), None, frames.unsqueeze(-1))

    def _policy(self, root: dict, draws: torch.Tensor, eps: torch.Tensor | None) -> None:
        q_module, ex = self.pipe.q, self.pipe.exploration
        q = q_module.module(*[root[k] for k in q_module.in_keys])
        if eps is None and isinstance(ex, FrameEpsilon):  # staged: read off the episodes, step by step
            eps = ex._epsilon((self.batch,), root["episode"])
            ex._frames.add_(1)
        elif eps is None:
            eps = ex.explorer.epsilon(root["episode"], root["converged"])
        root["action_value"] = q
        root["action"] = ex._act(q, root["action_mask"], root["observation"], root["goal"], None,
                                 root["prev_action"], root["visits"], eps, draws)

    def _book(self, out: dict) -> dict:
        """Add the env's ``moved`` that EpisodeTracking publishes (its ``rng``: :meth:`_block`, for the whole block)."""
        out["moved"] = self.base._last_moved  # a new tensor at every step and reset
        return out

    def _step(self, root: dict) -> tuple[dict, dict]:
        """One step of every env from ``root``; (the step's ``"next"`` entries, the next root)."""
        nxt = self._book(self.base._step_tensors(root["action"]))
        done, truncated, cut = self.tracking._track(root["action"], nxt["observation"], nxt["moved"],
                                                    nxt["terminated"], nxt["done"], nxt["truncated"])
        if cut:
            nxt["done"], nxt["truncated"] = done, truncated
        nxt.update(self.tracking._values())
        reset = nxt["done"].reshape(self.batch)
        if not bool(reset.any()):
            return nxt, {k: v for k, v in nxt.items() if k != "reward"}
        new = self._book(self.base._reset_tensors(reset))
        self.tracking._start(reset, new["observation"], new["goal"])
        new.update(self.tracking._values())
        return nxt, new

    @torch.no_grad()
    def collect(self) -> TensorDict:
        """The next block: ``[B, T]``, the root and ``"next"`` entries of every step.

        Example:
            >>> from iql_torch.rl import GridWorldEnv, make_pipeline
            >>> pipe = make_pipeline(GridWorldEnv(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0)), "cql")
            >>> td = FusedCollector(pipe, frames_per_batch=4).collect()
            >>> td.shape, td["next", "observation"].shape
            (torch.Size([1, 4]), torch.Size([1, 4]))
        """
        root = self._first() if self._root is None else self._root
        # every step ticks every env's counter once (a reset does not): the block's draws at once
        s = self.base.state
        counters = s.rng_counter.unsqueeze(-1) + torch.arange(self.steps + 1, device=s.rng_counter.device)
        draws = self.pipe.exploration.explorer.draws(s.rng_seed.unsqueeze(-1), counters[:, :-1])
        epsilons = self._epsilons()
        roots, nexts = [], []
        for t in range(self.steps):
            self._policy(root, draws[:, t], None if epsilons is None else epsilons[t])
            nxt, new = self._step(root)
            roots.append(root)
            nexts.append(nxt)
            root = new
        self._root = root
        if epsilons is not None:
            self.pipe.exploration._frames.add_(self.steps)
        return self._block(roots, nexts, torch.stack((s.rng_seed.unsqueeze(-1).expand_as(counters), counters), -1))

    def _block(self, roots: list, nexts: list, rng: torch.Tensor) -> TensorDict:
        """The ``[B, T]`` TensorDict of the steps' entries (``rng``: each env's (seed, counter) [B, T + 1, 2])."""
        shape = torch.Size([self.batch, self.steps])
        stack = lambda rows, k: torch.stack([r[k] for r in rows], 1)  # noqa: E731
        nxt = {k: stack(nexts, k) for k in nexts[0]}
        out = {k: stack(roots, k) for k in roots[0] if k != "rng"}
        out["rng"], nxt["rng"] = rng[:, :-1].contiguous(), rng[:, 1:].contiguous()
        out["next"] = TensorDict._new_unsafe(dict(sorted(nxt.items())), batch_size=shape)
        return TensorDict._new_unsafe(dict(sorted(out.items())), batch_size=shape)

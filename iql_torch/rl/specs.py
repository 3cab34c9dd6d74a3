"""The TensorDict specs of :class:`~iql_torch.rl.GridWorldEnv`: what it reads and emits.

Observations (``env.observation_spec``, all with leading batch dim B):

* ``"observation"``: int64 ``[B]``, the flat cell ``y * W + x`` (``Categorical(H * W)``);
* ``"position"``, ``"goal"``: int64 ``[B, 2]``, the agent's and the goal's (x, y);
* ``"action_mask"``: bool ``[B, A]``, the moves that change cell (never a bump). A cell
  with no legal move at all gets an all-True mask so masked sampling never breaks; the
  env's validation means an agent can never actually stand on such a cell.

These are the agent's view and nothing else: TorchRL's
``CatTensors(in_keys=list(env.observation_spec.keys()), ...)`` concatenates no random
state. The env's book-keeping stays in its state: each env's random-stream key
(``env.state.rng_seed``, ``env.state.rng_counter``) and the length moved by the last step
(``env.last_moved``). The library's :class:`~iql_torch.rl.EpisodeTracking` transform
publishes them, beside its own episode state, as

* ``"rng"``: int64 ``[B, 2]``, ``(rng_seed, rng_counter)``, the key exploration modules
  pass to :func:`~iql_torch.core.rng.uniform` to draw the same numbers as a fused trainer;
* ``"moved"``: float32 ``[B]``, the Euclidean length moved by the last step (0 on a bump
  and at reset);

(their specs: :func:`bookkeeping_specs`), so ``make_pipeline``'s env carries them and a bare env's
observations stay clean.

The step also emits ``"reward"`` float32 ``[B, 1]`` and ``"done"``, ``"terminated"``,
``"truncated"`` bool ``[B, 1]``. The action is ``"action"``, int64 ``[B]`` (or ``[B, 1]``)
in ``[0, A)`` (``Categorical(A)``). Every heading is allowed, an illegal one is a bump, so
the action spec is unmasked and ``env.rand_action()`` draws all A headings. For masked
sampling, wrap the env in TorchRL's ``ActionMask()`` transform
(``TransformedEnv(env, ActionMask())``), which masks the action spec with
``"action_mask"`` at every step, or read the key in the policy. (A mask kept in the env's
own spec would go stale in the copies that ``RandomPolicy`` and collectors take of it.)
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torchrl.data import Binary, Bounded, Categorical, Composite, TensorSpec, Unbounded

from iql_torch.core.grid import SQRT2

__all__ = ["GridSpecs", "grid_specs", "bookkeeping_specs"]


class GridSpecs(NamedTuple):
    """The four specs an env sets (``observation_spec``, ``action_spec``, ``reward_spec``, ``full_done_spec``).

    Example:
        >>> obs, action, reward, done = grid_specs(1, height=2, width=2, n_actions=4)
        >>> action.space.n, reward.shape
        (4, torch.Size([1, 1]))
    """

    observation: Composite
    action: TensorSpec
    reward: TensorSpec
    done: Composite


def grid_specs(batch: int, height: int, width: int, n_actions: int, device=None) -> GridSpecs:
    """The specs of a batch of ``batch`` grid envs of ``height x width`` cells and ``n_actions`` headings.

    Example:
        >>> s = grid_specs(2, height=3, width=4, n_actions=8)
        >>> sorted(s.observation.keys()), s.observation["observation"].space.n, s.action.shape
        (['action_mask', 'goal', 'observation', 'position'], 12, torch.Size([2]))
        >>> s.observation["position"].space.high[0].tolist(), sorted(s.done.keys())
        ([3, 2], ['done', 'terminated', 'truncated'])
    """
    B, A, dev = batch, n_actions, device
    high = torch.tensor([width - 1, height - 1], dtype=torch.int64, device=dev).expand(B, 2)
    xy_spec = Bounded(low=torch.zeros_like(high), high=high, shape=(B, 2), dtype=torch.int64, device=dev)
    observation = Composite(
        observation=Categorical(n=height * width, shape=(B,), dtype=torch.int64, device=dev),
        position=xy_spec,
        goal=xy_spec.clone(),
        action_mask=Binary(n=A, shape=(B, A), dtype=torch.bool, device=dev),
        shape=(B,),
        device=dev,
    )

    # unmasked on purpose: RandomPolicy (what a collector builds for policy=None) clones
    # the spec, and a clone's mask would go stale and bias it. Masked sampling comes from
    # TorchRL's ActionMask() transform, which reads "action_mask".
    action = Categorical(n=A, shape=(B,), dtype=torch.int64, device=dev)
    reward = Unbounded(shape=(B, 1), dtype=torch.float32, device=dev)
    flag = Categorical(n=2, shape=(B, 1), dtype=torch.bool, device=dev)
    done = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=(B,), device=dev)
    return GridSpecs(observation, action, reward, done)


def bookkeeping_specs(batch: int, device=None) -> dict:
    """The specs of the book-keeping keys ``"rng"`` and ``"moved"`` (not observations: see the module docstring).

    Example:
        >>> {k: (tuple(v.shape), v.dtype) for k, v in bookkeeping_specs(3).items()}
        {'rng': ((3, 2), torch.int64), 'moved': ((3,), torch.float32)}
    """
    B, dev = batch, device
    return {"rng": Unbounded(shape=(B, 2), dtype=torch.int64, device=dev),
            "moved": Bounded(low=0.0, high=SQRT2, shape=(B,), dtype=torch.float32, device=dev)}

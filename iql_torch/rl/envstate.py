"""The mutable state of a :class:`~iql_torch.rl.GridWorldEnv`: :class:`EnvState`."""

from __future__ import annotations

from typing import NamedTuple

import torch

__all__ = ["EnvState"]


class EnvState(NamedTuple):
    """A snapshot of a :class:`GridWorldEnv`'s mutable state, all int64 ``[B]``.

    ``cell``: each env's current flat cell ``y * W + x``; ``t``: steps taken in the
    current episode; ``rng_seed``, ``rng_counter``: each env's random-stream key (the
    counter counts the env's steps since seeding); ``episode_start``: the cell the
    current episode started from; ``goal``: the current episode's goal cell (fixed, or
    drawn with the start from a pool of pairs). The env never writes into these tensors (it replaces
    them), so a snapshot stays as it was taken.

    Example:
        >>> import torch
        >>> from iql_torch.rl import GridWorldEnv
        >>> env = GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1), seed=4)
        >>> s = env.state
        >>> s.cell.tolist(), s.t.tolist(), s.rng_seed.tolist(), s.rng_counter.tolist()
        ([0], [0], [4], [0])
    """

    cell: torch.Tensor
    t: torch.Tensor
    rng_seed: torch.Tensor
    rng_counter: torch.Tensor
    episode_start: torch.Tensor
    goal: torch.Tensor

    @classmethod
    def checked(cls, state, batch: int, device=None) -> "EnvState":
        """A copy of ``state`` on ``device`` after checking it is an EnvState of int64 ``[batch]`` tensors.

        Example:
            >>> z = torch.zeros(2, dtype=torch.int64)
            >>> EnvState.checked(EnvState(z, z, z, z, z, z), 2).cell.tolist()
            [0, 0]
            >>> EnvState.checked(EnvState(z, z, z, z, z, z), 3)
            Traceback (most recent call last):
            ...
            ValueError: EnvState: cell must be int64 [3], got torch.int64 [2]
        """
        if not isinstance(state, EnvState):
            raise TypeError(f"EnvState expected, got {type(state).__name__}")
        for name, v in zip(state._fields, state):
            if not isinstance(v, torch.Tensor) or v.shape != (batch,) or v.dtype != torch.int64:
                got = f"{v.dtype} {list(v.shape)}" if isinstance(v, torch.Tensor) else type(v).__name__
                raise ValueError(f"EnvState: {name} must be int64 [{batch}], got {got}")
        return cls(*(v.to(device).clone() for v in state))

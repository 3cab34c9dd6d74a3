"""TorchRL environments: :class:`GridWorldEnv`, a batched grid-world over the core step."""

from iql_torch.envs.gridworld import GridWorldEnv

__all__ = ["GridWorldEnv"]

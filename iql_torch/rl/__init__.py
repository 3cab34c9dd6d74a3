"""The TorchRL shell: TensorDict modules, transforms and the Collector-based driver.

* :class:`TabularQ` -- the batched Q-table as a ``TensorDictModule``.
* :class:`EpsilonGreedy`, :class:`StagedExploration` -- exploration in the policy.
* :class:`EpisodeTracking`, :class:`Backtracking` -- env-side per-env state.
* :func:`make_pipeline`, :func:`train_torchrl`, :class:`TabularLearner` -- the driver.
"""

from .exploration import EpsilonGreedy, Exploration, StagedExploration
from .pipeline import Pipeline, TabularLearner, make_pipeline, train_torchrl
from .env import GridWorldEnv
from .tabular import QTable, TabularQ
from .transforms import Backtracking, EpisodeTracking

__all__ = [
    "GridWorldEnv", "QTable", "TabularQ", "Exploration", "EpsilonGreedy", "StagedExploration", "EpisodeTracking", "Backtracking",
    "TabularLearner", "Pipeline", "make_pipeline", "train_torchrl",
]

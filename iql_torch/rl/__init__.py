"""The TorchRL shell: the env, TensorDict modules, transforms and the Collector-based driver.

Modules: ``env`` (:class:`GridWorldEnv`, its state :class:`EnvState` in ``envstate``), ``specs``,
``keys``, ``tabular`` (:class:`TabularQ`), ``exploration``, ``transforms`` (:class:`EpisodeTracking`),
``chains`` (:class:`Backtracking`: ended episodes whole out of collected data), ``pipeline``
(:func:`make_pipeline`, :func:`train_torchrl`), ``episodes``, ``nets``, ``pool_env``
(:class:`MapPoolEnv`), ``planners`` (:class:`ConvQ`, :class:`VINQ`), ``losses``, ``neural``
(:class:`NeuralLearner`), ``evaluation``, ``tasks``, ``driver`` (:func:`train_neural`), ``actors``.
The env, :class:`TabularQ`, the transforms and the pipeline's policy pickle, so they run in
TorchRL's multi-process collectors.

Example:
    >>> import torch
    >>> from iql_torch.rl import GridWorldEnv, make_pipeline
    >>> env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=2)
    >>> pipe = make_pipeline(env, ["cql", "iql"])
    >>> td = pipe.env.rollout(4, pipe.policy, break_when_any_done=False)
    >>> td.shape
    torch.Size([2, 4])
    >>> chains = pipe.backtracking(td)       # env 1 (IQL) records; ended episodes come out whole
    >>> sorted(set(chains["env_index"].tolist())) in ([], [1])
    True
"""

from .actors import QValueActor
from .chains import Backtracking
from .env import EnvState, GridWorldEnv, unseeded_base
from .episodes import pad_chains, split_chains
from .driver import (
    NEURAL_CHECKPOINT_FORMAT, POLICY_FORMAT, NeuralResult, NeuralSettings, check_neural_size, load_start_weights,
    make_net, read_net_file, train_neural,
)
from .netfiles import NET_LIMITS, check_net_config, check_weights
from .evaluation import (EVAL_SEED_OFFSET, Evaluation, evaluate_greedy, evaluate_pool_greedy, path_gaps, pool_optimum,
                         random_policy, random_success_rate)
from .exploration import EpsilonGreedy, Exploration, FrameEpsilon, StagedExploration
from .losses import EBULoss, dqn_loss, episode_buffer, masked_q_actor, transition_buffer
from .nets import GoalMLP, GoalMLPNet, OneHotQ, OneHotQNet
from .neural import DivergedError, NeuralLearner
from .planners import ConvQ, ConvQNet, VINQ, VINQNet
from .gated import DilatedConvQ, DilatedConvQNet, GPPNQ, GPPNQNet
from .pool_env import MapObservation, MapPoolEnv, map_channels
from .pipeline import Pipeline, TabularLearner, make_pipeline, train_torchrl
from .specs import GridSpecs, grid_specs
from .tabular import QTable, TabularQ
from .transforms import Bookkeeping, EpisodeTracking

__all__ = [
    "GridWorldEnv", "EnvState", "GridSpecs", "grid_specs", "QTable", "TabularQ", "Exploration", "EpsilonGreedy",
    "StagedExploration", "EpisodeTracking", "Backtracking", "TabularLearner", "Pipeline", "make_pipeline",
    "train_torchrl", "QValueActor", "split_chains", "pad_chains", "GoalMLP", "GoalMLPNet", "OneHotQ", "OneHotQNet",
    "masked_q_actor", "dqn_loss", "EBULoss", "transition_buffer", "episode_buffer", "NeuralLearner", "DivergedError",
    "MapPoolEnv", "MapObservation", "map_channels", "ConvQ", "ConvQNet", "VINQ", "VINQNet",
    "GPPNQ", "GPPNQNet", "DilatedConvQ", "DilatedConvQNet",
    "FrameEpsilon", "Evaluation", "evaluate_greedy", "random_policy", "random_success_rate", "NeuralSettings",
    "evaluate_pool_greedy", "path_gaps", "pool_optimum", "make_net", "read_net_file", "load_start_weights",
    "NEURAL_CHECKPOINT_FORMAT", "POLICY_FORMAT", "EVAL_SEED_OFFSET", "NET_LIMITS", "check_net_config", "check_weights",
    "NeuralResult", "train_neural", "check_neural_size", "unseeded_base", "Bookkeeping",
]

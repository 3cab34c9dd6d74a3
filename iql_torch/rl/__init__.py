"""The TorchRL shell: the env, TensorDict modules, transforms and the Collector-based driver.

Modules:

* :mod:`~iql_torch.rl.env` -- :class:`GridWorldEnv`, a batched TorchRL ``EnvBase`` around a
  :class:`~iql_torch.world.GridProblem`; :mod:`~iql_torch.rl.envstate`: its state snapshot :class:`EnvState`.
* :mod:`~iql_torch.rl.specs` -- the env's specs and the keys it reads and emits
  (:func:`grid_specs`, :class:`GridSpecs`).
* :mod:`~iql_torch.rl.tabular` -- :class:`TabularQ` (over :class:`QTable`), the batched
  Q-table as a ``TensorDictModule``.
* :mod:`~iql_torch.rl.exploration` -- :class:`Exploration`, :class:`EpsilonGreedy`,
  :class:`StagedExploration`: action selection in the policy.
* :mod:`~iql_torch.rl.episodes` -- :func:`split_chains`, :func:`pad_chains`: whole episodes
  out of the flat chains layout.
* :mod:`~iql_torch.rl.nets` -- :class:`GoalMLP`, :class:`OneHotQ`: Q-networks writing
  ``action_value``.
* :mod:`~iql_torch.rl.pool_env` -- :class:`MapPoolEnv`: envs that draw their map, start and
  goal at every reset from a map pool, with the map as channels (:func:`map_channels`);
  :class:`MapObservation`: the same channels for a fixed-map env, as a transform.
* :mod:`~iql_torch.rl.planners` -- :class:`ConvQ`, :class:`VINQ` (:meth:`VINQ.planner`: hand-set
  exact value iteration): map-conditioned Q-networks writing ``action_value``.
* :mod:`~iql_torch.rl.losses` -- :func:`dqn_loss` (TorchRL's ``DQNLoss`` over the legal
  actions, :func:`masked_q_actor`), :class:`EBULoss`, :func:`transition_buffer`,
  :func:`episode_buffer`.
* :mod:`~iql_torch.rl.neural` -- :class:`NeuralLearner`: DQN / EBU updates from chains.
* :mod:`~iql_torch.rl.transforms` -- :class:`EpisodeTracking`: env-side per-env episode state.
* :mod:`~iql_torch.rl.chains` -- :class:`Backtracking`: applied to collected data (``chains =
  bt(td)``, main process), it returns every ended episode whole as a flat TensorDict
  (``episode_id``, ``env_index``, ``chain_step`` added) for a replay buffer or a learner.
* :mod:`~iql_torch.rl.pipeline` -- :func:`make_pipeline` (any Q module writing
  ``action_value``: the table or a network), :class:`Pipeline`, :class:`TabularLearner`
  (TD updates, then the reverse sweep of the chains), :func:`train_torchrl`: the driver.
* :mod:`~iql_torch.rl.evaluation` -- :func:`evaluate_greedy` (a policy on (start, goal) pairs
  through ``env.rollout``: success rate, optimality gap), :func:`random_success_rate`.
* :mod:`~iql_torch.rl.tasks` -- a neural run's task at run time (one map's pairs, a fixed goal or
  a map pool): its env, held-out evaluation and random baseline behind one interface.
* :mod:`~iql_torch.rl.driver` -- :func:`train_neural` over :class:`NeuralSettings`: DQN, EBU or
  neural IQL in a ``Collector``, evaluation on held-out pairs, loggers, checkpoints, exact resume.
* :mod:`~iql_torch.rl.actors` -- :class:`QValueActor`, TorchRL's ``QValueActor`` that also
  takes the env's batched ``env.action_spec``.
* :mod:`~iql_torch.rl.keys` -- how every piece above names (and renames) the keys it
  reads and writes (``in_keys`` / ``out_keys``).

The env, :class:`TabularQ` and the transforms pickle, so they run in TorchRL's
multi-process collectors; the exploration modules (and so the pipeline's policy) do too
once their heuristic rules pickle (the default rules are closures today).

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
    NEURAL_CHECKPOINT_FORMAT, POLICY_FORMAT, NeuralResult, NeuralSettings, load_start_weights, make_net, read_net_file,
    train_neural,
)
from .netfiles import NET_LIMITS, check_net_config, check_weights
from .evaluation import (EVAL_SEED_OFFSET, Evaluation, evaluate_greedy, evaluate_pool_greedy, path_gaps, pool_optimum,
                         random_policy, random_success_rate)
from .exploration import EpsilonGreedy, Exploration, FrameEpsilon, StagedExploration
from .losses import EBULoss, dqn_loss, episode_buffer, masked_q_actor, transition_buffer
from .nets import GoalMLP, GoalMLPNet, OneHotQ, OneHotQNet
from .neural import DivergedError, NeuralLearner
from .planners import ConvQ, ConvQNet, VINQ, VINQNet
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
    "FrameEpsilon", "Evaluation", "evaluate_greedy", "random_policy", "random_success_rate", "NeuralSettings",
    "evaluate_pool_greedy", "path_gaps", "pool_optimum", "make_net", "read_net_file", "load_start_weights",
    "NEURAL_CHECKPOINT_FORMAT", "POLICY_FORMAT", "EVAL_SEED_OFFSET", "NET_LIMITS", "check_net_config", "check_weights",
    "NeuralResult", "train_neural", "unseeded_base", "Bookkeeping",
]

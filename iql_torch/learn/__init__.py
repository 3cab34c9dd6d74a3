"""Learning rules as batched objects (torch only).

Three small classes carry everything a batched tabular learner needs between steps,
each built from one :class:`AlgoConfig` per env, so CQL, SARSA and IQL (and any
ablation) can sit side by side in one batch:

* :class:`Explorer` -- epsilon schedule, stages and heuristic: chooses actions.
* :class:`EpisodeTracker` -- visit counts, path identity, the stop rule and metrics.
* :class:`TDLearner` -- online TD updates (Q-learning, SARSA, Expected SARSA) and the
  backtracking memory with its reverse sweep.

:func:`greedy_paths` rolls the learned greedy policies out. The fused trainer
(:mod:`iql_torch.train`) calls these objects directly on tensors; the TorchRL shell
(:mod:`iql_torch.rl`) wraps the same objects as modules and transforms.

Modules: ``algos`` (:class:`AlgoConfig`, :data:`ALGOS`, :data:`ABLATIONS`,
:func:`resolve_algos`), ``qinit`` (:func:`init_q`, :func:`heuristic_q`: scalar and
heuristic initial Q-tables), ``shaping`` (:func:`potential_table`: the potential of
reward shaping), ``explorer``, ``tracker``, ``td_learner``,
``greedy``.

Example:
    >>> cfgs = [ALGOS["cql"], ALGOS["iql"]]
    >>> Explorer(cfgs, n_actions=8).staged.tolist()
    [False, True]
"""

from .algos import ABLATIONS, ALGOS, Q_HEURISTICS, AlgoConfig, resolve_algos
from .explorer import Explorer
from .greedy import GreedyPaths, greedy_paths
from .qinit import discounted_steps, has_heuristic_init, heuristic_q, illegal_slots, init_q
from .shaping import has_shaping, potential_table
from .td_learner import TDLearner, trace_tables
from .tracker import HISTORY_CHUNK, EpisodeTracker, MemoryLimitError

__all__ = [
    "AlgoConfig", "ALGOS", "ABLATIONS", "resolve_algos", "init_q", "Explorer", "EpisodeTracker", "HISTORY_CHUNK", "MemoryLimitError", "TDLearner",
    "GreedyPaths", "greedy_paths", "Q_HEURISTICS", "has_heuristic_init", "heuristic_q", "discounted_steps", "illegal_slots",
    "trace_tables", "potential_table", "has_shaping",
]

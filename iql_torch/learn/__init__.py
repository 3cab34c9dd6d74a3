"""Learning rules as batched objects (torch only).

Three small classes carry everything a batched tabular learner needs between steps,
each built from one :class:`AlgoConfig` per env, so CQL, SARSA and IQL (and any
ablation) can sit side by side in one batch:

* :class:`Explorer` -- epsilon schedule, stages and heuristic: chooses actions.
* :class:`EpisodeTracker` -- visit counts, path identity, the stop rule and metrics.
* :class:`TDLearner` -- online TD updates (Q-learning, SARSA, Expected SARSA) and the
  backtracking memory with its reverse sweep.

:func:`greedy_paths` rolls the learned greedy policies out; ``algos`` (:class:`AlgoConfig`,
:data:`ALGOS`, :data:`ABLATIONS`; torch-free), ``vectors``, ``qinit`` and ``shaping`` hold the
configs, their per-env tensors, initial Q-tables and shaping potentials.

Each name is loaded on first use, so ``from iql_torch.learn import AlgoConfig`` does not import torch.

Example:
    >>> from iql_torch.learn import ALGOS, Explorer
    >>> cfgs = [ALGOS["cql"], ALGOS["iql"]]
    >>> Explorer(cfgs, n_actions=8).staged.tolist()
    [False, True]
"""

from iql_torch.core.lazy import lazy_names

__getattr__, __dir__, __all__ = lazy_names(__name__, {
    "algos": ("AlgoConfig", "ALGOS", "ABLATIONS", "Q_HEURISTICS", "resolve_algos"),
    "explorer": ("Explorer",),
    "greedy": ("GreedyPaths", "greedy_paths"),
    "qinit": ("init_q", "heuristic_q", "has_heuristic_init", "discounted_steps", "illegal_slots"),
    "shaping": ("potential_table", "has_shaping"),
    "td_learner": ("TDLearner", "trace_tables"),
    "tracker": ("EpisodeTracker", "HISTORY_CHUNK", "MemoryLimitError"),
})

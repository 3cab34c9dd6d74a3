"""Learning rules as batched objects: algorithm configs, the explorer, the episode tracker,
the TD learner and greedy paths (torch only)."""

from .agent import ABLATIONS, ALGOS, AlgoConfig, EpisodeTracker, Explorer, GreedyPaths, TDLearner, greedy_paths, init_q, resolve_algos

"""iql_torch: batched, tensorised Q-learning path planning on grid maps, with a TorchRL shell.

The package is laid out in rooms, each importing only the rooms below it:
``core`` (pure tensor functions) < ``world`` (maps, planner, problem) < ``learn``
(algorithm configs, explorer, tracker, TD learner) < ``train`` (the torch loop, native
backend, checkpoints) < ``rl`` (the TorchRL shell) < ``experiments`` < ``cli``.

The names most scripts need are importable from here; each is loaded on first use, so
``import iql_torch`` stays cheap and pulls in TorchRL only when a TorchRL name is used.

Example:
    >>> from iql_torch import GridProblem, TrainSettings, load_shipped, train_tabular
    >>> grid, rows = load_shipped("empty-8-8")
    >>> p = GridProblem.build(grid, starts=rows[0].start, goals=rows[0].goal, batch_size=2)
    >>> r = train_tabular(p, ["cql", "iql"], TrainSettings(max_episodes=50), seed=0)
    >>> r.algos
    ['cql', 'iql']
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "world": ("GridMap", "Scenario", "GridProblem", "MapFormatError", "EndpointError", "load_map", "load_ascii",
              "load_scenarios", "load_shipped", "shipped_names", "shortest_path", "shortest_path_lengths",
              "render_ascii", "render_rgb"),
    "learn": ("AlgoConfig", "ALGOS", "ABLATIONS"),
    "train": ("train_tabular", "TorchLoop", "TrainSettings", "TrainResult", "NeuralSettings"),
    "rl": ("GridWorldEnv", "TabularQ", "EpsilonGreedy", "StagedExploration", "EpisodeTracking", "Backtracking",
           "make_pipeline", "train_torchrl", "train_neural"),
    "experiments": ("ReproduceSettings", "run_reproduction", "write_outputs"),
}
_WHERE = {name: room for room, names in _LAZY.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    room = _WHERE.get(name)
    if room is None:
        raise AttributeError(f"module 'iql_torch' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"iql_torch.{room}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

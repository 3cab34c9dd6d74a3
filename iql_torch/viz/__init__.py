"""Pictures of what a learner learned (matplotlib and Pillow; torch only, no TorchRL).

``values`` (:func:`action_values` of any value source: a Q-table, a result or a callable
``cells -> action values``; :func:`state_values`, :func:`greedy_actions`), ``figures``
(heatmaps, arrows, visits, learned vs optimal path), ``animate`` (GIFs, learning snapshots),
``world`` (paths in metres) and ``defaults`` (torch-free).

Each name is loaded on first use.

The room sits above ``train`` (it re-runs one env for the learning snapshots) and below
``rl``: a TorchRL module is drawn through a callable, so TorchRL is never imported here.

Example:
    >>> import torch
    >>> from iql_torch.viz import greedy_actions, heatmap_figure, state_values
    >>> from iql_torch.train import TorchLoop, TrainSettings
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(4, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 3))
    >>> r = TorchLoop(p, "iql", TrainSettings(max_episodes=100), seed=0).run()
    >>> greedy_actions(r, p)[0, 3, 3].item(), tuple(state_values(r, p).shape)   # no action at the goal
    (-1, (1, 4, 4))
    >>> fig = heatmap_figure(r, p)
"""

from iql_torch.core.lazy import lazy_names

__getattr__, __dir__, __all__ = lazy_names(__name__, {
    "defaults": ("SNAPSHOT_EVERY",),
    "animate": ("Snapshot", "episode_gif", "learning_gif", "learning_snapshots", "save_gif", "visit_counts"),
    "figures": ("PANEL_INCHES", "arrows_figure", "env_endpoints", "heatmap_figure", "new_figure", "optimal_path",
        "path_figure", "save_figure", "visits_figure"),
    "values": ("action_values", "env_list", "greedy_actions", "state_values"),
    "world": ("world_path_figure",),
})

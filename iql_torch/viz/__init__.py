"""Pictures of what a learner learned (matplotlib and Pillow; torch only, no TorchRL).

Modules, lowest first:

* ``values`` -- :func:`action_values` (any value source: a Q-table ``[S, A]`` / ``[B, S, A]``,
  a result, or a callable ``cells -> action values``), :func:`state_values` (max over the
  legal actions), :func:`greedy_actions` (masked argmax, lowest index on ties);
* ``figures`` -- :func:`heatmap_figure`, :func:`arrows_figure`, :func:`visits_figure`,
  :func:`path_figure` (learned path vs the planner's optimum), one panel per env, and
  :func:`save_figure` (PNG or SVG);
* ``animate`` -- :func:`episode_gif`, :func:`learning_snapshots`, :func:`learning_gif`,
  :func:`save_gif`, :func:`visit_counts`;
* ``world`` -- :func:`world_path_figure`: paths in metres over a map with a resolution (a ROS map);
* ``defaults`` -- :data:`SNAPSHOT_EVERY` (torch-free, for the command line).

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

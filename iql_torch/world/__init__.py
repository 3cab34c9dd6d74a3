"""The world: grid maps, their file formats and scenarios, shipped data, the exact planner,
the batched problem definition and rendering (torch and numpy only).

Modules, lowest first:

* ``errors``: :class:`MapFormatError` and :class:`EndpointError`.
* ``validate``: input checks shared with the env (:func:`is_int`, :func:`parse_per_env`).
* ``formats``: the Moving AI ``.map`` and plain ASCII text formats (characters, parsers).
* ``gridmap``: :class:`GridMap` (ASCII / ``.map`` text, random maps, reachability, metres).
* ``scenarios``: :class:`Scenario` rows of ``.scen`` files, :func:`load_scenarios`, :func:`save_scenarios`,
  :func:`spread_rows`.
* ``shipped``: the maps and scenarios shipped in ``envs/`` (:func:`load_shipped`, :func:`shipped_path`, ...).
* ``solver``: the planner's engine (batched Gauss-Seidel sweeps of the Bellman equations).
* ``planner``: exact shortest paths (:func:`distance_to_goal`, :func:`shortest_path_lengths`, ...).
* ``pairs``: :class:`PairPool` (per-episode (start, goal) pairs), :func:`all_pairs`, :func:`split_pairs`.
* ``pool_spec``: :func:`random_pool_spec`, a ``random:HxW:DENSITY`` spec read and checked (no torch).
* ``pools``: map pools, each episode's (map, start, goal) (:class:`RandomMapPool`, :class:`MapFilePool`, :func:`parse_pool`).
* ``problem``: :class:`GridProblem`, a batch of start/goal problems as tensors.
* ``render``: RGB arrays, PNG files and ASCII art of maps, agents and paths.
* ``footprint``: a robot's footprint in metres (:func:`inflate`, :func:`resample`, :func:`crop_to_free`, :func:`robot_map`, :func:`point_cell`, :func:`add_boxes`).
* ``waypoints``: paths in metres and their files (:func:`world_path`, :func:`save_paths`: CSV, JSON, nav_msgs/Path YAML).
* ``ros``: ROS map_server occupancy grids (YAML + PGM / PNG) in metres (:func:`load_ros_map`, :func:`read_occupancy`).
* ``loading``: :func:`load_map` (every map format) and :func:`load_ascii`.

Each name is loaded on first use.

Example:
    >>> from iql_torch.world import GridMap, shortest_path_lengths
    >>> shortest_path_lengths(GridMap.from_ascii("..\\n#."), [(0, 0)], [(1, 1)]).tolist()
    [2.0]
"""

from iql_torch.core.lazy import lazy_names

__getattr__, __dir__, __all__ = lazy_names(__name__, {
    "errors": ("EndpointError", "MapFormatError"),
    "formats": ("ASCII_BLOCKED", "ASCII_FREE", "ASCII_MARKERS", "MOVINGAI_BLOCKED", "MOVINGAI_FREE"),
    "gridmap": ("GridMap",),
    "loading": ("load_ascii", "load_map"),
    "planner": ("distance_to_goal", "neighbor_moves", "octile_distance", "path_length", "row_path_lengths",
        "shortest_path", "shortest_path_lengths"),
    "pairs": ("PairPool", "all_pairs", "split_pairs"),
    "pool_spec": ("random_pool_spec",),
    "pools": ("MapFilePool", "PoolDraw", "PoolDrawError", "RandomMapPool", "parse_pool"),
    "problem": ("GridProblem",),
    "footprint": ("add_boxes", "crop_to_free", "inflate", "point_cell", "resample", "robot_map",
        "squared_distance_within"),
    "waypoints": ("path_csv", "path_json", "path_ros_yaml", "save_paths", "world_path"),
    "ros": ("RosMapInfo", "load_ros_map", "read_map_yaml", "read_occupancy"),
    "render": ("AGENT", "FREE", "GOAL", "OBSTACLE", "PATH_COLOURS", "START", "render_ascii", "render_rgb", "save_png"),
    "scenarios": ("Scenario", "load_scenarios", "save_scenarios", "spread_rows"),
    "shipped": ("load_shipped", "scenario_file_beside", "shipped_names", "shipped_path", "shipped_ros_maps"),
    "validate": ("is_int", "parse_per_env"),
})

"""The world: grid maps, their file formats and scenarios, shipped data, the exact planner,
the batched problem definition and rendering (torch and numpy only).

Its modules (docs/design.md maps them) hold the map formats (:class:`GridMap`, Moving AI
``.map``, ROS map_server grids, :func:`load_map`), scenarios and shipped data, the exact planner
(:func:`shortest_path_lengths`), start/goal pairs and map pools, :class:`GridProblem`, rendering,
robot footprints and paths in metres.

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
    "shipped": ("check_map_spec", "load_shipped", "resolve_scen", "scenario_file_beside", "shipped_names",
        "shipped_path", "shipped_ros_maps"),
    "validate": ("is_int", "parse_per_env"),
})

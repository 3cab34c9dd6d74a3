"""The world: grid maps, their file formats and scenarios, shipped data, the exact planner,
the batched problem definition and rendering (torch and numpy only)."""

from .maps import (
    ASCII_BLOCKED, ASCII_FREE, ASCII_MARKERS, MOVINGAI_BLOCKED, MOVINGAI_FREE, EndpointError, GridMap, MapFormatError,
    Scenario, load_ascii, load_map, load_scenarios, load_shipped, save_scenarios, scenario_file_beside, shipped_names,
    shipped_path,
)
from .planner import distance_to_goal, neighbor_moves, octile_distance, path_length, shortest_path, shortest_path_lengths
from .problem import GridProblem
from .render import AGENT, FREE, GOAL, OBSTACLE, PATH_COLOURS, START, render_ascii, render_rgb, save_png

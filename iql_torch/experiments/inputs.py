"""What a reproduction runs on: the map, its scenarios, the endpoints and the exact optimum.

* :func:`resolve_map` -- a shipped map name, a map file (its scenarios from the ``.scen``
  file beside it, :func:`~iql_torch.world.scenario_file_beside`, or an ASCII map's ``S``
  and ``G`` markers) or a :class:`~iql_torch.world.GridMap`;
* :func:`map_spec_for_scen` -- the map a scenario file (:func:`~iql_torch.world.resolve_scen`) is for;
* :func:`endpoints` -- start and goal (given, or the first scenario row's);
* :func:`optimum` -- the planner's exact shortest path; :func:`map_digest` -- a map's short hash.

Example:
    >>> m, scen, src = resolve_map("empty-8-8")
    >>> start, goal = endpoints(m, scen)
    >>> src, start, goal, optimum(m, start, goal)["moves"]
    ('shipped:empty-8-8', (0, 0), (1, 0), 1)
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import torch

from iql_torch.world import (
    GridMap, Scenario, check_map_spec, load_ascii, load_map, load_scenarios, load_shipped, path_length,
    resolve_scen, scenario_file_beside, shortest_path, shortest_path_lengths,
)

__all__ = ["resolve_map", "map_spec_for_scen", "map_digest", "endpoints", "optimum"]


def _marker_scenario(path: Path, grid_map):
    """A one-row scenario from an ASCII map's ``S`` and ``G`` markers, or None.

    None for a Moving AI file, a ROS map YAML file, and an ASCII file without both markers.
    """
    if path.suffix.lower() in (".yaml", ".yml"):
        return None
    text = path.read_text(encoding="utf-8-sig", errors="replace")
    first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    if first.lower().startswith("type"):  # a Moving AI header: load_map read it as one
        return None
    _, start, goal = load_ascii(path)
    if start is None or goal is None:
        return None
    length = float(shortest_path_lengths(grid_map, [start], [goal])[0])
    return Scenario(0, path.name, grid_map.width, grid_map.height, start, goal, length)


def resolve_map(spec) -> tuple[object, list, str]:
    """``(grid_map, scenarios, source)`` for a shipped name, a map file path or a GridMap.

    A path's scenarios come from the ``.scen`` file beside it (see
    :func:`~iql_torch.world.scenario_file_beside`). An ASCII map with no ``.scen`` beside
    it but with ``S`` and ``G`` markers gets one scenario row from them (its
    ``optimal_length`` from the planner); otherwise the scenarios are ``[]``.

    Raises:
        FileNotFoundError: neither a shipped name nor an existing file.
        MapFormatError: a malformed map or scenario file.

    Example:
        >>> m, scen, src = resolve_map("paper-25-25")
        >>> (m.width, m.height, scen[0].start, src)
        (25, 25, (2, 2), 'shipped:paper-25-25')
        >>> import tempfile
        >>> f = Path(tempfile.mkdtemp()) / "tiny.txt"
        >>> _ = f.write_text("S..\\n.#.\\n..G\\n")
        >>> m, scen, _ = resolve_map(f)
        >>> scen[0].start, scen[0].goal, round(scen[0].optimal_length, 3)
        ((0, 0), (2, 2), 4.0)
    """
    if isinstance(spec, GridMap):
        return spec, [], f"GridMap:{spec.name}"
    check_map_spec(spec)
    s = os.fspath(spec)
    p = Path(s)
    if not p.is_file():
        grid_map, scen = load_shipped(s)
        return grid_map, scen, f"shipped:{s}"
    grid_map = load_map(p)
    scen = scenario_file_beside(p)
    if scen is not None:
        return grid_map, load_scenarios(scen, grid_map), str(p)
    marked = _marker_scenario(p, grid_map)
    return grid_map, ([] if marked is None else [marked]), str(p)


def map_spec_for_scen(scen_path: Path) -> str:
    """The map a scenario file is for: the file its first row names, beside it, else that map's shipped name.

    Raises:
        ValueError: the scenario file has no rows.

    Example:
        >>> Path(map_spec_for_scen(resolve_scen("empty-8-8-even-1.scen"))).name
        'empty-8-8.map'
    """
    rows = load_scenarios(scen_path)
    if not rows:
        raise ValueError(f"{scen_path}: no scenario rows")
    cand = scen_path.with_name(Path(rows[0].map_name.replace("\\", "/")).name)
    return str(cand) if cand.is_file() else rows[0].map_stem


def map_digest(grid_map) -> str:
    """A short SHA-256 of a map's obstacle grid (to tell maps apart in checkpoints and results).

    Example:
        >>> import torch
        >>> from iql_torch.world import GridMap
        >>> len(map_digest(GridMap(torch.zeros(2, 3, dtype=torch.bool))))
        16
    """
    obs = grid_map.obstacles.to(torch.uint8).numpy()
    h = hashlib.sha256(f"{obs.shape[0]}x{obs.shape[1]}:".encode() + obs.tobytes())
    return h.hexdigest()[:16]


def endpoints(grid_map, scenarios, start=None, goal=None) -> tuple[tuple[int, int], tuple[int, int]]:
    """Start and goal: the given ones, else the first scenario row's.

    Example:
        >>> from iql_torch.world import load_shipped
        >>> endpoints(*load_shipped("paper-25-25"))
        ((2, 2), (17, 17))
        >>> endpoints(*load_shipped("paper-25-25"), start=(0, 0), goal=(3, 2))
        ((0, 0), (3, 2))
    """
    if (start is None) != (goal is None):
        raise ValueError("give both --start and --goal, or neither (to use the map's first scenario row)")
    if start is None:
        if not scenarios:
            metres = " (train, demo: or --start-xy and --goal-xy in metres)" if grid_map.resolution else ""
            raise ValueError(f"map {grid_map.name!r} has no scenario (no .scen file beside it, and no S and G "
                             f"markers if it is an ASCII map): give --start X,Y and --goal X,Y{metres}")
        return tuple(scenarios[0].start), tuple(scenarios[0].goal)
    return tuple(int(v) for v in start), tuple(int(v) for v in goal)


def optimum(grid_map, start, goal) -> dict:
    """The exact octile shortest path (no corner cutting) from the planner.

    Returns ``{"octile", "moves", "path"}`` (path as ``[[x, y], ...]``).

    Example:
        >>> import torch
        >>> from iql_torch.world import GridMap
        >>> o = optimum(GridMap(torch.zeros(3, 3, dtype=torch.bool)), (0, 0), (2, 1))
        >>> round(o["octile"], 4), o["moves"]
        (2.4142, 2)
    """
    path = shortest_path(grid_map, tuple(start), tuple(goal))
    if path is None:
        raise ValueError(f"goal {tuple(goal)} is unreachable from start {tuple(start)}")
    path = [tuple(int(v) for v in c) for c in path]
    return {"octile": float(path_length(path)), "moves": len(path) - 1, "path": [list(c) for c in path]}

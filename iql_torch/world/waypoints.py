"""Paths in world coordinates: cells to map-frame points, and files a robot can use.

:func:`world_path` turns a path of cells into points in metres (cell centres; the first
and last can be the exact start and goal points).  :func:`save_paths` writes one or
more named paths as CSV (``path,index,x,y``), JSON, or YAML shaped like
``nav_msgs/Path`` (one document per path, ``---`` between them, as ``ros2 topic echo``
prints them; each pose's orientation faces the next point).

Example:
    >>> import torch
    >>> from iql_torch.world import GridMap
    >>> m = GridMap(torch.zeros(2, 2, dtype=torch.bool), resolution=0.5, origin=(1.0, 1.0, 0.0))
    >>> world_path(m, [(0, 1), (1, 0)])
    [(1.25, 1.25), (1.75, 1.75)]
    >>> print(path_csv({"learned": world_path(m, [(0, 1), (1, 0)])}), end="")
    path,index,x,y
    learned,0,1.25,1.25
    learned,1,1.75,1.75
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Mapping, Sequence, Union

from iql_torch.core.files import write_atomic

from .gridmap import GridMap

__all__ = ["world_path", "path_csv", "path_json", "path_ros_yaml", "save_paths", "PATH_SUFFIXES"]

Point = tuple[float, float]
Paths = Union[Mapping[str, Sequence[Point]], Sequence[Point]]
#: the suffixes :func:`save_paths` writes
PATH_SUFFIXES = (".csv", ".json", ".yaml", ".yml")


def world_path(grid_map: GridMap, cells, *, start_xy: Point | None = None, goal_xy: Point | None = None
               ) -> list[Point]:
    """The map-frame points (metres) of a path of cells ``[(x, y), ...]``: the cells' centres,
    with the first replaced by ``start_xy`` and the last by ``goal_xy`` where given.

    Example:
        >>> import torch
        >>> m = GridMap(torch.zeros(1, 3, dtype=torch.bool), resolution=1.0)
        >>> world_path(m, [(0, 0), (1, 0), (2, 0)], start_xy=(0.1, 0.2), goal_xy=(2.9, 0.5))
        [(0.1, 0.2), (1.5, 0.5), (2.9, 0.5)]
    """
    points = grid_map.cells_to_world(cells)
    if points and start_xy is not None:
        points[0] = (float(start_xy[0]), float(start_xy[1]))
    if points and goal_xy is not None:
        points[-1] = (float(goal_xy[0]), float(goal_xy[1]))
    return points


def _named(paths: Paths) -> dict[str, list[Point]]:
    if isinstance(paths, Mapping):
        out = {str(k): [(float(x), float(y)) for x, y in v] for k, v in paths.items()}
    else:
        out = {"path": [(float(x), float(y)) for x, y in paths]}
    for name, pts in out.items():
        if not all(math.isfinite(c) for p in pts for c in p):
            raise ValueError(f"path {name!r} has a point that is not finite")
    return out


def path_csv(paths: Paths) -> str:
    """CSV text, one row per point: ``path,index,x,y`` (metres).

    Example:
        >>> print(path_csv([(0.0, 1.5)]), end="")
        path,index,x,y
        path,0,0.0,1.5
    """
    rows = ["path,index,x,y"]
    for name, pts in _named(paths).items():
        if "," in name or "\n" in name:
            raise ValueError(f"a path name for CSV cannot hold a comma or a newline, got {name!r}")
        rows += [f"{name},{i},{x!r},{y!r}" for i, (x, y) in enumerate(pts)]
    return "\n".join(rows) + "\n"


def path_json(paths: Paths, frame_id: str = "map") -> dict:
    """A JSON-able dict: ``{"frame_id": ..., "units": "m", "paths": {name: [[x, y], ...]}}``.

    Example:
        >>> path_json({"optimal": [(0.0, 1.5)]})["paths"]
        {'optimal': [[0.0, 1.5]]}
    """
    return {"frame_id": str(frame_id), "units": "m",
            "paths": {k: [[x, y] for x, y in v] for k, v in _named(paths).items()}}


def _headings(pts: list[Point]) -> list[float]:
    """Each point's yaw towards the next one (the last keeps the one before; a lone point 0)."""
    yaws, last = [], 0.0
    for (x0, y0), (x1, y1) in zip(pts, pts[1:]):
        if (x0, y0) != (x1, y1):
            last = math.atan2(y1 - y0, x1 - x0)
        yaws.append(last)
    return yaws + [last] if pts else []


def path_ros_yaml(paths: Paths, frame_id: str = "map") -> str:
    """``nav_msgs/Path`` messages as YAML, one document per path.

    Each pose is ``position {x, y, z: 0}`` and a yaw-only quaternion facing the next point.

    Example:
        >>> print(path_ros_yaml([(0.0, 0.0), (0.0, 1.0)]), end="")  # doctest: +NORMALIZE_WHITESPACE
        header:
          frame_id: map
          stamp: {sec: 0, nanosec: 0}
        poses:
        - header:
            frame_id: map
            stamp: {sec: 0, nanosec: 0}
          pose:
            position: {x: 0.0, y: 0.0, z: 0.0}
            orientation: {x: 0.0, y: 0.0, z: 0.7071067811865475, w: 0.7071067811865476}
        - header:
            frame_id: map
            stamp: {sec: 0, nanosec: 0}
          pose:
            position: {x: 0.0, y: 1.0, z: 0.0}
            orientation: {x: 0.0, y: 0.0, z: 0.7071067811865475, w: 0.7071067811865476}
    """
    frame = str(frame_id)
    if not frame or any(c in frame for c in ":#{}[],\n'\"") or frame != frame.strip():
        raise ValueError(f"frame_id must be a plain name (letters, digits, '_', '/'), got {frame_id!r}")
    docs = []
    stamp = "stamp: {sec: 0, nanosec: 0}"
    for pts in _named(paths).values():
        lines = ["header:", f"  frame_id: {frame}", f"  {stamp}", "poses:" + ("" if pts else " []")]
        for (x, y), yaw in zip(pts, _headings(pts)):
            lines += ["- header:", f"    frame_id: {frame}", f"    {stamp}", "  pose:",
                      f"    position: {{x: {x!r}, y: {y!r}, z: 0.0}}",
                      f"    orientation: {{x: 0.0, y: 0.0, z: {math.sin(yaw / 2)!r}, w: {math.cos(yaw / 2)!r}}}"]
        docs.append("\n".join(lines) + "\n")
    return "---\n".join(docs)


def save_paths(file, paths: Paths, *, frame_id: str = "map") -> Path:
    """Write paths (a list of points, or ``{name: points}``) in the format of the file's
    suffix: ``.csv``, ``.json``, or ``.yaml`` / ``.yml`` (``nav_msgs/Path``); returns the path.

    Example:
        >>> import tempfile, os
        >>> f = save_paths(os.path.join(tempfile.mkdtemp(), "p.json"), {"learned": [(1.0, 2.0)]})
        >>> json.loads(f.read_text())["paths"]["learned"]
        [[1.0, 2.0]]
    """
    file = Path(file)
    suffix = file.suffix.lower()
    if suffix == ".csv":
        text = path_csv(paths)
    elif suffix == ".json":
        text = json.dumps(path_json(paths, frame_id), indent=1) + "\n"
    elif suffix in (".yaml", ".yml"):
        text = path_ros_yaml(paths, frame_id)
    else:
        raise ValueError(f"{file}: a path file is .csv, .json or .yaml / .yml, got {file.suffix or 'no suffix'!r}")
    return write_atomic(file, text.encode("utf-8"))

"""Pictures of grid maps, agents and paths: RGB arrays, PNG files and ASCII art.

The colours follow the paper's Fig. 2: free cells white, obstacles black, the start a red
dot, the goal a yellow square. The agent is a blue cell and each path is a polyline through
the centres of its cells, in its own colour (see :data:`PATH_COLOURS`).

Cells are given as ``(x, y) = (column, row)``, ``(0, 0)`` upper-left, as everywhere in
the public API. A map may be a :class:`~iql_torch.world.gridmap.GridMap` (anything with an
``obstacles`` attribute), a bool tensor or a bool numpy array ``[H, W]`` (True = blocked).

Example:
    >>> import torch
    >>> obstacles = torch.tensor([[False, True], [False, False]])
    >>> print(render_ascii(obstacles, start=(0, 0), goal=(1, 1)))
    S#
    .G
    >>> render_rgb(obstacles, scale=4).shape
    (8, 8, 3)
"""

from __future__ import annotations

import io
import os
from typing import Iterable

import numpy as np
import torch

from iql_torch.core.files import write_atomic

__all__ = [
    "FREE",
    "OBSTACLE",
    "START",
    "GOAL",
    "AGENT",
    "PATH_COLOURS",
    "render_rgb",
    "render_ascii",
    "save_png",
]

FREE = (255, 255, 255)
OBSTACLE = (0, 0, 0)
START = (220, 20, 20)
GOAL = (255, 215, 0)
AGENT = (0, 0, 255)
#: One colour per path, cycled; none of them is white, black, the start red, the goal
#: yellow or the agent blue.
PATH_COLOURS = (
    (0, 160, 0),
    (255, 128, 0),
    (200, 0, 200),
    (0, 180, 200),
    (120, 60, 180),
    (140, 86, 75),
    (227, 119, 194),
    (128, 128, 0),
    (127, 127, 127),
    (0, 110, 110),
)


def _obstacles(grid_map_or_obstacles) -> np.ndarray:
    """Bool numpy [H, W] from a GridMap, a bool tensor or a bool array."""
    obs = getattr(grid_map_or_obstacles, "obstacles", grid_map_or_obstacles)
    if isinstance(obs, torch.Tensor):
        if obs.dtype != torch.bool:
            raise TypeError(f"obstacles must be a bool tensor (True = blocked), got {obs.dtype}")
        obs = obs.detach().cpu().numpy()
    else:
        obs = np.asarray(obs)
        if obs.dtype != np.bool_:
            raise TypeError(f"obstacles must be a bool array (True = blocked), got {obs.dtype}")
    if obs.ndim != 2 or obs.shape[0] == 0 or obs.shape[1] == 0:
        raise ValueError(f"obstacles must have shape [H, W], got {tuple(obs.shape)}")
    return obs


def _xy(cell, name: str, height: int, width: int) -> tuple[int, int] | None:
    """An (x, y) pair of ints, checked to lie on the grid."""
    if cell is None:
        return None
    if isinstance(cell, torch.Tensor):
        cell = cell.detach().cpu().reshape(-1).tolist()
    cell = tuple(cell)
    if len(cell) != 2:
        raise ValueError(f"{name} must be an (x, y) pair, got {cell!r}")
    x, y = (int(v) for v in cell)
    if not (0 <= x < width and 0 <= y < height):
        raise ValueError(f"{name} (x, y) = ({x}, {y}) is off the {width}x{height} grid")
    return x, y


def _is_pair(item) -> bool:
    if isinstance(item, torch.Tensor):
        return item.dim() == 0
    return isinstance(item, (int, np.integer))


def _paths(paths, height: int, width: int) -> list[list[tuple[int, int]]]:
    """A list of paths (each a list of (x, y)); a single path is accepted as well."""
    if paths is None:
        return []
    if isinstance(paths, (torch.Tensor, np.ndarray)):
        arr = paths.detach().cpu().numpy() if isinstance(paths, torch.Tensor) else paths
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[-1] != 2:
            raise ValueError(f"a path array must have shape [L, 2] or [P, L, 2], got {arr.shape}")
        paths = arr.tolist()
    paths = list(paths)
    # a single path [(x, y), ...] rather than a list of paths
    if paths and len(paths[0]) == 2 and all(_is_pair(v) for v in paths[0]):
        paths = [paths]
    out = []
    for p, path in enumerate(paths):
        if isinstance(path, torch.Tensor):
            path = path.detach().cpu().tolist()
        out.append([_xy(c, f"paths[{p}] cell", height, width) for c in path])
    return out


def _inputs(grid_map_or_obstacles, agent, start, goal, paths):
    """The obstacles and the checked agent, start, goal and paths of a picture."""
    obs = _obstacles(grid_map_or_obstacles)
    h, w = obs.shape
    return obs, _xy(agent, "agent", h, w), _xy(start, "start", h, w), _xy(goal, "goal", h, w), _paths(paths, h, w)


def render_rgb(
    grid_map_or_obstacles,
    *,
    agent=None,
    start=None,
    goal=None,
    paths: Iterable | None = None,
    scale: int = 16,
) -> np.ndarray:
    """An RGB picture of a map, ``uint8 [H * scale, W * scale, 3]``.

    Args:
        grid_map_or_obstacles: a GridMap or a bool ``[H, W]`` tensor/array (True = blocked).
        agent: (x, y) of the agent, drawn as a blue cell (on top of everything).
        start: (x, y), drawn as a red dot (a red cell when ``scale < 3``), over the paths.
        goal: (x, y), drawn as a yellow cell, over the paths.
        paths: a list of paths, each a sequence of (x, y) cells (a single path is also
            accepted), drawn as polylines through the cell centres, one colour per path
            from :data:`PATH_COLOURS`. A one-cell path is drawn as a dot.
        scale: pixels per cell side.

    Example:
        >>> import torch
        >>> obs = torch.tensor([[False, True, False]])
        >>> img = render_rgb(obs, goal=(2, 0), scale=2)
        >>> img.shape, img[0, 0].tolist(), img[0, 2].tolist(), img[0, 4].tolist()
        ((2, 6, 3), [255, 255, 255], [0, 0, 0], [255, 215, 0])
    """
    from PIL import Image, ImageDraw

    obs, agent, start, goal, paths = _inputs(grid_map_or_obstacles, agent, start, goal, paths)
    scale = int(scale)
    if scale < 1:
        raise ValueError(f"scale must be >= 1, got {scale}")

    cells = np.where(obs[..., None], np.array(OBSTACLE, np.uint8), np.array(FREE, np.uint8))
    rgb = np.repeat(np.repeat(cells.astype(np.uint8), scale, axis=0), scale, axis=1)

    def fill(cell, colour):
        x, y = cell
        rgb[y * scale : (y + 1) * scale, x * scale : (x + 1) * scale] = colour

    image = Image.fromarray(rgb)
    draw = ImageDraw.Draw(image)
    half = scale // 2
    width = max(1, scale // 4)
    for p, path in enumerate(paths):
        colour = PATH_COLOURS[p % len(PATH_COLOURS)]
        pts = [(x * scale + half, y * scale + half) for x, y in path]
        if len(pts) == 1:
            r = max(0, width // 2)
            (cx, cy), = pts
            draw.rectangle([cx - r, cy - r, cx + r, cy + r], fill=colour)
        elif pts:
            draw.line(pts, fill=colour, width=width, joint="curve")
    if goal is not None:
        x, y = goal
        draw.rectangle([x * scale, y * scale, (x + 1) * scale - 1, (y + 1) * scale - 1], fill=GOAL)
    if start is not None and scale < 3:
        x, y = start
        draw.rectangle([x * scale, y * scale, (x + 1) * scale - 1, (y + 1) * scale - 1], fill=START)
    elif start is not None:
        x, y = start
        inset = scale * 0.2
        draw.ellipse(
            [x * scale + inset, y * scale + inset, (x + 1) * scale - 1 - inset, (y + 1) * scale - 1 - inset],
            fill=START,
        )
    rgb = np.array(image, dtype=np.uint8)
    if agent is not None:
        fill(agent, AGENT)
    return rgb


def render_ascii(
    grid_map_or_obstacles,
    *,
    agent=None,
    start=None,
    goal=None,
    paths: Iterable | None = None,
) -> str:
    """ASCII picture of a map: ``#`` obstacle, ``.`` free, ``*`` path cell, ``S`` start,
    ``G`` goal, ``A`` agent (later ones win where they overlap). Rows are joined by
    newlines, with no trailing newline.

    Example:
        >>> import torch
        >>> obs = torch.tensor([[False, False, False], [True, True, False]])
        >>> print(render_ascii(obs, start=(0, 0), goal=(2, 1), paths=[[(0, 0), (1, 0), (2, 1)]]))
        S*.
        ##G
    """
    obs, agent, start, goal, paths = _inputs(grid_map_or_obstacles, agent, start, goal, paths)
    chars = [["#" if b else "." for b in row] for row in obs.tolist()]
    for path in paths:
        for x, y in path:
            chars[y][x] = "*"
    for cell, ch in ((start, "S"), (goal, "G"), (agent, "A")):
        if cell is not None:
            chars[cell[1]][cell[0]] = ch
    return "\n".join("".join(row) for row in chars)


def save_png(path: str | os.PathLike, rgb: np.ndarray) -> str:
    """Write an RGB ``uint8 [H, W, 3]`` array (e.g. from :func:`render_rgb`) to a PNG file.

    Returns the path as a string.

    Example:
        >>> import tempfile, os, torch
        >>> f = os.path.join(tempfile.mkdtemp(), "map.png")
        >>> save_png(f, render_rgb(torch.zeros(2, 3, dtype=torch.bool), scale=4)) == f
        True
    """
    from PIL import Image

    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[-1] != 3:
        raise ValueError(f"rgb must be a uint8 array [H, W, 3], got {rgb.dtype} {rgb.shape}")
    path = os.fspath(path)
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    write_atomic(path, buf.getvalue())  # a failure: "cannot write PATH: reason", no temporary file left
    return path

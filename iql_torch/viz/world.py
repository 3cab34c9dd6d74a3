"""Paths drawn over a map in metres (a map with a resolution: a ROS map).

:func:`world_path_figure` draws the map's cells at their place in the map frame (the
origin's yaw too), axes in metres, and each path as a line through its points.  Given the
map as loaded (``background``) beside the grid planned on, the cells the robot's
footprint added are drawn lighter than the obstacles themselves.

Example:
    >>> import torch
    >>> from iql_torch.world import GridMap
    >>> m = GridMap(torch.tensor([[False, True], [False, False]]), resolution=0.5, origin=(-1.0, 0.0, 0.0))
    >>> fig = world_path_figure(m, {"learned": [(-0.75, 0.25), (-0.25, 0.25)]})
    >>> ax = fig.axes[0]
    >>> ax.get_xlabel(), [round(float(v), 2) for v in ax.get_xlim()], [ln.get_label() for ln in ax.get_lines()][:1]
    ('x (m)', [-1.0, 0.0], ['learned'])
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from .figures import new_figure

__all__ = ["world_path_figure", "PATH_STYLES"]

#: line colours of the paths, by name (others cycle through matplotlib's colours)
PATH_STYLES = {"optimal": "tab:green", "learned": "tab:orange"}


def world_path_figure(grid_map, paths: Mapping[str, Sequence[tuple[float, float]]], *, background=None):
    """A figure of ``paths`` (``{name: [(x, y), ...]}``, metres) over ``grid_map``.

    Blocked cells are dark grey, free cells white; with ``background`` (the map before
    inflation or resampling, same frame) its obstacles are dark and the cells blocked
    only on ``grid_map`` light grey.  The first point of each path is marked ``o``, the
    last ``*``.  ValueError for a map without a resolution.

    Example:
        >>> import torch
        >>> from iql_torch.world import GridMap
        >>> world_path_figure(GridMap.from_ascii(".."), {})
        Traceback (most recent call last):
        ...
        ValueError: world_path_figure needs a map with a resolution in metres; map 'ascii' has none
    """
    from matplotlib.transforms import Affine2D

    if grid_map.resolution is None:
        raise ValueError(f"world_path_figure needs a map with a resolution in metres; map {grid_map.name!r} has none")
    w_m, h_m = grid_map.width * grid_map.resolution, grid_map.height * grid_map.resolution
    aspect = h_m / w_m if w_m else 1.0
    fig = new_figure(6.0, max(2.0, min(18.0, 6.0 * aspect + 0.8)))
    ax = fig.add_subplot(1, 1, 1)
    ox, oy, yaw = grid_map.origin
    frame = Affine2D().rotate(yaw).translate(ox, oy) + ax.transData
    shade = np.where(grid_map.obstacles.numpy(), 0.25, 1.0)
    for layer in [background] if background is not None else []:
        if layer.resolution is None:
            raise ValueError("the background map needs a resolution in metres too")
        bw, bh = layer.width * layer.resolution, layer.height * layer.resolution
        bx, by, byaw = layer.origin
        img = np.where(layer.obstacles.numpy(), 0.25, 1.0)
        ax.imshow(img, cmap="gray", vmin=0, vmax=1, extent=(0, bw, 0, bh), interpolation="nearest",
                  transform=Affine2D().rotate(byaw).translate(bx, by) + ax.transData, zorder=0)
        shade = np.where(grid_map.obstacles.numpy(), 0.75, 1.0)  # the footprint's margin, over the obstacles
        shade = np.ma.masked_where(shade == 1.0, shade)
    ax.imshow(shade, cmap="gray", vmin=0, vmax=1, extent=(0, w_m, 0, h_m), interpolation="nearest",
              transform=frame, zorder=0.5, alpha=0.8 if background is not None else 1.0)
    corners = np.array([[0, 0], [w_m, 0], [0, h_m], [w_m, h_m]])
    c, s = np.cos(yaw), np.sin(yaw)
    xs, ys = ox + c * corners[:, 0] - s * corners[:, 1], oy + s * corners[:, 0] + c * corners[:, 1]
    for i, (name, pts) in enumerate(paths.items()):
        if not len(pts):
            continue
        a = np.asarray(pts, dtype=float)
        colour = PATH_STYLES.get(name, f"C{i % 10}")
        lw = 5 if name == "optimal" else 2  # wide beneath the others: visible where a path follows it
        ax.plot(a[:, 0], a[:, 1], "-", color=colour, lw=lw, alpha=0.6 if name == "optimal" else 1.0, label=name,
                zorder=2 + i)
        ax.plot(a[0, 0], a[0, 1], "o", color=colour, ms=7, zorder=3 + i)
        ax.plot(a[-1, 0], a[-1, 1], "*", color=colour, ms=12, zorder=3 + i)
    ax.set_xlim(xs.min(), xs.max())
    ax.set_ylim(ys.min(), ys.max())
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{grid_map.name}: {grid_map.width}x{grid_map.height} cells of {grid_map.resolution:g} m",
                 fontsize=10)
    if any(len(p) for p in paths.values()):
        ax.legend(loc="best", fontsize=8)
    return fig

"""A robot's footprint on a map in metres: obstacle inflation, resampling, cropping, points.

:func:`inflate` (a disc robot becomes a point), :func:`resample` (coarser cells, blocked
when any fine cell is), :func:`crop_to_free`, :func:`robot_map` (the three in order),
:func:`point_cell` (a start or goal in metres) and :func:`add_boxes` (obstacles in metres).

Example:
    >>> import torch
    >>> from iql_torch.world import GridMap
    >>> m = GridMap.from_ascii(".....\\n.....\\n..#..\\n.....\\n.....")
    >>> m = GridMap(m.obstacles, resolution=0.1)
    >>> for row in inflate(m, 0.15).obstacles.int().tolist():
    ...     print(row)
    [0, 0, 0, 0, 0]
    [0, 1, 1, 1, 0]
    [0, 1, 1, 1, 0]
    [0, 1, 1, 1, 0]
    [0, 0, 0, 0, 0]
    >>> r = resample(m, 0.2)
    >>> (r.width, r.height, r.resolution), r.obstacles.tolist()
    ((3, 3, 0.2), [[True, True, True], [False, True, True], [False, False, True]])
"""

from __future__ import annotations

import math

import torch

from .errors import EndpointError
from .gridmap import GridMap

__all__ = ["squared_distance_within", "inflate", "resample", "crop_to_free", "robot_map", "point_cell", "add_boxes"]


def _metres(grid_map: GridMap, what: str) -> float:
    if grid_map.resolution is None:
        raise ValueError(f"{what} needs a map with a resolution in metres; map {grid_map.name!r} has none "
                         "(a ROS map .yaml has one)")
    return grid_map.resolution


def squared_distance_within(obstacles: torch.Tensor, reach: int) -> torch.Tensor:
    """Squared Euclidean distance (in cells, centre to centre) to the nearest blocked cell,
    exact where it is at most ``reach`` cells along x, ``inf`` beyond (float64 ``[H, W]``).

    Example:
        >>> obs = torch.tensor([[False, False, False, True]])
        >>> squared_distance_within(obs, 2).tolist()
        [[inf, 4.0, 1.0, 0.0]]
    """
    obs = torch.as_tensor(obstacles, dtype=torch.bool, device="cpu")
    if obs.ndim != 2:
        raise ValueError(f"obstacles must be a 2-D grid, got shape {tuple(obs.shape)}")
    reach = int(reach)
    if reach < 0:
        raise ValueError(f"reach must be >= 0 cells, got {reach}")
    h, w = obs.shape
    rows = torch.arange(h, dtype=torch.int64).unsqueeze(1).expand(h, w)
    big = 4 * (h + w + 1)
    above = torch.where(obs, rows, torch.full_like(rows, -big)).cummax(0).values  # last blocked row at or above
    below = torch.where(obs, rows, torch.full_like(rows, 2 * big)).flip(0).cummin(0).values.flip(0)
    dv = torch.minimum(rows - above, below - rows).to(torch.float64)  # vertical distance in the column
    dv2 = torch.where(dv < big, dv * dv, torch.full_like(dv, math.inf))
    out = dv2.clone()
    for dx in range(1, min(reach, w - 1) + 1):  # a few whole-grid shifts, not a loop over cells
        d = float(dx * dx)
        out[:, dx:] = torch.minimum(out[:, dx:], dv2[:, :-dx] + d)
        out[:, :-dx] = torch.minimum(out[:, :-dx], dv2[:, dx:] + d)
    return out


def inflate(grid_map: GridMap, radius: float) -> GridMap:
    """The map with every cell within ``radius`` metres of an obstacle blocked.

    A cell is blocked when the distance between its centre and the centre of some
    blocked cell is at most ``radius`` (a tolerance of 1e-9 cells absorbs rounding).
    ``radius`` 0 returns the map unchanged.  Name, resolution and origin are kept.

    Example:
        >>> m = GridMap(torch.tensor([[False, False, True]]), resolution=0.5)
        >>> inflate(m, 0.5).obstacles.tolist(), inflate(m, 0.49).obstacles.tolist()
        ([[False, True, True]], [[False, False, True]])
    """
    res = _metres(grid_map, "inflate")
    radius = float(radius)
    if not (math.isfinite(radius) and radius >= 0):
        raise ValueError(f"the robot radius must be a finite number of metres >= 0, got {radius!r}")
    r = radius / res
    if r < 1.0 - 1e-9:
        return grid_map
    d2 = squared_distance_within(grid_map.obstacles, math.floor(r + 1e-9))
    return GridMap(d2 <= r * r + 1e-9, name=grid_map.name, resolution=res, origin=grid_map.origin)


def _shift_origin(grid_map: GridMap, cols: int, rows_up: int, res: float) -> tuple[float, float, float]:
    """The origin moved by ``cols`` cells along the map's x and ``rows_up`` cells along its y."""
    ox, oy, yaw = grid_map.origin
    lx, ly = cols * res, rows_up * res
    if yaw == 0.0:
        return (ox + lx, oy + ly, yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    return (ox + c * lx - s * ly, oy + s * lx + c * ly, yaw)


def resample(grid_map: GridMap, resolution: float) -> GridMap:
    """The map at a coarser ``resolution`` (metres per cell), an integer multiple of its own.

    A coarse cell is blocked when any fine cell in it is.  The coarse grid starts at the
    origin (the lower-left corner); where the map's size is not a multiple, the coarse
    cells of the top row and right column reach past it and that part counts as blocked
    (it is not known to be free).

    Example:
        >>> m = GridMap(torch.tensor([[False, False, False], [True, False, False]]), resolution=1.0)
        >>> resample(m, 2.0).obstacles.tolist()
        [[True, True]]
    """
    res = _metres(grid_map, "resample")
    resolution = float(resolution)
    if not (math.isfinite(resolution) and resolution > 0):
        raise ValueError(f"the planning resolution must be a positive number of metres, got {resolution!r}")
    k = round(resolution / res)
    if k < 1 or not math.isclose(k * res, resolution, rel_tol=1e-6):
        raise ValueError(f"the planning resolution {resolution:g} m is not a whole multiple of the map's "
                         f"{res:g} m per cell")
    if k == 1:
        return grid_map
    h, w = grid_map.height, grid_map.width
    ch, cw = -(-h // k), -(-w // k)
    padded = torch.ones(ch * k, cw * k, dtype=torch.bool)
    padded[ch * k - h:, :w] = grid_map.obstacles  # pad at the top (highest y) and on the right
    coarse = padded.view(ch, k, cw, k).any(3).any(1)
    return GridMap(coarse, name=grid_map.name, resolution=resolution, origin=grid_map.origin)


def crop_to_free(grid_map: GridMap, margin: int = 1) -> GridMap:
    """The bounding box of the free cells plus ``margin`` cells on each side (within the map).

    The origin moves with the box, so each kept cell is where it was in metres.  Paths
    are the same: the cells cut off are blocked.  A map with no free cell is returned as is.

    Example:
        >>> m = GridMap(torch.tensor([[True, True, True, True], [True, False, True, True], [True] * 4]),
        ...             resolution=0.5, origin=(1.0, 1.0, 0.0))
        >>> c = crop_to_free(m, margin=0)
        >>> c.obstacles.tolist(), c.origin, c.cell_to_world(0, 0) == m.cell_to_world(1, 1)
        ([[False]], (1.5, 1.5, 0.0), True)
    """
    margin = int(margin)
    if margin < 0:
        raise ValueError(f"margin must be >= 0 cells, got {margin}")
    free = grid_map.free
    if not bool(free.any()):
        return grid_map
    rows = free.any(1).nonzero().flatten()
    cols = free.any(0).nonzero().flatten()
    r0, r1 = max(int(rows[0]) - margin, 0), min(int(rows[-1]) + margin, grid_map.height - 1)
    c0, c1 = max(int(cols[0]) - margin, 0), min(int(cols[-1]) + margin, grid_map.width - 1)
    origin = grid_map.origin
    if grid_map.resolution is not None:
        origin = _shift_origin(grid_map, c0, grid_map.height - 1 - r1, grid_map.resolution)
    return GridMap(grid_map.obstacles[r0:r1 + 1, c0:c1 + 1], name=grid_map.name, resolution=grid_map.resolution,
                   origin=origin)


def robot_map(grid_map: GridMap, *, radius: float = 0.0, resolution: float | None = None,
              crop: bool = False) -> GridMap:
    """The grid a disc robot of ``radius`` metres plans on: inflated at the map's own
    resolution, then resampled to ``resolution`` (None: kept), then cropped to its free
    cells (``crop``).

    Example:
        >>> m = GridMap(torch.zeros(4, 4, dtype=torch.bool), resolution=0.05)
        >>> r = robot_map(m, radius=0.0, resolution=0.1)
        >>> (r.width, r.height, r.resolution)
        (2, 2, 0.1)
    """
    out = inflate(grid_map, radius) if radius else grid_map
    if resolution is not None:
        out = resample(out, resolution)
    return crop_to_free(out) if crop else out


def point_cell(grid_map: GridMap, xy, what: str = "start") -> tuple[int, int]:
    """The free cell holding the point ``xy`` (metres, map frame) for a start or goal.

    Raises EndpointError naming the point and the cell when the cell is blocked (an
    obstacle, or within the robot's radius of one), ValueError off the map.

    Example:
        >>> m = GridMap(torch.tensor([[False, True]]), resolution=0.5, name="m")
        >>> point_cell(m, (0.2, 0.3))
        (0, 0)
        >>> point_cell(m, (0.7, 0.3), "goal")
        Traceback (most recent call last):
        ...
        iql_torch.world.errors.EndpointError: goal (0.7, 0.3) m is in cell (1, 0) of map 'm', which is blocked (an obstacle, or within the robot's radius of one)
    """
    x, y = (float(v) for v in xy)
    try:
        cell = grid_map.world_to_cell(x, y)
    except ValueError as e:
        raise EndpointError(f"{what} {e}", endpoint=what) from None
    if not grid_map.is_free(*cell):
        raise EndpointError(f"{what} ({x:g}, {y:g}) m is in cell {cell} of map {grid_map.name!r}, which is blocked "
                            "(an obstacle, or within the robot's radius of one)", endpoint=what, cell=cell)
    return cell


def add_boxes(grid_map: GridMap, boxes) -> GridMap:
    """The map with every cell whose centre lies in one of ``boxes`` blocked.

    A box is ``(xmin, ymin, xmax, ymax)`` in metres in the map frame (edges included).
    Name, size, resolution and origin are kept, so a learner's Q-table of the old map
    fits the new one.

    Example:
        >>> m = GridMap(torch.zeros(2, 3, dtype=torch.bool), resolution=1.0, name="m")
        >>> add_boxes(m, [(0.9, 0.0, 2.0, 1.2)]).obstacles.int().tolist()
        [[0, 0, 0], [0, 1, 0]]
    """
    res = _metres(grid_map, "add_boxes")
    h, w = grid_map.height, grid_map.width
    ox, oy, yaw = grid_map.origin
    lx = (torch.arange(w, dtype=torch.float64) + 0.5) * res
    ly = (h - torch.arange(h, dtype=torch.float64) - 0.5) * res
    lx, ly = lx.view(1, w).expand(h, w), ly.view(h, 1).expand(h, w)
    c, s = math.cos(yaw), math.sin(yaw)
    x, y = ox + c * lx - s * ly, oy + s * lx + c * ly  # every cell centre in the map frame
    blocked = grid_map.obstacles.clone()
    for box in boxes:
        try:
            x0, y0, x1, y1 = (float(v) for v in box)
        except (TypeError, ValueError):
            raise ValueError(f"a box is (xmin, ymin, xmax, ymax) in metres, got {box!r}") from None
        if not all(math.isfinite(v) for v in (x0, y0, x1, y1)) or x0 > x1 or y0 > y1:
            raise ValueError(f"a box needs finite xmin <= xmax and ymin <= ymax, got {box!r}")
        blocked |= (x >= x0 - 1e-9) & (x <= x1 + 1e-9) & (y >= y0 - 1e-9) & (y <= y1 + 1e-9)
    return GridMap(blocked, name=grid_map.name, resolution=res, origin=grid_map.origin)

"""Grid maps: :class:`GridMap` (an occupancy grid), its files and random maps.

Coordinates: a cell is ``(x, y) = (column, row)`` with ``(0, 0)`` the upper-left
corner, in every public function.  Tensors are indexed ``[row, col]`` and the flat
cell index is ``row * width + col``.  The file readers are in :mod:`iql_torch.world.loading`
(formats: :mod:`iql_torch.world.formats` and :mod:`iql_torch.world.ros`);
:meth:`GridMap.save` writes ``.map``.
Whether a goal can be reached (:meth:`GridMap.check_endpoints`, :meth:`GridMap.random`)
is decided by a connected-component labelling of the free cells, here, without the planner.

Example:
    >>> m = GridMap.from_ascii("S.#\\n..G")
    >>> (m.height, m.width, m.is_free(2, 0))
    (2, 3, False)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import torch

from iql_torch.core.files import write_atomic

from .errors import EndpointError
from .formats import _parse_ascii
from .validate import _as_cell

__all__ = ["GridMap"]

PathLike = Union[str, Path]
Cell = tuple[int, int]


@dataclass(frozen=True, eq=False)
class GridMap:
    """A static occupancy grid.

    ``obstacles`` is a CPU bool tensor ``[height, width]`` (True = blocked); it is
    copied on construction and must not be modified afterwards.  Two maps are
    equal when their names and obstacle grids are equal; maps are hashable.

    A map read from a ROS occupancy grid also knows where it lies in metres:
    ``resolution`` (metres per cell side, ``None`` for a grid in cells only) and
    ``origin`` ``(x, y, yaw)``, the map-frame pose of the lower-left corner of the
    bottom row (the last row; row 0 is the top, the highest y).  Equality ignores
    them.  :meth:`cell_to_world` and :meth:`world_to_cell` convert.

    Example:
        >>> m = GridMap(torch.tensor([[False, True], [False, False]]), name="tiny")
        >>> (m.height, m.width, m.n_cells, m.is_free(1, 0), m.cell_index(1, 1), m.cell_xy(3))
        (2, 2, 4, False, 3, (1, 1))
        >>> print(m.to_ascii(), end="")
        .#
        ..
    """

    obstacles: torch.Tensor
    name: str = "map"
    resolution: float | None = field(default=None, compare=False)
    origin: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0), compare=False)
    _hash: int = field(default=0, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        obs = torch.as_tensor(self.obstacles)
        if obs.ndim != 2 or obs.shape[0] == 0 or obs.shape[1] == 0:
            raise ValueError(f"obstacles must be a non-empty 2-D grid, got shape {tuple(obs.shape)}")
        if obs.dtype != torch.bool:
            if obs.is_floating_point() or obs.is_complex() or not bool(((obs == 0) | (obs == 1)).all()):
                raise ValueError("obstacles must be a bool tensor (or integers 0/1)")
            obs = obs != 0
        obs = obs.detach().to(device="cpu").clone().contiguous()
        object.__setattr__(self, "obstacles", obs)
        object.__setattr__(self, "name", str(self.name))
        _check_geometry(self)
        object.__setattr__(self, "_hash", hash((self.name, tuple(obs.shape), obs.numpy().tobytes())))

    # ------------------------------------------------------------------ basics
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GridMap):
            return NotImplemented
        return (
            self.name == other.name
            and self.obstacles.shape == other.obstacles.shape
            and bool(torch.equal(self.obstacles, other.obstacles))
        )

    def __hash__(self) -> int:
        return self._hash

    def __repr__(self) -> str:
        return (
            f"GridMap(name={self.name!r}, height={self.height}, width={self.width}, "
            f"blocked={int(self.obstacles.sum())})"
        )

    @property
    def height(self) -> int:
        """Number of rows."""
        return int(self.obstacles.shape[0])

    @property
    def width(self) -> int:
        """Number of columns."""
        return int(self.obstacles.shape[1])

    @property
    def n_cells(self) -> int:
        """``height * width``."""
        return self.height * self.width

    @property
    def free(self) -> torch.Tensor:
        """Bool tensor ``[H, W]``, True where passable (a new tensor)."""
        return ~self.obstacles

    @property
    def n_free(self) -> int:
        """Number of passable cells."""
        return self.n_cells - int(self.obstacles.sum())

    @property
    def blocked_fraction(self) -> float:
        """Fraction of cells that are blocked."""
        return float(self.obstacles.sum()) / self.n_cells

    def in_bounds(self, x: int, y: int) -> bool:
        """True when ``(x, y)`` lies on the grid.

        Example:
            >>> GridMap.from_ascii("..").in_bounds(2, 0)
            False
        """
        return 0 <= x < self.width and 0 <= y < self.height

    def is_free(self, x: int, y: int) -> bool:
        """True when ``(x, y)`` is on the grid and passable (False off the grid).

        Example:
            >>> GridMap.from_ascii(".#").is_free(0, 0)
            True
        """
        return self.in_bounds(x, y) and not bool(self.obstacles[y, x])

    def cell_index(self, x: int, y: int) -> int:
        """Flat index ``y * width + x`` of cell ``(x, y)`` (ValueError off the grid).

        Example:
            >>> GridMap.from_ascii("...\\n...").cell_index(2, 1)
            5
        """
        if not self.in_bounds(x, y):
            raise ValueError(f"cell ({x}, {y}) is outside the {self.width}x{self.height} map {self.name!r}")
        return y * self.width + x

    def cell_xy(self, index: int) -> Cell:
        """Cell ``(x, y)`` of a flat index (ValueError when out of range).

        Example:
            >>> GridMap.from_ascii("...\\n...").cell_xy(5)
            (2, 1)
        """
        index = int(index)
        if not 0 <= index < self.n_cells:
            raise ValueError(f"cell index {index} is outside [0, {self.n_cells}) for map {self.name!r}")
        return (index % self.width, index // self.width)

    # ------------------------------------------------------------------ metres
    def _metres(self) -> float:
        if self.resolution is None:
            raise ValueError(f"map {self.name!r} has no resolution in metres (a ROS map .yaml has one)")
        return self.resolution

    def cell_to_world(self, x: int, y: int) -> tuple[float, float]:
        """The map-frame point ``(x, y)`` in metres of the centre of cell ``(x, y)``.

        ValueError off the grid, or for a map without a resolution.

        Example:
            >>> m = GridMap(torch.zeros(2, 3, dtype=torch.bool), resolution=0.5, origin=(-1.0, 2.0, 0.0))
            >>> m.cell_to_world(0, 1), m.cell_to_world(2, 0)
            ((-0.75, 2.25), (0.25, 2.75))
        """
        res = self._metres()
        self.cell_index(x, y)  # on the grid
        return _local_to_world(self, (x + 0.5) * res, (self.height - y - 0.5) * res)

    def world_to_cell(self, x: float, y: float) -> Cell:
        """The cell ``(x, y)`` that holds the map-frame point ``(x, y)`` in metres.

        A point on a cell border belongs to the cell right / above it.  ValueError
        (naming the point and the map's extent) off the map, or without a resolution.

        Example:
            >>> m = GridMap(torch.zeros(2, 3, dtype=torch.bool), resolution=0.5, origin=(-1.0, 2.0, 0.0))
            >>> m.world_to_cell(-0.75, 2.25), m.world_to_cell(0.4, 2.9)
            ((0, 1), (2, 0))
            >>> m.world_to_cell(0.6, 2.5)
            Traceback (most recent call last):
            ...
            ValueError: point (0.6, 2.5) m is off the map 'map' (x in [-1, 0.5), y in [2, 3) m)
        """
        res = self._metres()
        ox, oy, yaw = self.origin
        dx, dy = float(x) - ox, float(y) - oy
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = c * dx + s * dy, -s * dx + c * dy  # the point in the map's own axes
        col, up = math.floor(lx / res + 1e-9), math.floor(ly / res + 1e-9)
        if not (0 <= col < self.width and 0 <= up < self.height):
            where = (f"x in [{ox:g}, {ox + self.width * res:g}), y in [{oy:g}, {oy + self.height * res:g}) m"
                     if yaw == 0.0 else f"{self.width * res:g} x {self.height * res:g} m at origin {self.origin}")
            raise ValueError(f"point ({float(x):g}, {float(y):g}) m is off the map {self.name!r} ({where})")
        return (col, self.height - 1 - up)

    def cells_to_world(self, cells) -> list[tuple[float, float]]:
        """:meth:`cell_to_world` of each cell of a path ``[(x, y), ...]``.

        Example:
            >>> m = GridMap(torch.zeros(2, 2, dtype=torch.bool), resolution=1.0)
            >>> m.cells_to_world([(0, 1), (1, 0)])
            [(0.5, 0.5), (1.5, 1.5)]
        """
        return [self.cell_to_world(*_as_cell(c, "cell")) for c in cells]

    # ----------------------------------------------------------------- writing
    def to_ascii(self, start: Cell | None = None, goal: Cell | None = None) -> str:
        """The map in the plain ASCII format (``.`` free, ``#`` blocked), one row per line.

        Optional ``start``/``goal`` cells are drawn as ``S``/``G``.

        Example:
            >>> print(GridMap.from_ascii("..\\n#.").to_ascii(start=(0, 0), goal=(1, 1)), end="")
            S.
            #G
        """
        rows = [["#" if b else "." for b in row] for row in self.obstacles.tolist()]
        for cell, mark in ((start, "S"), (goal, "G")):
            if cell is not None:
                x, y = _as_cell(cell, mark)
                if not self.is_free(x, y):
                    raise EndpointError(
                        f"{'start' if mark == 'S' else 'goal'} ({x}, {y}) is not a free cell",
                        endpoint="start" if mark == "S" else "goal",
                        cell=(x, y),
                    )
                rows[y][x] = mark
        return "".join("".join(r) + "\n" for r in rows)

    def to_movingai(self) -> str:
        """The map as Moving AI ``.map`` text (``.`` free, ``@`` blocked).

        Example:
            >>> print(GridMap.from_ascii(".#").to_movingai(), end="")
            type octile
            height 1
            width 2
            map
            .@
        """
        rows = ("".join("@" if b else "." for b in row) for row in self.obstacles.tolist())
        return f"type octile\nheight {self.height}\nwidth {self.width}\nmap\n" + "".join(r + "\n" for r in rows)

    def save(self, path: PathLike) -> Path:
        """Write the map in the Moving AI ``.map`` format; returns the path.

        Example:
            >>> import tempfile, os
            >>> from iql_torch.world import load_map
            >>> p = GridMap.from_ascii(".#\\n..", name="t").save(os.path.join(tempfile.mkdtemp(), "t.map"))
            >>> load_map(p) == GridMap.from_ascii(".#\\n..", name="t")
            True
        """
        return write_atomic(Path(path), self.to_movingai().encode("ascii"))

    # ------------------------------------------------------------ construction
    @classmethod
    def from_ascii(cls, text: str, name: str = "ascii") -> "GridMap":
        """Parse the plain ASCII format (``S``/``G`` markers become free cells).

        Use :func:`load_ascii` to also get the marked start and goal.

        Example:
            >>> GridMap.from_ascii("S#\\n.G").blocked_fraction
            0.25
        """
        return cls(_parse_ascii(text.splitlines(), label=name)[0], name=name)

    @classmethod
    def random(
        cls,
        height: int,
        width: int,
        density: float,
        seed: int,
        *,
        start: Cell | None = None,
        goal: Cell | None = None,
        corner_cutting: bool = False,
        max_tries: int = 100,
    ) -> "GridMap":
        """A random map: each cell blocked independently with probability ``density``.

        ``start`` (default ``(0, 0)``) and ``goal`` (default ``(width-1, height-1)``)
        are kept free, and the map is re-drawn (from the same seeded
        ``torch.Generator``) until the goal is reachable from the start under
        8-connected moves without corner cutting (with it if ``corner_cutting``).
        Deterministic for a given seed.  Raises RuntimeError after ``max_tries``
        failed draws, EndpointError when an endpoint is off the grid.

        Example:
            >>> m = GridMap.random(10, 12, 0.3, seed=7)
            >>> m == GridMap.random(10, 12, 0.3, seed=7), m.is_free(0, 0), m.is_free(11, 9)
            (True, True, True)
        """
        height, width = int(height), int(width)
        if height < 1 or width < 1:
            raise ValueError(f"height and width must be positive, got {height}x{width}")
        if not 0.0 <= float(density) <= 1.0:
            raise ValueError(f"density must be in [0, 1], got {density}")
        if max_tries < 1:
            raise ValueError(f"max_tries must be >= 1, got {max_tries}")
        s = _as_cell((0, 0) if start is None else start, "start")
        g = _as_cell((width - 1, height - 1) if goal is None else goal, "goal")
        for what, (x, y) in (("start", s), ("goal", g)):
            if not (0 <= x < width and 0 <= y < height):
                raise EndpointError(
                    f"{what} ({x}, {y}) is outside the {width}x{height} map", endpoint=what, cell=(x, y)
                )
        gen = torch.Generator().manual_seed(int(seed))
        name = f"random-{height}-{width}-{density:g}-seed{seed}"
        for _ in range(max_tries):
            obstacles = torch.rand((height, width), generator=gen) < float(density)
            obstacles[s[1], s[0]] = False
            obstacles[g[1], g[0]] = False
            if _reachable(~obstacles, s, g, corner_cutting=corner_cutting):
                return cls(obstacles, name=name)
        raise RuntimeError(
            f"could not draw a {height}x{width} map with density {density} in which goal {g} is "
            f"reachable from start {s} after {max_tries} tries"
        )

    # -------------------------------------------------------------- endpoints
    def check_endpoints(self, start: Cell, goal: Cell, *, corner_cutting: bool = False) -> None:
        """Raise EndpointError unless ``start`` and ``goal`` are free and connected.

        Connectivity is under 8-connected moves without corner cutting (which
        connects exactly the same cells as 4-connected moves), or with corner
        cutting when ``corner_cutting`` is True.

        Example:
            >>> m = GridMap.from_ascii(".#.")
            >>> m.check_endpoints((0, 0), (0, 0))
            >>> m.check_endpoints((0, 0), (2, 0))
            Traceback (most recent call last):
            ...
            iql_torch.world.errors.EndpointError: goal (2, 0) is unreachable from start (0, 0) on map 'ascii'
        """
        s, g = _free_endpoints(self, start, goal)
        if not _reachable(self.free, s, g, corner_cutting=corner_cutting):
            raise _unreachable(self, s, g)


def _free_endpoints(m: GridMap, start: Cell, goal: Cell) -> tuple[Cell, Cell]:
    """``(start, goal)`` as cells, or an EndpointError naming the one off the map or on an obstacle."""
    cells = _as_cell(start, "start"), _as_cell(goal, "goal")
    for what, (x, y) in zip(("start", "goal"), cells):
        if not m.in_bounds(x, y):
            raise EndpointError(f"{what} ({x}, {y}) is outside the {m.width}x{m.height} map {m.name!r}",
                                endpoint=what, cell=(x, y))
        if bool(m.obstacles[y, x]):
            raise EndpointError(f"{what} ({x}, {y}) is on an obstacle", endpoint=what, cell=(x, y))
    return cells


def _unreachable(m: GridMap, start: Cell, goal: Cell) -> EndpointError:
    """The error for a goal that cannot be reached from the start."""
    return EndpointError(f"goal {goal} is unreachable from start {start} on map {m.name!r}", endpoint="goal", cell=goal)


def _check_geometry(m: GridMap) -> None:
    """Check and normalise ``resolution`` (None or a positive finite float) and ``origin`` (3 finite floats)."""
    res = m.resolution
    if res is not None:
        if isinstance(res, bool) or not isinstance(res, (int, float)) or not (math.isfinite(res) and res > 0):
            raise ValueError(f"resolution must be a positive number of metres per cell, got {res!r}")
        object.__setattr__(m, "resolution", float(res))
    try:
        origin = tuple(float(v) for v in m.origin)
    except (TypeError, ValueError):
        origin = ()
    if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
        raise ValueError(f"origin must be three finite numbers (x, y, yaw), got {m.origin!r}")
    object.__setattr__(m, "origin", origin)


def _local_to_world(m: GridMap, lx: float, ly: float) -> tuple[float, float]:
    """A point in the map's own axes (metres from its lower-left corner) in the map frame."""
    ox, oy, yaw = m.origin
    if yaw == 0.0:
        return (ox + lx, oy + ly)
    c, s = math.cos(yaw), math.sin(yaw)
    return (ox + c * lx - s * ly, oy + s * lx + c * ly)


def _reachable(free: torch.Tensor, start: Cell, goal: Cell, *, corner_cutting: bool) -> bool:
    """Is ``goal`` connected to ``start`` through free cells (``free`` [H, W] bool)?"""
    (sx, sy), (gx, gy) = start, goal
    if not (bool(free[sy, sx]) and bool(free[gy, gx])):
        return False
    labels = component_labels(free, corner_cutting=corner_cutting)
    return bool(labels[sy, sx] == labels[gy, gx])


def component_labels(free: torch.Tensor, *, corner_cutting: bool = False) -> torch.Tensor:
    """Connected components of the free cells: int64 [H, W], -1 on blocked cells.

    Two free cells share a label iff one reaches the other by 8-connected moves
    without corner cutting (a diagonal needs both orthogonal cells free, so this
    connects exactly what 4-connected moves connect), or with corner cutting (a
    diagonal needs only its target free).  A label is the index of a row run of free
    cells (the smallest in its component).  Union-find over the row runs, batched:
    every round hooks, for all edges between different roots at once, the larger
    root onto the smaller, then jumps pointers to the roots; an edge whose ends share a
    root is dropped for good.  Rounds grow about with the log of the component sizes
    (about a second for a 2000x2000 map), not with path lengths.

    Example:
        >>> free = GridMap.from_ascii(".#.\\n#..").free
        >>> component_labels(free).tolist()
        [[0, -1, 1], [-1, 1, 1]]
        >>> component_labels(free, corner_cutting=True).tolist()
        [[0, -1, 0], [-1, 0, 0]]
    """
    free = free.to(device="cpu", dtype=torch.bool)
    height, width = free.shape
    left_free = torch.zeros_like(free)
    left_free[:, 1:] = free[:, :-1]
    run_start = free & ~left_free
    n_runs = int(run_start.sum())
    run = (torch.cumsum(run_start.reshape(-1), 0) - 1).view(height, width)  # each free cell's row run
    up, down = free[:-1], free[1:]
    vertical = up & down  # (x, y)-(x, y+1); one edge per overlap of two runs is enough
    first = vertical.clone()
    first[:, 1:] &= ~vertical[:, :-1]
    ends = [(run[:-1][first], run[1:][first])]
    if corner_cutting:  # diagonals that no orthogonal pair of moves already connects
        a = up[:, :-1] & down[:, 1:] & ~up[:, 1:] & ~down[:, :-1]  # (x, y)-(x+1, y+1)
        b = up[:, 1:] & down[:, :-1] & ~up[:, :-1] & ~down[:, 1:]  # (x+1, y)-(x, y+1)
        ends += [(run[:-1, :-1][a], run[1:, 1:][a]), (run[:-1, 1:][b], run[1:, :-1][b])]
    u = torch.cat([e[0] for e in ends])
    v = torch.cat([e[1] for e in ends])
    parent = torch.arange(max(n_runs, 1))
    while u.numel():
        pu, pv = parent.index_select(0, u), parent.index_select(0, v)
        apart = pu != pv
        if not bool(apart.any()):
            break
        u, v, pu, pv = u[apart], v[apart], pu[apart], pv[apart]
        parent.scatter_reduce_(0, torch.maximum(pu, pv), torch.minimum(pu, pv), "amin")
        while True:  # pointer jumping until every run points at its root
            jumped = parent.index_select(0, parent)
            if torch.equal(jumped, parent):
                break
            parent = jumped
    return torch.where(free, parent.index_select(0, run.clamp(min=0).reshape(-1)).view(height, width), -1)

"""Grid maps and benchmark scenarios: loading, saving, random generation.

Coordinates: a cell is ``(x, y) = (column, row)`` with ``(0, 0)`` the upper-left
corner, in every public function.  Tensors are indexed ``[row, col]`` and the flat
cell index is ``row * width + col``.

Two text formats are read:

* the Moving AI ``.map`` format (``type octile`` / ``height H`` / ``width W`` /
  ``map`` then ``H`` rows of ``W`` characters; ``.``, ``G`` and ``S`` passable,
  ``@``, ``O``, ``T`` and ``W`` blocked), see movingai.com/benchmarks/formats.html;
* a plain ASCII format for hand-made maps: one row per line, ``.`` free, ``#`` or
  ``@`` blocked, and optional ``S`` (start) and ``G`` (goal) markers on free cells;
  blank lines and lines starting with ``;`` are ignored.

Scenario files (``.scen``) in both the ``version 1`` (tab-separated) and the older
(``version 1.0`` or no version line, whitespace-separated) styles are read by
:func:`load_scenarios`.

Example:
    >>> m, start, goal = load_ascii("S.#\\n..G")
    >>> (m.height, m.width, start, goal)
    (2, 3, (0, 0), (2, 1))
    >>> m.is_free(2, 0)
    False
"""

from __future__ import annotations

import importlib.resources
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence, Union

import torch

__all__ = [
    "MapFormatError",
    "EndpointError",
    "GridMap",
    "Scenario",
    "load_map",
    "load_ascii",
    "load_scenarios",
    "save_scenarios",
    "shipped_path",
    "shipped_names",
    "load_shipped",
    "scenario_file_beside",
]

PathLike = Union[str, Path]
Cell = tuple[int, int]

#: Moving AI characters: passable and blocked for a ground robot.
MOVINGAI_FREE = frozenset(".GS")
MOVINGAI_BLOCKED = frozenset("@OTW")
#: Plain ASCII characters.
ASCII_FREE = frozenset(".")
ASCII_BLOCKED = frozenset("#@")
ASCII_MARKERS = frozenset("SG")


class MapFormatError(ValueError):
    """A map or scenario file is malformed.

    The message reads ``"<path>:<line>: <problem>"``; the attributes ``path``,
    ``line`` (1-based, or ``None`` when the problem is not tied to a line) and
    ``problem`` hold the parts.

    Example:
        >>> err = MapFormatError("maps/foo.map", 3, "width 7 does not match row of length 6")
        >>> str(err)
        'maps/foo.map:3: width 7 does not match row of length 6'
        >>> err.line
        3
    """

    def __init__(self, path: PathLike, line: int | None, problem: str) -> None:
        self.path = str(path)
        self.line = line
        self.problem = problem
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {problem}")

    def __reduce__(self):  # keep pickling (e.g. multiprocessing) working
        return (type(self), (self.path, self.line, self.problem))


class EndpointError(ValueError):
    """A start or goal cell is off the grid, on an obstacle, or unreachable.

    Attributes: ``endpoint`` (``"start"`` or ``"goal"``, or ``None``) and ``cell``
    (the offending ``(x, y)``, or ``None``).

    Example:
        >>> m = GridMap.from_ascii(".#")
        >>> try:
        ...     m.check_endpoints((0, 0), (1, 0))
        ... except EndpointError as e:
        ...     print(e, e.endpoint, e.cell)
        goal (1, 0) is on an obstacle goal (1, 0)
    """

    def __init__(self, message: str, *, endpoint: str | None = None, cell: Cell | None = None) -> None:
        self.endpoint = endpoint
        self.cell = cell
        super().__init__(message)

    def __reduce__(self):
        return (_rebuild_endpoint_error, (str(self), self.endpoint, self.cell))


def _rebuild_endpoint_error(message: str, endpoint: str | None, cell: Cell | None) -> EndpointError:
    return EndpointError(message, endpoint=endpoint, cell=cell)


def _as_cell(value: object, what: str) -> Cell:
    """Convert ``value`` to an ``(x, y)`` tuple of Python ints (ValueError otherwise)."""
    if isinstance(value, torch.Tensor):
        value = value.tolist()
    try:
        x, y = value  # type: ignore[misc]
        xi, yi = int(x), int(y)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be an (x, y) pair of integers, got {value!r}") from None
    if xi != x or yi != y:
        raise ValueError(f"{what} must be an (x, y) pair of integers, got {value!r}")
    return (xi, yi)


@dataclass(frozen=True, eq=False)
class GridMap:
    """A static occupancy grid.

    ``obstacles`` is a CPU bool tensor ``[height, width]`` (True = blocked); it is
    copied on construction and must not be modified afterwards.  Two maps are
    equal when their names and obstacle grids are equal; maps are hashable.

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
            >>> p = GridMap.from_ascii(".#\\n..", name="t").save(os.path.join(tempfile.mkdtemp(), "t.map"))
            >>> load_map(p) == GridMap.from_ascii(".#\\n..", name="t")
            True
        """
        path = Path(path)
        path.write_text(self.to_movingai(), encoding="ascii")
        return path

    # ------------------------------------------------------------ construction
    @classmethod
    def from_ascii(cls, text: str, name: str = "ascii") -> "GridMap":
        """Parse the plain ASCII format (``S``/``G`` markers become free cells).

        Use :func:`load_ascii` to also get the marked start and goal.

        Example:
            >>> GridMap.from_ascii("S#\\n.G").blocked_fraction
            0.25
        """
        grid_map, _, _ = _parse_ascii(text.splitlines(), label=name, name=name)
        return grid_map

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
            iql_torch.world.maps.EndpointError: goal (2, 0) is unreachable from start (0, 0) on map 'ascii'
        """
        s = _as_cell(start, "start")
        g = _as_cell(goal, "goal")
        for what, (x, y) in (("start", s), ("goal", g)):
            if not self.in_bounds(x, y):
                raise EndpointError(
                    f"{what} ({x}, {y}) is outside the {self.width}x{self.height} map {self.name!r}",
                    endpoint=what,
                    cell=(x, y),
                )
            if bool(self.obstacles[y, x]):
                raise EndpointError(f"{what} ({x}, {y}) is on an obstacle", endpoint=what, cell=(x, y))
        if not _reachable(self.free, s, g, corner_cutting=corner_cutting):
            raise EndpointError(
                f"goal {g} is unreachable from start {s} on map {self.name!r}", endpoint="goal", cell=g
            )


def _reachable(free: torch.Tensor, start: Cell, goal: Cell, *, corner_cutting: bool) -> bool:
    """Is ``goal`` connected to ``start`` through free cells? (The planner decides.)"""
    from iql_torch.world.planner import distance_to_goal

    (sx, sy), (gx, gy) = start, goal
    if not (bool(free[sy, sx]) and bool(free[gy, gx])):
        return False
    d = distance_to_goal(~free, [goal], corner_cutting=corner_cutting)
    return bool(torch.isfinite(d[0, sy, sx]))


# --------------------------------------------------------------------- parsing
def _parse_ascii(lines: Sequence[str], *, label: str, name: str) -> tuple[GridMap, Cell | None, Cell | None]:
    """Parse plain ASCII map lines (see module docstring); errors name ``label``."""
    rows: list[list[bool]] = []
    start: Cell | None = None
    goal: Cell | None = None
    first_line = 0
    for lineno, raw in enumerate(lines, start=1):
        line = raw.rstrip()
        if not line or line.lstrip().startswith(";"):
            continue
        y = len(rows)
        row: list[bool] = []
        for x, ch in enumerate(line):
            if ch in ASCII_FREE:
                row.append(False)
            elif ch in ASCII_BLOCKED:
                row.append(True)
            elif ch in ASCII_MARKERS:
                row.append(False)
                if ch == "S":
                    if start is not None:
                        raise MapFormatError(label, lineno, f"second start marker 'S' at column {x} (first at {start})")
                    start = (x, y)
                else:
                    if goal is not None:
                        raise MapFormatError(label, lineno, f"second goal marker 'G' at column {x} (first at {goal})")
                    goal = (x, y)
            else:
                raise MapFormatError(
                    label, lineno, f"unknown character {ch!r} at column {x} (expected one of '.#@SG')"
                )
        if rows and len(row) != len(rows[0]):
            raise MapFormatError(
                label,
                lineno,
                f"width {len(rows[0])} (set by line {first_line}) does not match row of length {len(row)}",
            )
        if not rows:
            first_line = lineno
        rows.append(row)
    if not rows:
        raise MapFormatError(label, None, "no map rows found")
    return GridMap(torch.tensor(rows, dtype=torch.bool), name=name), start, goal


def _header_int(label: str, lineno: int, line: str, key: str) -> int:
    parts = line.split()
    if len(parts) != 2 or parts[0].lower() != key:
        raise MapFormatError(label, lineno, f"expected '{key} <integer>', got {line.strip()!r}")
    try:
        value = int(parts[1])
    except ValueError:
        raise MapFormatError(label, lineno, f"{key} {parts[1]!r} is not an integer") from None
    if value < 1:
        raise MapFormatError(label, lineno, f"{key} must be positive, got {value}")
    return value


def _parse_movingai(lines: Sequence[str], *, label: str, name: str) -> GridMap:
    """Parse Moving AI ``.map`` lines; errors name ``label`` and the 1-based line."""
    n = len(lines)
    i = 0
    while i < n and not lines[i].strip():
        i += 1
    if i >= n:
        raise MapFormatError(label, None, "empty file")
    parts = lines[i].split()
    if len(parts) != 2 or parts[0].lower() != "type":
        raise MapFormatError(label, i + 1, f"expected 'type octile', got {lines[i].strip()!r}")
    if parts[1].lower() != "octile":
        raise MapFormatError(label, i + 1, f"unsupported map type {parts[1]!r} (expected 'octile')")
    sizes: dict[str, int] = {}
    for _ in range(2):
        i += 1
        if i >= n:
            raise MapFormatError(label, n, "missing 'height' / 'width' header lines")
        key = lines[i].split()[0].lower() if lines[i].split() else ""
        if key not in ("height", "width") or key in sizes:
            missing = "height" if "height" not in sizes else "width"
            raise MapFormatError(label, i + 1, f"expected '{missing} <integer>', got {lines[i].strip()!r}")
        sizes[key] = _header_int(label, i + 1, lines[i], key)
    i += 1
    if i >= n or lines[i].strip().lower() != "map":
        got = repr(lines[i].strip()) if i < n else "end of file"
        raise MapFormatError(label, min(i + 1, n), f"expected 'map', got {got}")
    height, width = sizes["height"], sizes["width"]
    rows: list[list[bool]] = []
    last = i + 1
    for j in range(i + 1, n):
        line = lines[j].rstrip()
        lineno = j + 1
        if len(rows) == height:
            if line:
                raise MapFormatError(label, lineno, f"more than height {height} rows")
            continue
        last = lineno
        if len(line) != width:
            raise MapFormatError(label, lineno, f"width {width} does not match row of length {len(line)}")
        row: list[bool] = []
        for x, ch in enumerate(line):
            if ch in MOVINGAI_FREE:
                row.append(False)
            elif ch in MOVINGAI_BLOCKED:
                row.append(True)
            else:
                raise MapFormatError(
                    label, lineno, f"unknown character {ch!r} at column {x} (expected one of '.GS@OTW')"
                )
        rows.append(row)
    if len(rows) != height:
        raise MapFormatError(label, last, f"height {height} does not match the {len(rows)} rows found")
    return GridMap(torch.tensor(rows, dtype=torch.bool), name=name)


def _looks_like_ascii_row(line: str) -> bool:
    return bool(line) and all(ch in ".#@SG" for ch in line)


def load_map(path: PathLike) -> GridMap:
    """Load a map file; ``name`` is the file stem.

    Moving AI format unless the file is ASCII: ``.txt``/``.ascii`` files, and
    files whose first non-blank line is not a ``type ...`` header (for ``.map``
    files: whose first line is already a row of ``.#@SG``).  Raises
    MapFormatError (file and line) on malformed input.  ASCII ``S``/``G`` markers
    are dropped; use :func:`load_ascii` to keep them.

    Example:
        >>> m = load_map(shipped_path("empty-8-8"))
        >>> (m.name, m.height, m.width, m.n_free)
        ('empty-8-8', 8, 8, 64)
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.splitlines()
    first = next((ln.strip() for ln in lines if ln.strip()), "")
    suffix = path.suffix.lower()
    if suffix in (".txt", ".ascii"):
        is_ascii = True
    elif suffix == ".map":
        is_ascii = _looks_like_ascii_row(first)
    else:
        is_ascii = not first.lower().startswith("type")
    if is_ascii:
        return _parse_ascii(lines, label=str(path), name=path.stem)[0]
    return _parse_movingai(lines, label=str(path), name=path.stem)


def load_ascii(path_or_text: Union[PathLike, Sequence[str]]) -> tuple[GridMap, Cell | None, Cell | None]:
    """Load the plain ASCII format; returns ``(grid_map, start, goal)``.

    ``start``/``goal`` are the ``S``/``G`` markers (``None`` if absent).  The
    argument is read as a file when it is a ``Path`` or a one-line string naming
    an existing file; a list of strings is taken as the rows; any other string
    is the map text itself.

    Example:
        >>> m, s, g = load_ascii(["; a comment", "S..", ".#G"])
        >>> (m.name, s, g, m.blocked_fraction)
        ('ascii', (0, 0), (2, 1), 0.16666666666666666)
    """
    if isinstance(path_or_text, (list, tuple)):
        return _parse_ascii([str(s) for s in path_or_text], label="ascii", name="ascii")
    if isinstance(path_or_text, Path) or (
        isinstance(path_or_text, str) and "\n" not in path_or_text and _is_file(path_or_text)
    ):
        path = Path(path_or_text)
        text = path.read_text(encoding="utf-8", errors="replace")
        return _parse_ascii(text.splitlines(), label=str(path), name=path.stem)
    return _parse_ascii(str(path_or_text).splitlines(), label="ascii", name="ascii")


def _is_file(text: str) -> bool:
    try:
        return Path(text).is_file()
    except (OSError, ValueError):
        return False


# ------------------------------------------------------------------ scenarios
@dataclass(frozen=True)
class Scenario:
    """One benchmark problem from a ``.scen`` file.

    ``map_name`` is the map field as written in the file (e.g. ``"arena.map"`` or
    ``"maps/dao/arena.map"``); ``start``/``goal`` are ``(x, y)``; ``optimal_length``
    is the octile no-corner-cutting shortest path length.

    Example:
        >>> sc = load_scenarios(shipped_path("empty-8-8-even-1.scen"))[0]
        >>> (sc.map_name, sc.start, sc.goal, sc.optimal_length)
        ('empty-8-8.map', (0, 0), (1, 0), 1.0)
    """

    bucket: int
    map_name: str
    width: int
    height: int
    start: Cell
    goal: Cell
    optimal_length: float

    @property
    def map_stem(self) -> str:
        """The map file's stem (``"maps/dao/arena.map"`` -> ``"arena"``)."""
        return Path(self.map_name.replace("\\", "/")).stem

    def to_line(self) -> str:
        """The scenario as a tab-separated ``version 1`` row (no newline)."""
        return "\t".join(
            [
                str(self.bucket),
                self.map_name,
                str(self.width),
                str(self.height),
                str(self.start[0]),
                str(self.start[1]),
                str(self.goal[0]),
                str(self.goal[1]),
                f"{self.optimal_length:.8f}",
            ]
        )


_SCEN_FIELDS = ("bucket", "map", "width", "height", "start_x", "start_y", "goal_x", "goal_y", "optimal_length")
_VERSION_RE = re.compile(r"^version\s+(\S+)\s*$", re.IGNORECASE)


def load_scenarios(path: PathLike, grid_map: GridMap | None = None) -> list[Scenario]:
    """Read a Moving AI ``.scen`` file (``version 1`` tab-separated, or the older
    ``version 1.0`` / no-version whitespace-separated style).

    Raises MapFormatError (file and line) for a wrong field count, non-numeric
    fields, non-positive sizes, negative or non-finite lengths, or coordinates
    outside the stated width/height.  With ``grid_map``, the stated size must
    match it (MapFormatError) and starts/goals must be free (EndpointError whose
    message names the file and line).

    Example:
        >>> scen = load_scenarios(shipped_path("paper-25-25.scen"), load_map(shipped_path("paper-25-25")))
        >>> (len(scen), scen[0].start)
        (1, (2, 2))
    """
    path = Path(path)
    label = str(path)
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    tab_style = False
    out: list[Scenario] = []
    seen_data = False
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        if not seen_data:
            seen_data = True
            match = _VERSION_RE.match(line)
            if match:
                version = match.group(1)
                try:
                    tab_style = float(version) >= 1.0 and version != "1.0"
                except ValueError:
                    raise MapFormatError(label, lineno, f"unknown scenario version {version!r}") from None
                continue
            if line.lower().startswith("version"):
                raise MapFormatError(label, lineno, f"malformed version line {line!r}")
        fields = [f.strip() for f in raw.rstrip("\r\n").split("\t")] if tab_style and "\t" in raw else line.split()
        if len(fields) != len(_SCEN_FIELDS):
            raise MapFormatError(label, lineno, f"expected {len(_SCEN_FIELDS)} fields, found {len(fields)}")
        ints: dict[str, int] = {}
        for key, value in zip(_SCEN_FIELDS, fields):
            if key in ("map", "optimal_length"):
                continue
            try:
                ints[key] = int(value)
            except ValueError:
                raise MapFormatError(label, lineno, f"field {key} {value!r} is not an integer") from None
        try:
            optimal = float(fields[8])
        except ValueError:
            raise MapFormatError(label, lineno, f"field optimal_length {fields[8]!r} is not a number") from None
        if not math.isfinite(optimal) or optimal < 0:
            raise MapFormatError(label, lineno, f"optimal_length {fields[8]!r} must be finite and >= 0")
        width, height = ints["width"], ints["height"]
        if width < 1 or height < 1:
            raise MapFormatError(label, lineno, f"map size {width}x{height} must be positive")
        start = (ints["start_x"], ints["start_y"])
        goal = (ints["goal_x"], ints["goal_y"])
        for what, (x, y) in (("start", start), ("goal", goal)):
            if not (0 <= x < width and 0 <= y < height):
                raise MapFormatError(label, lineno, f"{what} ({x}, {y}) is outside the {width}x{height} map")
        if grid_map is not None:
            if (width, height) != (grid_map.width, grid_map.height):
                raise MapFormatError(
                    label,
                    lineno,
                    f"scenario map size {width}x{height} does not match map {grid_map.name!r} "
                    f"({grid_map.width}x{grid_map.height})",
                )
            for what, (x, y) in (("start", start), ("goal", goal)):
                if not grid_map.is_free(x, y):
                    raise EndpointError(
                        f"{label}:{lineno}: {what} ({x}, {y}) is on an obstacle of map {grid_map.name!r}",
                        endpoint=what,
                        cell=(x, y),
                    )
        out.append(Scenario(ints["bucket"], fields[1], width, height, start, goal, optimal))
    return out


def save_scenarios(path: PathLike, scenarios: Iterable[Scenario]) -> Path:
    """Write scenarios as a ``version 1`` (tab-separated) ``.scen`` file.

    Example:
        >>> import tempfile, os
        >>> sc = Scenario(0, "t.map", 2, 1, (0, 0), (1, 0), 1.0)
        >>> p = save_scenarios(os.path.join(tempfile.mkdtemp(), "t.scen"), [sc])
        >>> load_scenarios(p) == [sc]
        True
    """
    path = Path(path)
    path.write_text("version 1\n" + "".join(s.to_line() + "\n" for s in scenarios), encoding="ascii")
    return path


# --------------------------------------------------------------- shipped data
def _shipped_dirs() -> list[Path]:
    dirs: list[Path] = []
    source = Path(__file__).resolve().parents[1] / "envs"
    if source.is_dir():
        dirs.append(source)
    try:
        res = importlib.resources.files("iql_torch._envs")
    except (ModuleNotFoundError, TypeError):
        res = None
    if res is not None:
        try:
            installed = Path(str(res))
        except (TypeError, ValueError):
            installed = None
        if installed is not None and installed.is_dir() and installed.resolve() not in [d.resolve() for d in dirs]:
            dirs.append(installed)
    return dirs


def shipped_names() -> list[str]:
    """Names of the shipped maps (stems) and scenario files (full names), sorted.

    Example:
        >>> "paper-25-25" in shipped_names()
        True
    """
    names: set[str] = set()
    for d in _shipped_dirs():
        for p in d.iterdir():
            if p.suffix == ".map":
                names.add(p.stem)
            elif p.suffix == ".scen":
                names.add(p.name)
    return sorted(names)


def shipped_path(name: str) -> Path:
    """Path of a file shipped with the library (the ``envs/`` folder).

    ``name`` is a map stem (``"paper-25-25"`` -> its ``.map``) or a full file name
    (``"random-32-32-10-random-1.scen"``).  Looks in the source checkout's
    ``envs/`` first, then in the installed package ``iql_torch._envs``.  Raises
    FileNotFoundError listing the available names.

    Example:
        >>> shipped_path("maze-32-32-2").name
        'maze-32-32-2.map'
    """
    candidates = [name] if Path(name).suffix in (".map", ".scen", ".md", ".txt") else [name + ".map", name]
    for d in _shipped_dirs():
        for c in candidates:
            p = d / c
            if p.is_file():
                return p
    raise FileNotFoundError(f"no shipped map or scenario named {name!r}; available: {', '.join(shipped_names())}")


def scenario_file_beside(map_path) -> Path | None:
    """The scenario file that goes with a map file, or None.

    Looks next to the map for ``<stem>.scen``, ``<stem>.map.scen``, ``<stem>-random-1.scen``
    and ``<stem>-even-1.scen``, in that order (Moving AI's and this library's names).

    Example:
        >>> scenario_file_beside(shipped_path("empty-8-8.map")).name
        'empty-8-8-even-1.scen'
    """
    path = Path(map_path)
    stem = path.stem if path.suffix == ".map" else path.name
    for name in (f"{stem}.scen", f"{stem}.map.scen", f"{stem}-random-1.scen", f"{stem}-even-1.scen"):
        candidate = path.with_name(name)
        if candidate.is_file():
            return candidate
    return None


def load_shipped(name: str) -> tuple[GridMap, list[Scenario]]:
    """Load a shipped map and its scenarios.

    The scenarios come from the file :func:`scenario_file_beside` finds next to the map
    (an empty list if none), checked against the map.

    Example:
        >>> m, scen = load_shipped("random-32-32-10")
        >>> (m.name, len(scen) > 0, scen[0].map_stem)
        ('random-32-32-10', True, 'random-32-32-10')
    """
    stem = name[: -len(".map")] if name.endswith(".map") else name
    map_path = shipped_path(stem + ".map")
    grid_map = load_map(map_path)
    scen_path = scenario_file_beside(map_path)
    return grid_map, ([] if scen_path is None else load_scenarios(scen_path, grid_map))

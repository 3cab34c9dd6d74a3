"""Exact batched shortest paths on grid maps (torch only).

Moves are 8-connected with cost 1 (straight) and sqrt(2) (diagonal).  Without
corner cutting (the Moving AI rule, the default) a diagonal move is allowed only
when both orthogonal cells it passes are free; with ``corner_cutting=True`` it
is allowed whenever the target cell is free; ``diagonal=False`` gives
4-connected moves.  Cells are ``(x, y) = (column, row)``.

The distances are exact: the engine (:mod:`iql_torch.world.solver`) sweeps the Bellman
equations batched over goals, in memory-bounded chunks, and certifies each result.

Example:
    >>> from iql_torch.world import GridMap
    >>> m = GridMap.from_ascii("...\\n.#.\\n...")
    >>> shortest_path_lengths(m, [(0, 0)], [(2, 2)]).tolist()
    [4.0]
    >>> shortest_path(m, (0, 0), (2, 2))
    [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2)]
"""

from __future__ import annotations

import math
import numbers
from typing import Sequence, Union

import torch

from .gridmap import GridMap, _free_endpoints, _unreachable
from .solver import _INF, SQRT2, _Graph, _solve
from .validate import _as_cell

__all__ = [
    "SQRT2",
    "distance_to_goal",
    "shortest_path_lengths",
    "row_path_lengths",
    "shortest_path",
    "path_length",
    "octile_distance",
    "neighbor_moves",
]

MapLike = Union[GridMap, torch.Tensor]
Cell = tuple[int, int]


# ------------------------------------------------------------------- helpers
def _obstacles_of(grid_map_or_obstacles: MapLike) -> torch.Tensor:
    if isinstance(grid_map_or_obstacles, GridMap):
        return grid_map_or_obstacles.obstacles
    obs = torch.as_tensor(grid_map_or_obstacles)
    if obs.ndim != 2 or obs.shape[0] == 0 or obs.shape[1] == 0:
        raise ValueError(f"obstacles must be a non-empty [H, W] grid, got shape {tuple(obs.shape)}")
    if obs.dtype != torch.bool:
        raise ValueError(f"obstacles must be a bool tensor (True = blocked), got dtype {obs.dtype}")
    return obs


def _as_cells(cells: object, what: str, height: int, width: int) -> torch.Tensor:
    """Validate ``(x, y)`` cells; returns a LongTensor ``[N, 2]`` on the CPU."""
    if isinstance(cells, torch.Tensor):
        t = cells.detach().cpu()
        if t.is_floating_point() or t.is_complex() or t.dtype == torch.bool:
            raise ValueError(f"{what} must hold integer (x, y) cells, got dtype {t.dtype}")
        t = t.long()
    else:
        seq = list(cells)  # type: ignore[call-overload]
        if len(seq) == 2 and all(
            isinstance(v, numbers.Integral) or (isinstance(v, torch.Tensor) and v.ndim == 0) for v in seq
        ):
            seq = [seq]  # a single (x, y)
        rows = []
        for i, c in enumerate(seq):
            try:
                x, y = c
                xi, yi = int(x), int(y)
                if xi != x or yi != y:
                    raise ValueError
            except (TypeError, ValueError):
                raise ValueError(f"{what}[{i}] must be an (x, y) pair of integers, got {c!r}") from None
            rows.append((xi, yi))
        t = torch.tensor(rows, dtype=torch.long).reshape(-1, 2)
    if t.ndim == 1 and t.shape[0] == 2:
        t = t.unsqueeze(0)
    if t.ndim != 2 or t.shape[1] != 2:
        raise ValueError(f"{what} must have shape [N, 2] of (x, y) cells, got {tuple(t.shape)}")
    bad = (t[:, 0] < 0) | (t[:, 0] >= width) | (t[:, 1] < 0) | (t[:, 1] >= height)
    if bool(bad.any()):
        i = int(bad.nonzero()[0, 0])
        raise ValueError(
            f"{what}[{i}] = ({int(t[i, 0])}, {int(t[i, 1])}) is outside the {width}x{height} map"
        )
    return t


def neighbor_moves(diagonal: bool = True) -> list[tuple[int, int, float]]:
    """The moves ``(dx, dy, cost)`` in the planner's tie-break order (straight first).

    Example:
        >>> neighbor_moves(diagonal=False)
        [(1, 0, 1.0), (0, 1, 1.0), (-1, 0, 1.0), (0, -1, 1.0)]
    """
    moves = [(1, 0, 1.0), (0, 1, 1.0), (-1, 0, 1.0), (0, -1, 1.0)]
    if diagonal:
        moves += [(1, 1, SQRT2), (-1, 1, SQRT2), (-1, -1, SQRT2), (1, -1, SQRT2)]
    return moves


def octile_distance(a: Cell, b: Cell, *, diagonal: bool = True) -> float:
    """Obstacle-free distance between two cells (octile; Manhattan if not ``diagonal``).

    A lower bound on the shortest path length.

    Example:
        >>> octile_distance((0, 0), (3, 1))
        3.414213562373095
    """
    dx, dy = abs(int(a[0]) - int(b[0])), abs(int(a[1]) - int(b[1]))
    if not diagonal:
        return float(dx + dy)
    return (max(dx, dy) - min(dx, dy)) + SQRT2 * min(dx, dy)


def _move_allowed(free: list[list[bool]], x: int, y: int, dx: int, dy: int, corner_cutting: bool) -> bool:
    height, width = len(free), len(free[0])
    nx, ny = x + dx, y + dy
    if not (0 <= nx < width and 0 <= ny < height and free[ny][nx]):
        return False
    if dx and dy and not corner_cutting:
        return free[y][nx] and free[ny][x]
    return True


# ------------------------------------------------------------------ public API
def distance_to_goal(
    grid_map_or_obstacles: MapLike,
    goals: object,
    *,
    diagonal: bool = True,
    corner_cutting: bool = False,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """Exact shortest-path cost from every cell to each goal: a tensor ``[N, H, W]``.

    ``goals``: ``(x, y)`` cells (a list of pairs, a LongTensor ``[N, 2]``, or one
    pair).  Cost 1 straight, sqrt(2) diagonal; ``inf`` on obstacles, unreachable
    cells, and everywhere for a goal on an obstacle.  Computed in float64 on the
    obstacles' device, returned as ``dtype``.

    Example:
        >>> from iql_torch.world import GridMap
        >>> d = distance_to_goal(GridMap.from_ascii("..\\n#."), [(0, 0)])
        >>> d[0].tolist()
        [[0.0, 1.0], [inf, 2.0]]
        >>> distance_to_goal(GridMap.from_ascii("..\\n#."), [(0, 0)], corner_cutting=True)[0, 1, 1].item()
        1.4142135623730951
    """
    obstacles = _obstacles_of(grid_map_or_obstacles)
    height, width = obstacles.shape
    cells = _as_cells(goals, "goals", height, width)
    n = int(cells.shape[0])
    free_goal = ~obstacles.cpu()[cells[:, 1], cells[:, 0]]
    if n and bool(free_goal.any()):
        wanted = cells[free_goal]
        targets, inverse = torch.unique(wanted, dim=0, return_inverse=True)
        distinct = targets.shape[0] == wanted.shape[0]
        if distinct:  # keep the caller's order
            targets, inverse = wanted, torch.arange(wanted.shape[0])
        graph = _Graph.build(obstacles, diagonal, corner_cutting)
        fields = _solve(graph, targets)
        if graph.transposed:
            fields = fields.transpose(1, 2)
        if distinct and bool(free_goal.all()):
            return fields.to(dtype).contiguous()  # no extra copy
        out = torch.full((n, height, width), _INF, dtype=torch.float64, device=obstacles.device)
        out[free_goal.to(out.device)] = fields[inverse.to(fields.device)]
        return out.to(dtype)
    return torch.full((n, height, width), _INF, dtype=dtype, device=obstacles.device)


def shortest_path_lengths(
    grid_map: MapLike,
    starts: object,
    goals: object,
    *,
    diagonal: bool = True,
    corner_cutting: bool = False,
) -> torch.Tensor:
    """Exact shortest path length of each (start, goal) pair: float64 ``[N]``.

    ``starts``/``goals``: ``(x, y)`` cells (lists of pairs or LongTensors
    ``[N, 2]``) of equal count.  ``inf`` where the goal is unreachable (or an
    endpoint is on an obstacle); ValueError for bad shapes or off-grid cells.

    Example:
        >>> from iql_torch.world import GridMap
        >>> m = GridMap.from_ascii("....\\n.##.\\n....")
        >>> shortest_path_lengths(m, [(0, 0), (0, 0)], [(3, 2), (0, 0)]).tolist()
        [5.0, 0.0]
        >>> shortest_path_lengths(m, [(0, 0)], [(3, 2)], corner_cutting=True).tolist()
        [4.414213562373095]
    """
    obstacles = _obstacles_of(grid_map)
    height, width = obstacles.shape
    s = _as_cells(starts, "starts", height, width)
    g = _as_cells(goals, "goals", height, width)
    if s.shape[0] != g.shape[0]:
        raise ValueError(f"starts and goals differ in length: {s.shape[0]} != {g.shape[0]}")
    n = int(s.shape[0])
    result = torch.full((n,), _INF, dtype=torch.float64)
    obs_cpu = obstacles.cpu()
    ok = ~obs_cpu[s[:, 1], s[:, 0]] & ~obs_cpu[g[:, 1], g[:, 0]]
    same = ok & (s == g).all(dim=1)
    result[same] = 0.0
    todo = ok & ~same
    if not bool(todo.any()):
        return result
    s, g = s[todo], g[todo]
    # moves are symmetric: batch over whichever side has fewer distinct cells
    if torch.unique(s, dim=0).shape[0] < torch.unique(g, dim=0).shape[0]:
        s, g = g, s
    targets, pair_target = torch.unique(g, dim=0, return_inverse=True)
    graph = _Graph.build(obstacles, diagonal, corner_cutting)
    result[todo] = _solve(graph, targets, s, pair_target)
    return result


def row_path_lengths(obstacles: torch.Tensor, starts, goals, *, diagonal: bool = True,
                     corner_cutting: bool = False) -> torch.Tensor:
    """Each row's shortest path length on its own map: float64 ``[N]``, as one :func:`shortest_path_lengths` per row.

    ``obstacles`` bool ``[N, H, W]`` (row i's map), ``starts`` / ``goals`` ``(x, y)`` ``[N, 2]``.
    Rows on equal maps are solved together, in groups where no start and no goal repeats: each
    goal is then a search of its own with its one start, as in a call for that row alone (the
    same numbers, bit for bit), and a pool of scenario rows on one map costs a few batched
    searches instead of one per row.

    Example:
        >>> obs = torch.zeros(3, 2, 3, dtype=torch.bool); obs[2, 0, 1] = True     # row 2: (1, 0) blocked
        >>> row_path_lengths(obs, [(0, 0), (0, 0), (0, 0)], [(2, 0), (2, 1), (2, 0)]).tolist()
        [2.0, 2.414213562373095, 4.0]
    """
    obstacles = torch.as_tensor(obstacles)
    if obstacles.ndim != 3 or obstacles.dtype != torch.bool:
        raise ValueError(f"obstacles must be bool [N, H, W], got {obstacles.dtype} {tuple(obstacles.shape)}")
    n, height, width = obstacles.shape
    s = _as_cells(starts, "starts", height, width)
    g = _as_cells(goals, "goals", height, width)
    if s.shape[0] != n or g.shape[0] != n:
        raise ValueError(f"{n} maps need {n} starts and goals, got {s.shape[0]} and {g.shape[0]}")
    obs = obstacles.cpu()
    maps: dict[bytes, list[list[int]]] = {}  # a map's bytes -> its groups of rows
    used: dict[bytes, list[tuple[set, set]]] = {}
    for i in range(n):
        key = obs[i].numpy().tobytes()
        groups, seen = maps.setdefault(key, []), used.setdefault(key, [])
        a, b = tuple(s[i].tolist()), tuple(g[i].tolist())
        j = next((j for j, (ss, gg) in enumerate(seen) if a not in ss and b not in gg), len(groups))
        if j == len(groups):
            groups.append([])
            seen.append((set(), set()))
        groups[j].append(i)
        seen[j][0].add(a)
        seen[j][1].add(b)
    out = torch.empty(n, dtype=torch.float64)
    for groups in maps.values():
        for rows in groups:
            idx = torch.tensor(rows)
            out[idx] = shortest_path_lengths(obs[rows[0]], s[idx], g[idx], diagonal=diagonal,
                                             corner_cutting=corner_cutting)
    return out


def shortest_path(
    grid_map: GridMap,
    start: Cell,
    goal: Cell,
    *,
    diagonal: bool = True,
    corner_cutting: bool = False,
) -> list[Cell]:
    """One optimal path from ``start`` to ``goal`` (inclusive) as ``(x, y)`` cells.

    Follows the exact distance field greedily; among equally good moves the first
    in :func:`neighbor_moves` order wins (straight before diagonal), so the result
    is deterministic.  Raises EndpointError when an endpoint is off the grid, on
    an obstacle, or the goal is unreachable.

    Example:
        >>> from iql_torch.world import GridMap
        >>> m = GridMap.from_ascii("...\\n##.\\n...")
        >>> p = shortest_path(m, (0, 0), (0, 2))  # no corner cutting around the wall's end
        >>> p, path_length(p)
        ([(0, 0), (1, 0), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2)], 6.0)
        >>> shortest_path(m, (0, 0), (0, 2), corner_cutting=True)
        [(0, 0), (1, 0), (2, 1), (1, 2), (0, 2)]
    """
    if not isinstance(grid_map, GridMap):
        grid_map = GridMap(_obstacles_of(grid_map))
    (sx, sy), (gx, gy) = _free_endpoints(grid_map, start, goal)
    dist = distance_to_goal(grid_map, [(gx, gy)], diagonal=diagonal, corner_cutting=corner_cutting)[0]
    if not math.isfinite(float(dist[sy, sx])):
        raise _unreachable(grid_map, (sx, sy), (gx, gy))
    d = dist.tolist()
    free = grid_map.free.tolist()
    moves = neighbor_moves(diagonal)
    path = [(sx, sy)]
    x, y = sx, sy
    while (x, y) != (gx, gy):
        best: tuple[int, int] | None = None
        best_val = _INF
        for dx, dy, cost in moves:
            if _move_allowed(free, x, y, dx, dy, corner_cutting):
                val = cost + d[y + dy][x + dx]
                if val < best_val - 1e-9 * (1.0 + abs(val)):
                    best, best_val = (x + dx, y + dy), val
        assert best is not None and d[best[1]][best[0]] < d[y][x], "distance field is not consistent"
        x, y = best
        path.append(best)
    return path


def path_length(
    path: Sequence[Cell],
    *,
    grid_map: GridMap | None = None,
    diagonal: bool = True,
    corner_cutting: bool = False,
) -> float:
    """Octile length of a cell sequence, validating each step.

    Consecutive cells must be 8-neighbours (4-neighbours if not ``diagonal``);
    with ``grid_map`` the cells must also be free and diagonal steps must obey
    the corner rule.  ValueError otherwise (naming the step).

    Example:
        >>> path_length([(0, 0), (1, 1), (2, 1)])
        2.414213562373095
        >>> path_length([(0, 0), (2, 0)])
        Traceback (most recent call last):
        ...
        ValueError: path step 0 -> 1 from (0, 0) to (2, 0) is not a move to a neighbouring cell
    """
    cells = [_as_cell(c, f"path[{i}]") for i, c in enumerate(path)]
    if not cells:
        raise ValueError("path is empty")
    free = grid_map.free.tolist() if grid_map is not None else None
    if free is not None:
        for i, (x, y) in enumerate(cells):
            if not grid_map.is_free(x, y):  # type: ignore[union-attr]
                raise ValueError(f"path[{i}] = ({x}, {y}) is not a free cell of map {grid_map.name!r}")  # type: ignore[union-attr]
    straight = diag = 0
    for i in range(len(cells) - 1):
        (x0, y0), (x1, y1) = cells[i], cells[i + 1]
        dx, dy = x1 - x0, y1 - y0
        if max(abs(dx), abs(dy)) != 1 or (dx and dy and not diagonal):
            raise ValueError(
                f"path step {i} -> {i + 1} from ({x0}, {y0}) to ({x1}, {y1}) is not a move to a neighbouring cell"
            )
        if free is not None and not _move_allowed(free, x0, y0, dx, dy, corner_cutting):
            raise ValueError(f"path step {i} -> {i + 1} from ({x0}, {y0}) to ({x1}, {y1}) cuts a corner")
        if dx and dy:
            diag += 1
        else:
            straight += 1
    return straight + diag * SQRT2

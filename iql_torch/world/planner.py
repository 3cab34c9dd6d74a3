"""Exact batched shortest paths on grid maps (torch only).

Moves are 8-connected with cost 1 (straight) and sqrt(2) (diagonal).  Without
corner cutting (the Moving AI rule, the default) a diagonal move is allowed only
when both orthogonal cells it passes are free; with ``corner_cutting=True`` it
is allowed whenever the target cell is free; ``diagonal=False`` gives
4-connected moves.  Cells are ``(x, y) = (column, row)``.

Algorithm: Gauss-Seidel row sweeps of the Bellman equations, batched over goals
(the goal is the batch dimension of every tensor op).  A sweep visits the rows
top-down (or bottom-up); each row is first relaxed from the previous row (three
moves), then along its free segments in both directions with a log-step
min-plus doubling scan (shifts 1, 2, 4, ...; exact, no offsets).  Sweep
directions alternate.  A goal's field is certified final as soon as one sweep
changes nothing (every edge then satisfies the Bellman inequality, so the
values - each the cost of a real path - are the exact distances).  For
start/goal pairs a pair is final once its value equals the octile lower bound,
or once a sweep changes no cell of the region ``h(s, c) + h(c, g) <= U`` (``h``
the octile or Manhattan lower bound, ``U`` an upper bound), which contains every
optimal path.  Finished goals are dropped from the batch; goals are processed in
memory-bounded chunks.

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
from dataclasses import dataclass
from typing import Sequence, Union

import torch

from .errors import EndpointError
from .gridmap import GridMap
from .validate import _as_cell

__all__ = [
    "SQRT2",
    "distance_to_goal",
    "shortest_path_lengths",
    "shortest_path",
    "path_length",
    "octile_distance",
    "neighbor_moves",
]

SQRT2 = math.sqrt(2.0)
_INF = math.inf
#: Float64 elements of the working batch (128 MiB); peak memory is about 3x this.
_CHUNK_ELEMENTS = 1 << 24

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


def _lower_bound(dx: torch.Tensor, dy: torch.Tensor, diagonal: bool) -> torch.Tensor:
    dx, dy = dx.abs().double(), dy.abs().double()
    if not diagonal:
        return dx + dy
    lo = torch.minimum(dx, dy)
    return (torch.maximum(dx, dy) - lo) + SQRT2 * lo


def _move_allowed(free: list[list[bool]], x: int, y: int, dx: int, dy: int, corner_cutting: bool) -> bool:
    height, width = len(free), len(free[0])
    nx, ny = x + dx, y + dy
    if not (0 <= nx < width and 0 <= ny < height and free[ny][nx]):
        return False
    if dx and dy and not corner_cutting:
        return free[y][nx] and free[ny][x]
    return True


# -------------------------------------------------------------------- engine
@dataclass
class _Graph:
    """Move costs of a (possibly transposed) grid, laid out for row sweeps."""

    free: torch.Tensor  # bool [H, W] in working orientation
    transposed: bool
    diagonal: bool
    cost_v: torch.Tensor  # [H-1, W]: (r, x)-(r+1, x)
    cost_a: torch.Tensor  # [H-1, W-1]: (r, x)-(r+1, x+1)
    cost_b: torch.Tensor  # [H-1, W-1]: (r, x+1)-(r+1, x)
    steps: list[tuple[int, torch.Tensor, torch.Tensor]]  # (s, [H, W-s] into x from x-s, [H, W-s] into x from x+s)
    row_steps: list[int]  # how many doubling steps each row needs

    @staticmethod
    def build(obstacles: torch.Tensor, diagonal: bool, corner_cutting: bool) -> "_Graph":
        free = ~obstacles.to(torch.bool)
        transposed = free.shape[0] > free.shape[1]
        if transposed:  # sweep along the longer axis: fewer Python-level rows
            free = free.t().contiguous()
        height, width = free.shape
        dev = free.device

        def cost(mask: torch.Tensor, value: float) -> torch.Tensor:
            return torch.full(mask.shape, _INF, dtype=torch.float64, device=dev).masked_fill_(mask, value)

        up, down = free[:-1], free[1:]
        cost_v = cost(up & down, 1.0)
        if corner_cutting:
            a = up[:, :-1] & down[:, 1:]
            b = up[:, 1:] & down[:, :-1]
        else:
            a = up[:, :-1] & down[:, 1:] & up[:, 1:] & down[:, :-1]
            b = a
        cost_a, cost_b = cost(a, SQRT2), cost(b, SQRT2)

        idx = torch.arange(width, device=dev).expand(height, width)
        blocked = ~free
        last_blocked = torch.cummax(torch.where(blocked, idx, -1), dim=1).values
        run_left = idx - last_blocked  # free cells ending at x, inclusive (0 if blocked)
        next_blocked = torch.flip(
            torch.cummin(torch.flip(torch.where(blocked, idx, width), dims=[1]), dim=1).values, dims=[1]
        )
        run_right = next_blocked - idx
        max_run = run_left.max(dim=1).values.tolist()
        steps = []
        s = 1
        while s < max(max_run):
            steps.append((s, cost(run_left[:, s:] > s, float(s)), cost(run_right[:, : width - s] > s, float(s))))
            s *= 2
        row_steps = [sum(1 for st, _, _ in steps if st < m) for m in max_run]
        return _Graph(free, transposed, diagonal, cost_v, cost_a, cost_b, steps, row_steps)

    @property
    def height(self) -> int:
        return int(self.free.shape[0])

    @property
    def width(self) -> int:
        return int(self.free.shape[1])

    def orient(self, cells: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(row, col) in working orientation of (x, y) cells [N, 2]."""
        x, y = cells[:, 0], cells[:, 1]
        return (x, y) if self.transposed else (y, x)

    def sweep(self, dist: torch.Tensor, down: bool, watch: torch.Tensor | None = None) -> torch.Tensor:
        """One Gauss-Seidel sweep over the rows of ``dist`` [H, n, W], in place.

        Returns a bool [n]: whether the sweep lowered any value of each column
        (only cells where ``watch`` [H, n, W] is True count, if given).
        """
        height, width = self.height, self.width
        rows = range(height) if down else range(height - 1, -1, -1)
        steps, row_steps = self.steps, self.row_steps
        diagonal = self.diagonal and width > 1
        changed = torch.zeros(dist.shape[1:], dtype=torch.bool, device=dist.device)
        first = True
        for r in rows:
            cur = dist[r]
            old = cur.clone()
            if not first:
                if down:
                    k, prev = r - 1, dist[r - 1]
                else:
                    k, prev = r, dist[r + 1]
                cand = prev + self.cost_v[k]
                if diagonal:
                    if down:  # from (k, x-1) via a, from (k, x+1) via b
                        torch.minimum(cand[:, 1:], prev[:, :-1] + self.cost_a[k], out=cand[:, 1:])
                        torch.minimum(cand[:, :-1], prev[:, 1:] + self.cost_b[k], out=cand[:, :-1])
                    else:  # from (r+1, x+1) via a, from (r+1, x-1) via b
                        torch.minimum(cand[:, :-1], prev[:, 1:] + self.cost_a[k], out=cand[:, :-1])
                        torch.minimum(cand[:, 1:], prev[:, :-1] + self.cost_b[k], out=cand[:, 1:])
                torch.minimum(cur, cand, out=cur)
            first = False
            n_steps = row_steps[r]
            for s, into_right, _ in steps[:n_steps]:
                torch.minimum(cur[:, s:], cur[:, :-s] + into_right[r], out=cur[:, s:])
            for s, _, into_left in steps[:n_steps]:
                torch.minimum(cur[:, :-s], cur[:, s:] + into_left[r], out=cur[:, :-s])
            lowered = cur < old
            if watch is not None:
                lowered &= watch[r]
            changed |= lowered
        return changed.any(dim=1)


def _solve(
    graph: _Graph,
    targets: torch.Tensor,
    sources: torch.Tensor | None = None,
    pair_target: torch.Tensor | None = None,
    chunk_elements: int | None = None,
) -> torch.Tensor:
    """Distances to each target cell (``targets`` [T, 2] as (x, y), all free, unique).

    Without ``sources``: full fields [T, H, W] in working orientation (the caller
    un-transposes).  With ``sources`` [P, 2] and ``pair_target`` [P] (index into
    ``targets``): the distances [P] from each source to its target.

    Targets stream through one batch of at most ``chunk_elements / (H*W)``
    columns; finished columns are dropped and the batch is refilled from the
    queue of targets that prefer the next sweep direction.
    """
    height, width = graph.height, graph.width
    plane = height * width
    dev = graph.free.device
    n_targets = int(targets.shape[0])
    t_row, t_col = graph.orient(targets)
    max_cols = max(1, (chunk_elements or _CHUNK_ELEMENTS) // plane)
    pairs_mode = sources is not None
    if pairs_mode:
        assert pair_target is not None
        s_row, s_col = graph.orient(sources)
        result = torch.full((int(sources.shape[0]),), _INF, dtype=torch.float64)
        lower = _lower_bound(s_row - t_row[pair_target], s_col - t_col[pair_target], graph.diagonal)
        order = torch.argsort(pair_target, stable=True)
        counts = torch.bincount(pair_target, minlength=n_targets)
        offsets = [0] + torch.cumsum(counts, 0).tolist()
        pairs_of = [order[offsets[t]:offsets[t + 1]] for t in range(n_targets)]
        below = torch.zeros(n_targets, dtype=torch.float64).index_add_(
            0, pair_target, (s_row >= t_row[pair_target]).double()
        )
        prefers_down = (2 * below >= counts.double()).tolist()
    else:
        fields = torch.empty((n_targets, height, width), dtype=torch.float64, device=dev)
        prefers_down = (2 * t_row < height).tolist()
    queues = {True: [], False: []}
    for t in sorted(range(n_targets), key=lambda i: int(t_row[i]), reverse=True):
        queues[prefers_down[t]].append(t)  # pop() takes the top-most target first

    dist = torch.empty((height, 0, width), dtype=torch.float64, device=dev)
    col_target = torch.empty(0, dtype=torch.long)
    col_sweeps = torch.empty(0, dtype=torch.long)
    if pairs_mode:
        region = torch.empty((height, 0, width), dtype=torch.bool, device=dev)
        pair_ids = torch.empty(0, dtype=torch.long)
        pair_col = torch.empty(0, dtype=torch.long, device=dev)
    down = bool(queues[True]) or not queues[False]
    while True:
        n_cols = int(col_target.numel())
        if not queues[down] and n_cols == 0:
            if not queues[not down]:
                break
            down = not down
        room = max_cols - n_cols
        if queues[down] and (n_cols == 0 or 4 * room >= max_cols):
            new = [queues[down].pop() for _ in range(min(room, len(queues[down])))]
            new_t = torch.tensor(new, dtype=torch.long)
            k = len(new)
            fresh = torch.full((height, k, width), _INF, dtype=torch.float64, device=dev)
            fresh[t_row[new_t].to(dev), torch.arange(k, device=dev), t_col[new_t].to(dev)] = 0.0
            dist = torch.cat([dist, fresh], dim=1) if n_cols else fresh
            col_target = torch.cat([col_target, new_t])
            col_sweeps = torch.cat([col_sweeps, torch.zeros(k, dtype=torch.long)])
            if pairs_mode:
                region = torch.cat([region, torch.zeros((height, k, width), dtype=torch.bool, device=dev)], dim=1)
                new_pairs = [pairs_of[t] for t in new]
                pair_ids = torch.cat([pair_ids, *new_pairs])
                pair_col = torch.cat(
                    [pair_col, torch.repeat_interleave(torch.arange(n_cols, n_cols + k), counts[new_t]).to(dev)]
                )
            n_cols += k

        changed = graph.sweep(dist, down, region if pairs_mode else None).cpu()
        down = not down
        col_sweeps += 1
        if pairs_mode:
            p_row, p_col = s_row[pair_ids].to(dev), s_col[pair_ids].to(dev)
            values = dist[p_row, pair_col, p_col]
            loose = values > lower[pair_ids].to(dev) * (1.0 + 1e-12) + 1e-9
            n_loose = torch.zeros(n_cols, dtype=torch.long, device=dev).index_add_(0, pair_col, loose.long())
            done = (n_loose == 0).cpu()
            done |= (col_sweeps >= 2) & ~changed
        else:
            done = (col_sweeps >= 2) & ~changed
        if bool(done.any()):
            done_dev = done.to(dev)
            if pairs_mode:
                finished = done_dev[pair_col]
                result[pair_ids[finished.cpu()]] = values[finished].cpu()
            else:
                fields[col_target[done].to(dev)] = dist[:, done_dev].permute(1, 0, 2)
            keep, keep_dev = ~done, ~done_dev
            dist = dist[:, keep_dev]
            col_target, col_sweeps = col_target[keep], col_sweeps[keep]
            if pairs_mode:
                region = region[:, keep_dev]
                keep_pairs = keep_dev[pair_col]
                pair_ids = pair_ids[keep_pairs.cpu()]
                pair_col = (torch.cumsum(keep_dev.long(), 0) - 1)[pair_col[keep_pairs]]
        if pairs_mode and bool((col_sweeps == 1).any()):
            region = _fill_region(graph, region, col_sweeps == 1, col_target, t_row, t_col,
                                  s_row[pair_ids].to(dev), s_col[pair_ids].to(dev), pair_col,
                                  dist[s_row[pair_ids].to(dev), pair_col, s_col[pair_ids].to(dev)], max_cols)
    return result if pairs_mode else fields


def _region_bound(dr: torch.Tensor, dc: torch.Tensor, diagonal: bool) -> torch.Tensor:
    """Float32 octile (or Manhattan) distance for |row| offsets ``dr`` [H, k, 1] and |col| offsets ``dc`` [1, k, W].

    octile = max + (sqrt2 - 1) * min = (a + b) / sqrt2 + |a - b| * (1 - 1/sqrt2).
    """
    if not diagonal:
        return dr + dc
    out = dr - dc
    out.abs_().mul_(1.0 - 1.0 / SQRT2)
    out += dr / SQRT2
    out += dc / SQRT2
    return out


def _fill_region(
    graph: _Graph,
    region: torch.Tensor,
    fresh: torch.Tensor,
    col_target: torch.Tensor,
    t_row: torch.Tensor,
    t_col: torch.Tensor,
    p_row: torch.Tensor,
    p_col: torch.Tensor,
    pair_col: torch.Tensor,
    upper: torch.Tensor,
    max_cols: int,
) -> torch.Tensor:
    """Set ``region[:, j]`` for the ``fresh`` columns j: cells c with h(s, c) + h(c, t) <= U
    for some pair (s, t) of column j, U being the pair's current (upper bound) value.

    Computed in float32 with a generous margin: any superset of the optimal paths' cells is sound.
    """
    height, width = graph.height, graph.width
    dev = region.device
    margin = 1e-5 * 2 * (height + width) + 1e-3
    cols = fresh.nonzero().flatten()
    r = torch.arange(height, device=dev, dtype=torch.float32).view(height, 1, 1)
    c = torch.arange(width, device=dev, dtype=torch.float32).view(1, 1, width)
    for start in range(0, int(cols.numel()), max_cols):
        block = cols[start:start + max_cols].to(dev)
        local = torch.full((int(region.shape[1]),), -1, dtype=torch.long, device=dev)
        local[block] = torch.arange(block.numel(), device=dev)
        sel = (local[pair_col] >= 0).nonzero().flatten()
        tgt = col_target[block.cpu()]
        tr, tc = t_row[tgt].to(dev).float(), t_col[tgt].to(dev).float()
        h_t = _region_bound((r - tr.view(1, -1, 1)).abs_(), (c - tc.view(1, -1, 1)).abs_(), graph.diagonal)
        one_each = int(sel.numel()) == int(block.numel()) and bool(
            (local[pair_col[sel]] == torch.arange(sel.numel(), device=dev)).all()
        )
        if one_each:  # one pair per column, in column order (the common case)
            u = (upper[sel] * (1.0 + 1e-5) + margin).float().view(1, -1, 1)
            h_t += _region_bound((r - p_row[sel].float().view(1, -1, 1)).abs_(),
                                 (c - p_col[sel].float().view(1, -1, 1)).abs_(), graph.diagonal)
            region[:, block] = h_t <= u
            continue
        slack = torch.full((height, block.numel(), width), _INF, dtype=torch.float32, device=dev)
        for ps in range(0, int(sel.numel()), max_cols):
            p = sel[ps:ps + max_cols]
            h = _region_bound((r - p_row[p].float().view(1, -1, 1)).abs_(),
                              (c - p_col[p].float().view(1, -1, 1)).abs_(), graph.diagonal)
            h -= (upper[p] * (1.0 + 1e-5) + margin).float().view(1, -1, 1)
            slack.scatter_reduce_(1, local[pair_col[p]].view(1, -1, 1).expand_as(h), h, "amin")
        region[:, block] = (slack + h_t) <= 0
    return region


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
    (sx, sy), (gx, gy) = _endpoint(start, "start"), _endpoint(goal, "goal")
    for what, (x, y) in (("start", (sx, sy)), ("goal", (gx, gy))):
        if not grid_map.in_bounds(x, y):
            raise EndpointError(
                f"{what} ({x}, {y}) is outside the {grid_map.width}x{grid_map.height} map {grid_map.name!r}",
                endpoint=what,
                cell=(x, y),
            )
        if not grid_map.is_free(x, y):
            raise EndpointError(f"{what} ({x}, {y}) is on an obstacle", endpoint=what, cell=(x, y))
    dist = distance_to_goal(grid_map, [(gx, gy)], diagonal=diagonal, corner_cutting=corner_cutting)[0]
    if not math.isfinite(float(dist[sy, sx])):
        raise EndpointError(
            f"goal {(gx, gy)} is unreachable from start {(sx, sy)} on map {grid_map.name!r}",
            endpoint="goal",
            cell=(gx, gy),
        )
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


def _endpoint(cell: object, what: str) -> Cell:
    return _as_cell(cell, what)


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
    cells = [_endpoint(c, f"path[{i}]") for i, c in enumerate(path)]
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

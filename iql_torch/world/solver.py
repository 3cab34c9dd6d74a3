"""The planner's engine: Gauss-Seidel row sweeps of the Bellman equations, batched over goals.

The goal is the batch dimension of every tensor op.  A sweep visits the rows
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

The public functions are in :mod:`iql_torch.world.planner`; :class:`_Graph` holds a
grid's move costs and :func:`_solve` runs the sweeps.

Example:
    >>> import torch
    >>> graph = _Graph.build(torch.tensor([[False, False], [True, False]]), diagonal=True, corner_cutting=False)
    >>> _solve(graph, torch.tensor([[0, 0]]))[0].tolist()
    [[0.0, 1.0], [inf, 2.0]]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["SQRT2"]

SQRT2 = math.sqrt(2.0)
_INF = math.inf
#: Float64 elements of the working batch (128 MiB); peak memory is about 3x this.
_CHUNK_ELEMENTS = 1 << 24


def _lower_bound(dx: torch.Tensor, dy: torch.Tensor, diagonal: bool) -> torch.Tensor:
    dx, dy = dx.abs().double(), dy.abs().double()
    if not diagonal:
        return dx + dy
    lo = torch.minimum(dx, dy)
    return (torch.maximum(dx, dy) - lo) + SQRT2 * lo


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
        """The move costs of ``obstacles`` [H, W] (True = blocked), transposed when H > W."""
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
) -> torch.Tensor:
    """Distances to each target cell (``targets`` [T, 2] as (x, y), all free, unique).

    Without ``sources``: full fields [T, H, W] in working orientation (the caller
    un-transposes).  With ``sources`` [P, 2] and ``pair_target`` [P] (index into
    ``targets``): the distances [P] from each source to its target.

    Targets stream through one batch of at most ``_CHUNK_ELEMENTS / (H*W)``
    columns; finished columns are dropped and the batch is refilled from the
    queue of targets that prefer the next sweep direction.
    """
    height, width = graph.height, graph.width
    plane = height * width
    dev = graph.free.device
    n_targets = int(targets.shape[0])
    t_row, t_col = graph.orient(targets)
    max_cols = max(1, _CHUNK_ELEMENTS // plane)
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

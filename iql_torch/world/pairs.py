"""Pools of (start, goal) pairs drawn per episode, and train/eval splits of them (torch only).

A goal-conditioned learner trains on many (start, goal) pairs of one map and is judged on
pairs it never saw (docs/environment.md). :class:`PairPool` is the per-episode draw a
:class:`~iql_torch.world.GridProblem` built with ``pairs=...`` (or ``starts=None,
goals=None``) makes at every reset; :func:`all_pairs` lists every valid pair (both cells free,
distinct, connected) and :func:`split_pairs` splits them into disjoint train and held-out sets.
Pairs are an integer tensor ``[P, 2, 2]`` of ((x_start, y_start), (x_goal, y_goal)), or
``[P, 2]`` of flat (start, goal) cells ``y * W + x``.

Example:
    >>> from iql_torch.world import GridMap
    >>> m = GridMap.from_ascii("..#\\n#..")
    >>> all_pairs(m).shape                            # 4 cells, one component: 4 * 3 pairs
    torch.Size([12, 2, 2])
    >>> train, held_out = split_pairs(m, n_eval=3, seed=0)
    >>> train.shape[0], held_out.shape[0]
    (9, 3)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from iql_torch.core.rng import Lane, uniform

from .errors import EndpointError
from .gridmap import component_labels
from .validate import _check_int_tensor

__all__ = ["PairPool", "all_pairs", "split_pairs"]

_RES = 1 << 24  # uniform() draws are multiples of 2**-24
MAX_ENUMERATE = 4_000_000  #: split_pairs enumerates at most this many pairs, else samples


def pick_index(u: torch.Tensor, n: torch.Tensor | int) -> torch.Tensor:
    """``floor(u * n)`` exactly, in integers (u a multiple of 2**-24 in [0, 1)): the index
    in ``[0, n)`` that a :func:`~iql_torch.core.rng.uniform` draw picks (world-internal:
    the pools' draws share it).

    Example:
        >>> pick_index(torch.tensor([0.0, 0.5, 1 - 2**-24]), 3).tolist()
        [0, 1, 2]
    """
    return torch.div((u * _RES).long() * n, _RES, rounding_mode="floor")


def move_labels(obstacles: torch.Tensor, n_actions: int, corner_cutting: bool) -> torch.Tensor:
    """Flat component labels [S] of one map ``obstacles`` [H, W] (-1 on obstacles), with the
    problem's move rules (world-internal: the one reachability rule of pairs and pools).

    Example:
        >>> move_labels(torch.tensor([[False, True], [True, False]]), 8, False).tolist()
        [0, -1, -1, 1]
        >>> move_labels(torch.tensor([[False, True], [True, False]]), 8, True).tolist()
        [0, -1, -1, 0]
    """
    return component_labels(~obstacles.cpu(), corner_cutting=corner_cutting and n_actions == 8).reshape(-1)


def _obstacles_of(grid_map) -> torch.Tensor:
    obs = getattr(grid_map, "obstacles", grid_map)
    if isinstance(obs, np.ndarray):
        obs = torch.from_numpy(obs.copy())
    if not isinstance(obs, torch.Tensor) or obs.dtype != torch.bool or obs.dim() != 2:
        raise TypeError("grid_map must be a GridMap or a bool tensor [H, W] (True = blocked)")
    return obs


def drawable_cells(labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(cells, first, size)``: the cells of components with >= 2 cells, sorted by (label,
    cell), and per cell its component's first index in that order and its size (each int64
    [N]; world-internal: what the all-pairs and random-map draws pick from).

    Example:
        >>> cells, first, size = drawable_cells(torch.tensor([1, -1, 0, 1, 2, 0]))
        >>> cells.tolist(), first.tolist(), size.tolist()
        ([2, 5, 0, 3], [0, 0, 2, 2], [2, 2, 2, 2])
    """
    cells = (labels >= 0).nonzero().squeeze(-1)
    lab = labels[cells]
    _, inverse, counts = torch.unique(lab, return_inverse=True, return_counts=True)
    keep = counts[inverse] >= 2
    cells, inverse = cells[keep], inverse[keep]
    order = torch.sort(inverse, stable=True).indices  # cells ascending within a component
    cells, inverse = cells[order], inverse[order]
    size = counts[inverse]
    kept_counts = torch.where(counts >= 2, counts, torch.zeros_like(counts))  # dropped components take no room
    kept_first = torch.cumsum(kept_counts, 0) - kept_counts
    return cells, kept_first[inverse], size


@dataclass
class PairPool:
    """Where each episode's (start, goal) pair comes from; flat cells, int64.

    Either a fixed pool (``pairs`` [P, 2] of (start, goal) cells: each reset draws one
    row uniformly, ``k = floor(u * P)`` with ``u = uniform(seed, counter, Lane.PAIR)``),
    or every valid pair of the map (``pairs`` None): the goal is drawn uniformly among the
    free cells whose component has another cell (``cells``, on lane ``PAIR``), then the
    start uniformly among the other cells of the goal's component (lane ``PAIR_START``).
    So pair (s, g) has probability ``1 / (N * (n_c - 1))``, N the number of such cells
    and n_c the size of their component: uniform over all valid pairs when the free
    cells form one component. Both draws use the reset's counter and do not tick it.
    (Draws resolve to 2**-24: exactly uniform when P or N divides 2**24, else within one
    part in 2**24 / P of it.)

    Attributes: ``pairs`` int64 [P, 2] or None; ``cells`` int64 [N] the drawable goals
    (sorted by component, then cell); ``first``, ``size`` int64 [N]: where each cell's
    component begins in ``cells`` and its size (None with a fixed pool).

    Example:
        >>> from iql_torch.world import GridMap
        >>> pool = PairPool.build(GridMap.from_ascii("...").obstacles, None)
        >>> start, goal = pool.draw(torch.tensor([0, 1, 2]), torch.tensor([0, 0, 0]))
        >>> bool((start != goal).all()), pool.n_pairs
        (True, 6)
    """

    pairs: torch.Tensor | None
    cells: torch.Tensor | None
    first: torch.Tensor | None
    size: torch.Tensor | None

    @property
    def n_pairs(self) -> int:
        """How many distinct (start, goal) pairs can be drawn.

        Example:
            >>> PairPool.build(torch.zeros(1, 2, dtype=torch.bool), [[(0, 0), (1, 0)]]).n_pairs
            1
        """
        if self.pairs is not None:
            return self.pairs.shape[0]
        return int((self.size - 1).sum())

    def draw(self, seed: torch.Tensor, counter: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(start, goal) flat cells [B], one pair per env from its own stream.

        Example:
            >>> pool = PairPool.build(torch.zeros(1, 3, dtype=torch.bool), [[(0, 0), (2, 0)], [(2, 0), (1, 0)]])
            >>> s, g = pool.draw(torch.arange(50), torch.zeros(50, dtype=torch.int64))
            >>> sorted(set(zip(s.tolist(), g.tolist())))
            [(0, 2), (2, 1)]
        """
        u = uniform(seed, counter, Lane.PAIR)
        if self.pairs is not None:
            row = self.pairs[pick_index(u, self.pairs.shape[0])]
            return row[:, 0], row[:, 1]
        i = pick_index(u, self.cells.shape[0])
        j = pick_index(uniform(seed, counter, Lane.PAIR_START), self.size[i] - 1)
        pos = self.first[i] + j
        pos = pos + (pos >= i).long()  # skip the goal itself
        return self.cells[pos], self.cells[i]

    def to(self, device) -> "PairPool":
        """The same pool on another device.

        Example:
            >>> PairPool.build(torch.zeros(1, 2, dtype=torch.bool), None).to("cpu").cells.device.type
            'cpu'
        """
        mv = lambda t: None if t is None else t.to(device)  # noqa: E731
        return PairPool(mv(self.pairs), mv(self.cells), mv(self.first), mv(self.size))

    @classmethod
    def build(cls, obstacles: torch.Tensor, pairs, *, n_actions: int = 8, corner_cutting: bool = False,
              name: str = "pairs") -> "PairPool":
        """A validated pool on one map ``obstacles`` [H, W]; ``pairs`` None means all valid pairs.

        Raises:
            EndpointError: a pair with a cell off the grid or on an obstacle, a start
                equal to its goal, or a goal unreachable from its start (the message
                names the pair's index and (x, y)); or, for ``pairs=None``, a map where
                no two free cells reach each other.
            TypeError, ValueError: not an integer tensor [P, 2, 2] / [P, 2], or empty.

        Example:
            >>> m = torch.tensor([[False, True, False]])
            >>> PairPool.build(m, [[(0, 0), (2, 0)]])
            Traceback (most recent call last):
            ...
            iql_torch.world.errors.EndpointError: pairs[0]: goal (x, y) = (2, 0) is unreachable from start (x, y) = (0, 0)
        """
        height, width = obstacles.shape
        device = obstacles.device
        labels = move_labels(obstacles, n_actions, corner_cutting)
        if pairs is None:
            cells, first, size = drawable_cells(labels)
            if cells.numel() == 0:
                raise EndpointError("starts=None, goals=None: no two free cells of the map reach each other, so there is no pair")
            if cells.numel() >= _RES:
                raise ValueError(f"starts=None, goals=None: at most {_RES - 1} drawable cells, the map has {cells.numel()}")
            return cls(None, cells.to(device), first.to(device), size.to(device))
        flat = parse_pairs(pairs, width, height, name)
        check_pairs(flat, labels, width, name)
        if flat.shape[0] > _RES:
            raise ValueError(f"{name}: at most {_RES} pairs per pool, got {flat.shape[0]}")
        return cls(flat.to(device), None, None, None)


def parse_pairs(pairs, width: int, height: int, name: str = "pairs") -> torch.Tensor:
    """int64 [P, 2] flat (start, goal) cells from [P, 2, 2] (x, y) or [P, 2] flat cells.

    Raises an :class:`EndpointError` for a coordinate or cell off the grid.

    Example:
        >>> parse_pairs([[(0, 0), (2, 1)]], width=3, height=2).tolist(), parse_pairs(torch.tensor([[0, 5]]), 3, 2).tolist()
        ([[0, 5]], [[0, 5]])
    """
    if isinstance(pairs, np.ndarray):
        pairs = torch.from_numpy(pairs.copy())
    if not isinstance(pairs, torch.Tensor):
        if not isinstance(pairs, (list, tuple)):
            raise TypeError(f"{name} must be an integer tensor [P, 2, 2] of (x, y) or [P, 2] of cells, got {type(pairs).__name__}")
        try:
            pairs = torch.tensor(pairs)
        except (TypeError, ValueError, RuntimeError) as e:
            raise ValueError(f"{name} must be a list of ((x, y), (x, y)) pairs: {e}") from None
    _check_int_tensor(pairs, name)
    t = pairs.to(torch.int64)
    if t.dim() not in (2, 3) or t.shape[1] != 2 or (t.dim() == 3 and t.shape[2] != 2) or t.shape[0] == 0:
        raise ValueError(f"{name} must have shape [P, 2, 2] ((x, y) of start and goal) or [P, 2] (flat cells), P >= 1; "
                         f"got {tuple(pairs.shape)}")
    if t.dim() == 2:
        off = (t < 0) | (t >= width * height)
        if off.any():
            p, k = (int(v) for v in off.nonzero()[0])
            which = ("start", "goal")[k]
            raise EndpointError(f"{name}[{p}]: {which} cell {int(t[p, k])} is off the {width}x{height} grid "
                                f"(cells 0..{width * height - 1})", endpoint=which, cell=None)
        return t
    x, y = t[..., 0], t[..., 1]
    off = (x < 0) | (x >= width) | (y < 0) | (y >= height)
    if off.any():
        p, k = (int(v) for v in off.nonzero()[0])
        which = ("start", "goal")[k]
        xy = (int(x[p, k]), int(y[p, k]))
        raise EndpointError(f"{name}[{p}]: {which} (x, y) = {xy} is off the {width}x{height} grid", endpoint=which, cell=xy)
    return y * width + x


def check_pairs(flat: torch.Tensor, labels: torch.Tensor, width: int, name: str = "pairs") -> None:
    """Raise an :class:`EndpointError` for the first invalid pair of ``flat`` [P, 2] (labels [S]: -1 blocked).

    Example:
        >>> check_pairs(torch.tensor([[0, 1]]), torch.tensor([0, 0]), width=2)
        >>> check_pairs(torch.tensor([[0, 0]]), torch.tensor([0, 0]), width=2)
        Traceback (most recent call last):
        ...
        iql_torch.world.errors.EndpointError: pairs[0]: start (x, y) = (0, 0) is the goal itself
    """
    flat = flat.cpu()
    lab = labels.cpu()[flat]

    def xy(c):
        return (int(c) % width, int(c) // width)

    for k, which in ((0, "start"), (1, "goal")):
        blocked = lab[:, k] < 0
        if blocked.any():
            p = int(blocked.nonzero()[0, 0])
            raise EndpointError(f"{name}[{p}]: {which} (x, y) = {xy(flat[p, k])} is on an obstacle",
                                endpoint=which, cell=xy(flat[p, k]))
    same = flat[:, 0] == flat[:, 1]
    if same.any():
        p = int(same.nonzero()[0, 0])
        raise EndpointError(f"{name}[{p}]: start (x, y) = {xy(flat[p, 0])} is the goal itself",
                            endpoint="start", cell=xy(flat[p, 0]))
    apart = lab[:, 0] != lab[:, 1]
    if apart.any():
        p = int(apart.nonzero()[0, 0])
        raise EndpointError(f"{name}[{p}]: goal (x, y) = {xy(flat[p, 1])} is unreachable from start (x, y) = "
                            f"{xy(flat[p, 0])}", endpoint="goal", cell=xy(flat[p, 1]))


def fixed_endpoints(obstacles, map_index, starts_xy, goals_xy, n_actions, corner_cutting, where):
    """Validate fixed goals (and fixed starts) for reachability: ``(start_cell or None,
    start candidates per distinct (map, goal) or None, each env's row in them)``.

    (GridProblem.build's check of fixed endpoints; here beside the pools' so that one
    module holds the reachability rule. ``where(b)`` names env b in messages.)

    Example:
        >>> obs = torch.zeros(1, 1, 3, dtype=torch.bool)
        >>> start, cand, group = fixed_endpoints(obs, torch.tensor([0]), None, torch.tensor([[2, 0]]), 8, False, str)
        >>> start, cand.tolist(), group.tolist()
        (None, [[True, True, False]], [0])
    """
    device = obstacles.device
    n_cells, width = obstacles.shape[1] * obstacles.shape[2], obstacles.shape[2]
    goal_cell = goals_xy[:, 1] * width + goals_xy[:, 0]
    # reachability, once per distinct (map, goal) pair
    key = map_index * n_cells + goal_cell
    uniq, group = torch.unique(key, return_inverse=True)
    g_map, g_cell = uniq // n_cells, uniq % n_cells
    reach = torch.zeros(len(uniq), n_cells, dtype=torch.bool, device=device)
    for m in torch.unique(g_map).tolist():  # one labelling of each map serves all its goals
        rows = (g_map == m).nonzero().squeeze(-1)
        # 4 moves connect what 8 moves without corner cutting connect; corner cutting needs diagonals
        labels = move_labels(obstacles[m], n_actions, corner_cutting)
        reach[rows] = (labels == labels[g_cell[rows].cpu()].unsqueeze(-1)).to(device)
    reach &= ~obstacles[g_map].reshape(-1, n_cells)

    if starts_xy is not None:
        start_cell = starts_xy[:, 1] * width + starts_xy[:, 0]
        same = start_cell == goal_cell
        if same.any():
            b = int(same.nonzero()[0, 0])
            raise EndpointError(
                f"{where(b)}: start (x, y) = {tuple(starts_xy[b].tolist())} is the goal itself",
                endpoint="start", cell=tuple(starts_xy[b].tolist()),
            )
        ok = reach[group, start_cell]
        if not ok.all():
            b = int((~ok).nonzero()[0, 0])
            raise EndpointError(
                f"{where(b)}: goal (x, y) = {tuple(goals_xy[b].tolist())} is unreachable from "
                f"start (x, y) = {tuple(starts_xy[b].tolist())}",
                endpoint="goal", cell=tuple(goals_xy[b].tolist()),
            )
        start_cand = None
    else:
        start_cell = None
        start_cand = reach.clone()
        start_cand[torch.arange(len(uniq), device=device), g_cell] = False
        empty = ~start_cand.any(-1)[group]
        if empty.any():
            b = int(empty.nonzero()[0, 0])
            raise EndpointError(
                f"{where(b)}: no free cell can reach the goal (x, y) = {tuple(goals_xy[b].tolist())}, "
                f"so there is no random start",
                endpoint="goal", cell=tuple(goals_xy[b].tolist()),
            )

    return start_cell, start_cand, group


def _to_xy(flat: torch.Tensor, width: int) -> torch.Tensor:
    return torch.stack((flat % width, torch.div(flat, width, rounding_mode="floor")), -1)


def _enumerate(cells, first, size) -> torch.Tensor:
    """All valid pairs as flat (start, goal) [T, 2], by goal (in ``cells`` order), then start."""
    per_goal = size - 1
    goal_idx = torch.repeat_interleave(torch.arange(cells.numel()), per_goal)
    offsets = torch.cumsum(per_goal, 0) - per_goal
    j = torch.arange(goal_idx.numel()) - offsets[goal_idx]
    pos = first[goal_idx] + j
    pos = pos + (pos >= goal_idx).long()
    return torch.stack((cells[pos], cells[goal_idx]), -1)


def all_pairs(grid_map, *, n_actions: int = 8, corner_cutting: bool = False, max_pairs: int = MAX_ENUMERATE) -> torch.Tensor:
    """Every valid (start, goal) pair of a map, int64 [T, 2, 2] of (x, y), ordered by goal then start.

    ``n_actions`` and ``corner_cutting`` are the problem's move rules (they decide which
    cells reach which). Raises a ``ValueError`` when there are more than ``max_pairs``
    pairs (a 32x32 map has about 1e6; use :func:`split_pairs`, which samples, for more).

    Example:
        >>> from iql_torch.world import GridMap
        >>> all_pairs(GridMap.from_ascii(".#.\\n#..")).tolist()   # (0, 0) is cut off
        [[[1, 1], [2, 0]], [[2, 1], [2, 0]], [[2, 0], [1, 1]], [[2, 1], [1, 1]], [[2, 0], [2, 1]], [[1, 1], [2, 1]]]
    """
    obs = _obstacles_of(grid_map)
    cells, first, size = drawable_cells(move_labels(obs, n_actions, corner_cutting))
    total = int((size - 1).sum())
    if total > max_pairs:
        raise ValueError(f"the map has {total} valid pairs, more than max_pairs={max_pairs}; "
                         f"use split_pairs(..., n_train=...) to sample instead")
    return _to_xy(_enumerate(cells, first, size), obs.shape[1])


def split_pairs(grid_map, n_eval: int, seed: int = 0, *, n_train: int | None = None, n_actions: int = 8,
                corner_cutting: bool = False, max_pairs: int = MAX_ENUMERATE) -> tuple[torch.Tensor, torch.Tensor]:
    """Disjoint (train, held-out) sets of valid pairs, each int64 [., 2, 2] of (x, y).

    Up to ``max_pairs`` valid pairs (a 32x32 map has about 1e6), all of them are
    enumerated (:func:`all_pairs`) and ranked by a hash of ``(seed, start, goal)``
    (``uniform(seed, start * S + goal, Lane.SPLIT)``, ties by enumeration order): the
    first ``n_eval`` are held out, the next ``n_train`` (default: all the others) train.
    The split depends only on the map, the move rules and ``seed``. Above ``max_pairs``
    nothing is enumerated: pairs are sampled from seed's stream with
    :class:`PairPool`'s all-pairs distribution (goal uniform over the cells, start uniform
    in its component), duplicates dropped, the first ``n_eval`` distinct ones held out
    and the next ``n_train`` (required then) train. Both sets come out in rank order.

    Example:
        >>> from iql_torch.world import GridMap
        >>> m = GridMap.from_ascii("...\\n.#.")
        >>> train, held_out = split_pairs(m, n_eval=5, seed=3)
        >>> train.shape, held_out.shape                   # 5 cells: 20 pairs
        (torch.Size([15, 2, 2]), torch.Size([5, 2, 2]))
        >>> seen = {tuple(p.flatten().tolist()) for p in train}
        >>> any(tuple(p.flatten().tolist()) in seen for p in held_out)
        False
    """
    for arg, v in (("n_eval", n_eval), ("n_train", n_train)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            raise ValueError(f"{arg} must be an int >= 0, got {v!r}")
    obs = _obstacles_of(grid_map)
    width, n_cells = obs.shape[1], obs.numel()
    cells, first, size = drawable_cells(move_labels(obs, n_actions, corner_cutting))
    total = int((size - 1).sum())
    want = n_eval + (n_train if n_train is not None else max(total - n_eval, 0))
    if total == 0:
        raise ValueError("the map has no valid pair (no two free cells reach each other)")
    if want > total or (n_train is None and n_eval >= total):
        raise ValueError(f"n_eval={n_eval}, n_train={n_train}: the map has only {total} valid pairs "
                         f"(and the training set must not be empty)")
    seed_t = torch.tensor([int(seed)], dtype=torch.int64)
    if total <= max_pairs:
        flat = _enumerate(cells, first, size)
        h = uniform(seed_t.expand(total), flat[:, 0] * n_cells + flat[:, 1], Lane.SPLIT)
        ranked = flat[torch.sort(h, stable=True).indices]
    else:
        if n_train is None:
            raise ValueError(f"the map has {total} valid pairs, more than max_pairs={max_pairs}: pass n_train "
                             f"to sample that many training pairs")
        if want > max_pairs:
            raise ValueError(f"n_eval + n_train = {want} is more than max_pairs={max_pairs}")
        pool = PairPool(None, cells, first, size)
        found = torch.empty(0, 2, dtype=torch.int64)
        counter = 0
        while found.shape[0] < want:
            k = max(2 * (want - found.shape[0]), 64)
            s, g = pool.draw(seed_t.expand(k), torch.arange(counter, counter + k))
            counter += k
            cand = torch.cat((found, torch.stack((s, g), -1)))
            key = cand[:, 0] * n_cells + cand[:, 1]
            uniq, inv = torch.unique(key, return_inverse=True)
            first_at = torch.full((uniq.numel(),), cand.shape[0], dtype=torch.int64).scatter_reduce(
                0, inv, torch.arange(cand.shape[0]), reduce="amin")
            found = cand[torch.sort(first_at).values]
        ranked = found
    held_out, train = ranked[:n_eval], ranked[n_eval:want]
    dev = obs.device
    return _to_xy(train, width).to(dev), _to_xy(held_out, width).to(dev)

"""A batch of grid path-planning problems as plain tensors (torch only).

:class:`GridProblem` is what both drivers run on: the maps' transition tables, each
env's map, start (fixed, or random per episode), goal, rewards, step cap and slip
probability. ``GridWorldEnv`` is a TorchRL shell around one; the fused trainer uses it
directly.

Example:
    >>> import torch
    >>> from iql_torch.maps import GridMap
    >>> m = GridMap.from_ascii("....\\n.##.\\n....")
    >>> p = GridProblem.build(m, starts=[(0, 0), (3, 0)], goals=(3, 2))
    >>> p.batch, p.goal_cell.tolist(), p.start_cell.tolist()
    (2, [11, 11], [0, 3])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from .core.grid import GridTables, build_tables, draw_cells, reward_params

__all__ = ["GridProblem", "as_xy_tensor"]


def _obstacle_stack(grid_map) -> tuple[torch.Tensor, list[str]]:
    """[M, H, W] bool obstacles and names from a GridMap, a tensor or a list of maps."""
    from .maps import GridMap

    if isinstance(grid_map, GridMap):
        return grid_map.obstacles.unsqueeze(0), [grid_map.name]
    if isinstance(grid_map, torch.Tensor):
        if grid_map.dtype != torch.bool:
            raise TypeError(f"an obstacle tensor must be bool (True = blocked), got {grid_map.dtype}")
        if grid_map.dim() == 2:
            return grid_map.unsqueeze(0), ["tensor"]
        if grid_map.dim() == 3:
            return grid_map, [f"tensor[{i}]" for i in range(grid_map.shape[0])]
        raise ValueError(f"an obstacle tensor must be [H, W] or [B, H, W], got {tuple(grid_map.shape)}")
    if isinstance(grid_map, (list, tuple)) and grid_map and all(isinstance(g, GridMap) for g in grid_map):
        shapes = {tuple(g.obstacles.shape) for g in grid_map}
        if len(shapes) != 1:
            raise ValueError(f"per-env maps must share one height and width, got {sorted(shapes)}")
        return torch.stack([g.obstacles for g in grid_map]), [g.name for g in grid_map]
    raise TypeError(f"grid_map must be a GridMap, a bool tensor or a list of GridMaps, got {type(grid_map).__name__}")


def as_xy_tensor(points, name: str, batch: int | None = None) -> torch.Tensor:
    """int64 [N, 2] (x, y) from one (x, y) pair, a list of pairs or a tensor.

    Example:
        >>> as_xy_tensor((1, 2), "start").tolist(), as_xy_tensor([(1, 2), (3, 4)], "goal").shape
        ([[1, 2]], torch.Size([2, 2]))
    """
    if isinstance(points, torch.Tensor):
        t = points
        if t.is_floating_point() or t.dtype == torch.bool or t.is_complex():
            raise TypeError(f"{name} must hold integer (x, y) cells, got dtype {t.dtype}")
    else:
        try:
            t = torch.as_tensor(points)
        except (TypeError, ValueError) as e:
            raise TypeError(f"{name} must be an (x, y) pair, a list of them or an int tensor [N, 2]: {e}") from None
        if t.is_floating_point() or t.dtype == torch.bool:
            raise TypeError(f"{name} must hold integer (x, y) cells, got {points!r}")
    t = t.to(torch.int64).cpu()
    if t.dim() == 1:
        t = t.unsqueeze(0)
    if t.dim() != 2 or t.shape[-1] != 2:
        raise ValueError(f"{name} must be (x, y) pairs of shape [N, 2], got shape {tuple(t.shape)}")
    if batch is not None and t.shape[0] not in (1, batch):
        raise ValueError(f"{name} has {t.shape[0]} entries for a batch of {batch}")
    return t


def _per_env(value, name: str, batch: int, dtype) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=dtype).flatten().cpu()
    if t.numel() == 1:
        t = t.expand(batch).clone()
    if t.numel() != batch:
        raise ValueError(f"{name} has {t.numel()} entries for a batch of {batch}")
    return t


@dataclass
class GridProblem:
    """Batched start/goal problems on one or more maps.

    Attributes:
        tables: the maps' :class:`~iql_torch.core.grid.GridTables`.
        map_index: int64 [B], each env's map.
        start_cell: int64 [B]; -1 where the start is drawn at random per episode.
        goal_cell: int64 [B].
        start_candidates: bool [B, S] cells a random start may be (free, reaching the
            goal, not the goal), or None when every start is fixed.
        reward: float32 [B, 4] reward parameters (see ``RewardConfig``).
        max_steps: int64 [B] step cap per episode.
        slip_prob: float32 [B], or None for deterministic moves.
        map_names: the maps' names.
    """

    tables: GridTables
    map_index: torch.Tensor
    start_cell: torch.Tensor
    goal_cell: torch.Tensor
    start_candidates: torch.Tensor | None
    reward: torch.Tensor
    max_steps: torch.Tensor
    slip_prob: torch.Tensor | None
    map_names: list[str]

    @property
    def batch(self) -> int:
        return self.goal_cell.shape[0]

    @property
    def device(self) -> torch.device:
        return self.goal_cell.device

    @property
    def width(self) -> int:
        return self.tables.width

    @property
    def height(self) -> int:
        return self.tables.height

    @property
    def n_cells(self) -> int:
        return self.tables.n_cells

    @property
    def n_actions(self) -> int:
        return self.tables.n_actions

    def cell_to_xy(self, cell: torch.Tensor) -> torch.Tensor:
        """(x, y) int64 [..., 2] of flat cells."""
        return torch.stack([cell % self.width, torch.div(cell, self.width, rounding_mode="floor")], -1)

    def xy_to_cell(self, xy: torch.Tensor) -> torch.Tensor:
        """Flat cells of (x, y) int64 [..., 2]."""
        return xy[..., 1] * self.width + xy[..., 0]

    def obstacles(self, index: int = 0) -> torch.Tensor:
        """The bool [H, W] obstacle grid env ``index`` runs on."""
        m = int(self.map_index[index])
        return ~self.tables.free[m].view(self.height, self.width).cpu()

    def reset_cells(self, mask: torch.Tensor, seed: torch.Tensor, counter: torch.Tensor) -> torch.Tensor:
        """Start cells of a new episode (random ones drawn on lane START at ``counter``).

        Only the ``mask`` rows are meaningful; others get their fixed start (or junk).
        """
        if self.start_candidates is None:
            return self.start_cell
        drawn = draw_cells(self.start_candidates, seed, counter)
        return torch.where(self.start_cell >= 0, self.start_cell, drawn)

    def to(self, device) -> "GridProblem":
        """The same problem on another device."""
        mv = lambda t: None if t is None else t.to(device)  # noqa: E731
        return GridProblem(
            self.tables.to(device), mv(self.map_index), mv(self.start_cell), mv(self.goal_cell),
            mv(self.start_candidates), mv(self.reward), mv(self.max_steps), mv(self.slip_prob), list(self.map_names),
        )

    @classmethod
    def build(
        cls,
        grid_map,
        starts=None,
        goals=None,
        batch_size: int | Sequence[int] | None = None,
        *,
        n_actions: int = 8,
        corner_cutting: bool = False,
        reward="octile",
        max_steps=None,
        slip_prob=0.0,
        device=None,
    ) -> "GridProblem":
        """Validate and assemble a batch (see ``GridWorldEnv`` for the arguments).

        Raises:
            EndpointError: a start or goal off the grid, on an obstacle, or a goal that
                cannot be reached from its start (or from anywhere, for random starts).
            TypeError, ValueError: wrong types, shapes or batch sizes.
        """
        from .maps import EndpointError
        from .planning import distance_to_goal

        if goals is None:
            raise ValueError("goals is required: one (x, y) for all envs or one per env")
        obstacles, names = _obstacle_stack(grid_map)
        obstacles = obstacles.cpu()
        n_maps, h, w = obstacles.shape
        goals_t = as_xy_tensor(goals, "goals")
        starts_t = None if starts is None else as_xy_tensor(starts, "starts")
        sizes = {"maps": n_maps, "goals": goals_t.shape[0]}
        if starts_t is not None:
            sizes["starts"] = starts_t.shape[0]
        if batch_size is not None:
            bs = [batch_size] if isinstance(batch_size, int) else list(batch_size)
            if len(bs) != 1 or bs[0] < 1:
                raise ValueError(f"batch_size must be one positive int, got {batch_size}")
            batch = bs[0]
        else:
            batch = max(sizes.values())
        for k, v in sizes.items():
            if v not in (1, batch):
                raise ValueError(f"{k} has {v} entries for a batch of {batch}")
        map_index = torch.zeros(batch, dtype=torch.int64) if n_maps == 1 else torch.arange(batch)
        goals_t = goals_t.expand(batch, 2)

        def check_xy(xy, what, i):
            x, y = int(xy[0]), int(xy[1])
            if not (0 <= x < w and 0 <= y < h):
                raise EndpointError(f"env {i}: {what} (x={x}, y={y}) is off the {w}x{h} grid")
            if bool(obstacles[int(map_index[i]), y, x]):
                raise EndpointError(f"env {i}: {what} (x={x}, y={y}) is on an obstacle")

        for i in range(batch):
            check_xy(goals_t[i], "goal", i)
        # distances to each distinct (map, goal)
        keys = sorted({(int(map_index[i]), int(goals_t[i, 0]), int(goals_t[i, 1])) for i in range(batch)})
        dist = {}
        for m in sorted({k[0] for k in keys}):
            gl = [(k[1], k[2]) for k in keys if k[0] == m]
            d = distance_to_goal(obstacles[m], gl, corner_cutting=corner_cutting, diagonal=(n_actions == 8))
            for j, g in enumerate(gl):
                dist[(m,) + g] = d[j]
        goal_cell = goals_t[:, 1] * w + goals_t[:, 0]
        candidates = None
        if starts_t is None:
            start_cell = torch.full((batch,), -1, dtype=torch.int64)
            candidates = torch.zeros(batch, h * w, dtype=torch.bool)
            for i in range(batch):
                d = dist[(int(map_index[i]), int(goals_t[i, 0]), int(goals_t[i, 1]))]
                c = torch.isfinite(d).flatten()
                c[goal_cell[i]] = False
                if not bool(c.any()):
                    raise EndpointError(f"env {i}: goal {tuple(goals_t[i].tolist())} cannot be reached from any other cell")
                candidates[i] = c
        else:
            starts_t = starts_t.expand(batch, 2)
            for i in range(batch):
                check_xy(starts_t[i], "start", i)
                d = dist[(int(map_index[i]), int(goals_t[i, 0]), int(goals_t[i, 1]))]
                if not bool(torch.isfinite(d[starts_t[i, 1], starts_t[i, 0]])):
                    raise EndpointError(
                        f"env {i}: goal {tuple(goals_t[i].tolist())} is unreachable from start {tuple(starts_t[i].tolist())}"
                    )
            start_cell = starts_t[:, 1] * w + starts_t[:, 0]
        steps = _per_env(4 * h * w if max_steps is None else max_steps, "max_steps", batch, torch.int64)
        if bool((steps < 1).any()):
            raise ValueError(f"max_steps must be >= 1, got {steps.tolist()}")
        slip = _per_env(slip_prob, "slip_prob", batch, torch.float32)
        if bool(((slip < 0) | (slip > 1)).any()):
            raise ValueError(f"slip_prob must lie in [0, 1], got {slip.tolist()}")
        problem = cls(
            build_tables(obstacles, n_actions, corner_cutting),
            map_index, start_cell, goal_cell, candidates,
            reward_params(reward, batch),
            steps, slip if bool((slip > 0).any()) else None, names,
        )
        return problem.to(device) if device is not None else problem

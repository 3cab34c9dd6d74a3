"""A batch of grid path-planning problems as plain tensors (torch only).

:class:`GridProblem` is what both drivers run on: the maps' transition tables, each
env's map, start (fixed, or random per episode), goal, rewards, step cap and slip
probability. :meth:`GridProblem.build` is the one place where these inputs are parsed
and validated; ``GridWorldEnv`` is a TorchRL shell around a GridProblem and the fused
trainer uses one directly.

Example:
    >>> import torch
    >>> from iql_torch.world import GridMap
    >>> m = GridMap.from_ascii("....\\n.##.\\n....")
    >>> p = GridProblem.build(m, starts=[(0, 0), (3, 0)], goals=(3, 2))
    >>> p.batch, p.goal_cell.tolist(), p.start_cell.tolist()
    (2, [11, 11], [0, 3])
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np
import torch

from iql_torch.core import grid as _grid
from iql_torch.core.choices import RewardConfig
from iql_torch.core.grid import GridTables, draw_cells

from .errors import EndpointError
from .pairs import PairPool, fixed_endpoints
from .validate import INT64_MAX, INT64_MIN, _check_int_tensor, is_int, parse_per_env

__all__ = ["GridProblem"]


# --------------------------------------------------------------------------- parsing


def _map_obstacles(m, name: str) -> tuple[torch.Tensor, str | None]:
    """The obstacle tensor (bool, True = blocked) and the name of one map-like input."""
    obs = getattr(m, "obstacles", m)
    if isinstance(obs, np.ndarray):
        obs = torch.from_numpy(obs.copy())
    if not isinstance(obs, torch.Tensor):
        raise TypeError(
            f"{name} must be a GridMap, a bool tensor [H, W] / [B, H, W] or a list of GridMaps, "
            f"got {type(m).__name__}"
        )
    if obs.dtype != torch.bool:
        raise TypeError(f"{name} obstacles must be a bool tensor (True = blocked), got dtype {obs.dtype}")
    return obs, getattr(m, "name", None)


def _parse_maps(grid_map, device) -> tuple[torch.Tensor, list]:
    """Obstacles [M, H, W] and map names from a GridMap, tensor or list of maps."""
    if isinstance(grid_map, (list, tuple)):
        if len(grid_map) == 0:
            raise ValueError("grid_map: got an empty list of maps")
        parts = [_map_obstacles(m, f"grid_map[{i}]") for i, m in enumerate(grid_map)]
        shape = None
        for i, (obs, _) in enumerate(parts):
            if obs.dim() != 2:
                raise ValueError(f"grid_map[{i}] must be a single [H, W] map, got shape {tuple(obs.shape)}")
            if shape is None:
                shape = obs.shape
            elif obs.shape != shape:
                raise ValueError(
                    f"grid_map: all maps must have the same height and width; grid_map[0] is "
                    f"{tuple(shape)} but grid_map[{i}] is {tuple(obs.shape)}"
                )
        obstacles = torch.stack([obs.to(device) for obs, _ in parts])
        names = [n for _, n in parts]
    else:
        obstacles, name = _map_obstacles(grid_map, "grid_map")
        if obstacles.dim() == 2:
            obstacles = obstacles.unsqueeze(0)
        if obstacles.dim() != 3:
            raise ValueError(f"grid_map must have shape [H, W] or [B, H, W], got {tuple(obstacles.shape)}")
        obstacles = obstacles.to(device)
        names = [name] * obstacles.shape[0]
    if obstacles.shape[1] == 0 or obstacles.shape[2] == 0:
        raise ValueError(f"grid_map must be non-empty, got shape {tuple(obstacles.shape[1:])}")
    return obstacles.contiguous(), names


def _parse_xy(value, name: str, device) -> torch.Tensor | None:
    """int64 [n, 2] (x, y) cells from a pair, a list of pairs or a tensor [2] / [n, 2]."""
    if value is None:
        return None
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(value.copy())
    if isinstance(value, torch.Tensor):
        _check_int_tensor(value, name)
        t = value.to(device=device, dtype=torch.int64)
        if t.dim() == 1:
            t = t.unsqueeze(0)
        if t.dim() != 2 or t.shape[-1] != 2 or t.shape[0] == 0:
            raise ValueError(f"{name} must be a tensor [2] or [B, 2] of (x, y) cells, got shape {tuple(value.shape)}")
        return t
    if not isinstance(value, (list, tuple)):
        raise TypeError(f"{name} must be an (x, y) tuple, a list of them or an int64 tensor [B, 2], got {type(value).__name__}")
    scalars = [isinstance(v, (numbers.Number, np.number)) or (isinstance(v, torch.Tensor) and v.dim() == 0) for v in value]
    if len(value) == 2 and all(scalars):
        if not all(is_int(v) for v in value):
            raise TypeError(f"{name} must be a pair of integers (x, y), got {tuple(value)!r}")
        items = [value]
    else:
        items = list(value)
    if not items:
        raise ValueError(f"{name}: got an empty list of cells")
    rows = []
    for i, item in enumerate(items):
        if isinstance(item, torch.Tensor):
            _check_int_tensor(item, f"{name}[{i}]")
            item = item.reshape(-1).tolist()
        if isinstance(item, np.ndarray):
            item = item.reshape(-1).tolist()
        if not isinstance(item, (list, tuple)) or len(item) != 2:
            raise ValueError(f"{name}[{i}] must be an (x, y) pair, got {item!r}")
        if not all(is_int(v) for v in item):
            raise TypeError(f"{name}[{i}] must be a pair of integers (x, y), got {item!r}")
        if not all(INT64_MIN <= int(v) <= INT64_MAX for v in item):
            raise ValueError(f"{name}[{i}]: coordinates must fit in int64, got {tuple(item)!r}")
        rows.append((int(item[0]), int(item[1])))
    return torch.tensor(rows, dtype=torch.int64, device=device)


def _first(mask: torch.Tensor) -> int:
    return int(mask.nonzero()[0, 0])


@dataclass
class GridProblem:
    """Batched start/goal problems on one or more maps (B envs, M maps, S = H * W cells).

    Attributes:
        tables: the maps' :class:`~iql_torch.core.grid.GridTables`.
        obstacles: bool [M, H, W], the distinct maps (True = blocked).
        map_index: int64 [B], each env's map.
        start_cell: int64 [B]; -1 where the start is drawn at random per episode.
        goal_cell: int64 [B]; -1 for all envs when the pairs come from ``pair_pool``.
        start_candidates: bool [B, S] cells a random start may be (free, reaching the
            goal, not the goal), or None when every start is fixed.
        reward: float32 [B, 4] reward parameters (see ``RewardConfig``).
        max_steps: int64 [B] step cap per episode.
        slip_prob: float32 [B], or None for deterministic moves.
        map_names: each env's map name (None where the map had none).
        pair_pool: a :class:`~iql_torch.world.pairs.PairPool` when every episode draws
            its own (start, goal) pair (``pairs=...``, or ``starts=None, goals=None``),
            else None (fixed goals).
        map_pool: a map pool (:mod:`iql_torch.world.pools`) when every episode draws its
            map too (``MapPoolEnv``); then ``obstacles`` / ``tables`` hold each env's
            current map (one per env) and change at its resets. Else None.

    Example:
        >>> obstacles = torch.zeros(3, 4, dtype=torch.bool); obstacles[1, 1:3] = True
        >>> p = GridProblem.build(obstacles, starts=None, goals=[(3, 2), (0, 0)], slip_prob=[0.0, 0.1])
        >>> p.batch, p.random_start, p.start_candidates.sum(-1).tolist(), p.slip_prob.tolist()
        (2, True, [9, 9], [0.0, 0.10000000149011612])
    """

    tables: GridTables
    obstacles: torch.Tensor
    map_index: torch.Tensor
    start_cell: torch.Tensor
    goal_cell: torch.Tensor
    start_candidates: torch.Tensor | None
    reward: torch.Tensor
    max_steps: torch.Tensor
    slip_prob: torch.Tensor | None
    map_names: list
    pair_pool: PairPool | None = None
    map_pool: object | None = None

    @property
    def batch(self) -> int:
        """Number of envs B."""
        return self.goal_cell.shape[0]

    @property
    def device(self) -> torch.device:
        """The device of every tensor."""
        return self.goal_cell.device

    @property
    def width(self) -> int:
        """Map width W (columns)."""
        return self.tables.width

    @property
    def height(self) -> int:
        """Map height H (rows)."""
        return self.tables.height

    @property
    def n_cells(self) -> int:
        """Cells per map, S = H * W."""
        return self.tables.n_cells

    @property
    def n_actions(self) -> int:
        """Moves per cell: 4 or 8."""
        return self.tables.n_actions

    @property
    def random_start(self) -> bool:
        """Whether some env draws its start at random (``starts=None``, or a pool of pairs)."""
        return self.start_candidates is not None or self.pair_pool is not None or self.map_pool is not None

    @property
    def random_goal(self) -> bool:
        """Whether every episode draws its (start, goal) pair from :attr:`pair_pool` (or :attr:`map_pool`)."""
        return self.pair_pool is not None or self.map_pool is not None

    def check_fixed_goals(self, who: str) -> None:
        """Raise ``NotImplementedError`` if this problem draws its goals per episode.

        Example:
            >>> GridProblem.build(torch.zeros(1, 3, dtype=torch.bool)).check_fixed_goals("the fused trainer")
            Traceback (most recent call last):
            ...
            NotImplementedError: the fused trainer runs problems with fixed goals only; a pool of (start, goal) pairs (pairs=..., or starts=None with goals=None) runs in the TorchRL env GridWorldEnv only, for now
        """
        if self.map_pool is not None:
            raise NotImplementedError(
                f"{who} runs problems with fixed maps and goals only; a map pool (every episode draws its map) runs "
                f"in the TorchRL env MapPoolEnv only"
            )
        if self.pair_pool is not None:
            raise NotImplementedError(
                f"{who} runs problems with fixed goals only; a pool of (start, goal) pairs (pairs=..., or starts=None "
                f"with goals=None) runs in the TorchRL env GridWorldEnv only, for now"
            )

    def cell_to_xy(self, cell: torch.Tensor) -> torch.Tensor:
        """(x, y) int64 [..., 2] of flat cells.

        Example:
            >>> p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1))
            >>> p.cell_to_xy(torch.tensor([4])).tolist()
            [[1, 1]]
        """
        return torch.stack([cell % self.width, torch.div(cell, self.width, rounding_mode="floor")], -1)

    def reset_cells(self, mask: torch.Tensor, seed: torch.Tensor, counter: torch.Tensor) -> torch.Tensor:
        """Start cells of a new episode (random ones drawn on lane START at ``counter``).

        Only the ``mask`` rows are meaningful; the others get their fixed start (or junk).

        Example:
            >>> p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1))
            >>> p.reset_cells(torch.tensor([True]), torch.tensor([0]), torch.tensor([0])).tolist()
            [0]
            >>> q = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), goals=(2, 1))
            >>> cell = q.reset_cells(torch.tensor([True]), torch.tensor([0]), torch.tensor([0]))
            >>> bool(q.start_candidates[0, cell].item()), cell.item() != 5
            (True, True)
        """
        if self.start_candidates is None:
            return self.start_cell
        drawn = draw_cells(self.start_candidates, seed, counter)
        return torch.where(self.start_cell >= 0, self.start_cell, drawn)

    def reset_episode(self, mask, seed: torch.Tensor, counter: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(start, goal) cells [B] of a new episode: :meth:`reset_cells` and the fixed goals,
        or a pair drawn from :attr:`pair_pool` (lanes PAIR / PAIR_START at ``counter``).

        Only the ``mask`` rows are meaningful. The fixed goals come back as a copy.

        Example:
            >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), pairs=[[(0, 0), (2, 0)]])
            >>> [t.tolist() for t in p.reset_episode(None, torch.tensor([5]), torch.tensor([0]))]
            [[0], [2]]
        """
        if self.pair_pool is not None:
            return self.pair_pool.draw(seed, counter)
        return self.reset_cells(mask, seed, counter), self.goal_cell.clone()

    def to(self, device) -> "GridProblem":
        """The same problem on another device.

        Example:
            >>> GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1)).to("cpu").device
            device(type='cpu')
        """
        mv = lambda t: None if t is None else t.to(device)  # noqa: E731
        return GridProblem(
            self.tables.to(device), mv(self.obstacles), mv(self.map_index), mv(self.start_cell), mv(self.goal_cell),
            mv(self.start_candidates), mv(self.reward), mv(self.max_steps), mv(self.slip_prob), list(self.map_names),
            None if self.pair_pool is None else self.pair_pool.to(device), self.map_pool,
        )

    @classmethod
    def build(
        cls,
        grid_map,
        starts=None,
        goals=None,
        batch_size=None,
        *,
        n_actions: int = 8,
        corner_cutting: bool = False,
        reward="octile",
        max_steps=None,
        slip_prob=0.0,
        device=None,
        pairs=None,
    ) -> "GridProblem":
        """Parse and validate a batch (see ``GridWorldEnv`` for the arguments).

        ``pairs`` (a pool of (start, goal) pairs, :class:`~iql_torch.world.pairs.PairPool`)
        or ``starts=None, goals=None`` (every valid pair) make each episode draw its pair;
        both need one map shared by all envs.

        Example:
            >>> obstacles = torch.zeros(2, 3, dtype=torch.bool)
            >>> p = GridProblem.build(obstacles, starts=(0, 0), goals=[(2, 1), (1, 1)], max_steps=10)
            >>> p.batch, p.goal_cell.tolist(), p.max_steps.tolist()
            (2, [5, 4], [10, 10])
            >>> GridProblem.build(obstacles, starts=(0, 0), goals=(0, 0))
            Traceback (most recent call last):
            ...
            iql_torch.world.errors.EndpointError: env 0: start (x, y) = (0, 0) is the goal itself

        Raises:
            EndpointError: a start or goal off the grid or on an obstacle, a start equal
                to its goal, a goal unreachable from its start, or (random starts) no cell
                that can reach the goal. The message names the env, the endpoint and (x, y).
            TypeError, ValueError: wrong types, dtypes, shapes or batch sizes (the message
                names the argument).
            NotImplementedError: a pool of pairs with several maps.
        """
        if pairs is not None and (starts is not None or goals is not None):
            raise ValueError("pass either pairs=... or starts/goals, not both")
        if goals is None and starts is not None:
            raise ValueError("goals is required with starts: one (x, y), a list of B of them or a tensor [B, 2] "
                             "(or starts=None and goals=None for a random pair each episode, or pairs=...)")
        pooled = goals is None
        if n_actions not in (4, 8) or isinstance(n_actions, bool):
            raise ValueError(f"n_actions must be 4 or 8, got {n_actions!r}")
        if device is None:
            obs_src = getattr(grid_map, "obstacles", grid_map)
            device = obs_src.device if isinstance(obs_src, torch.Tensor) else torch.device("cpu")
        device = torch.device(device)

        obstacles, names = _parse_maps(grid_map, device)
        n_maps, height, width = obstacles.shape
        n_cells = height * width
        starts_xy = _parse_xy(starts, "starts", device)
        goals_xy = _parse_xy(goals, "goals", device)

        if isinstance(reward, torch.Tensor):
            reward_t = reward.to(device=device, dtype=torch.float32)
            if reward_t.dim() == 1:
                reward_t = reward_t.unsqueeze(0)
            if reward_t.dim() != 2 or reward_t.shape[-1] != 4:
                raise ValueError(f"reward tensor must have shape [4] or [B, 4], got {tuple(reward.shape)}")
            n_reward = reward_t.shape[0]
        elif isinstance(reward, (str, RewardConfig)):
            reward_t, n_reward = None, 1
        elif isinstance(reward, (list, tuple)):
            if not reward:
                raise ValueError("reward: got an empty list")
            reward_t, n_reward = None, len(reward)
        else:
            raise TypeError(
                f"reward must be a preset name, a RewardConfig, a list of them or a tensor [B, 4], got {type(reward).__name__}"
            )
        max_steps_t = None if max_steps is None else parse_per_env(max_steps, "max_steps", torch.int64, device)
        slip_t = parse_per_env(slip_prob, "slip_prob", torch.float32, device)

        counts = {
            "grid_map": n_maps,
            "starts": None if starts_xy is None else starts_xy.shape[0],
            "goals": None if goals_xy is None else goals_xy.shape[0],
            "reward": n_reward,
            "max_steps": None if max_steps_t is None else max_steps_t.numel(),
            "slip_prob": slip_t.numel(),
        }
        if batch_size is None:
            n_envs = max(n for n in counts.values() if n is not None)
        else:
            size = torch.Size([batch_size]) if isinstance(batch_size, numbers.Integral) else torch.Size(batch_size)
            if len(size) != 1 or size[0] < 1:
                raise ValueError(f"batch_size must be a positive int or a 1-D size, got {batch_size!r}")
            n_envs = size[0]
        for name, n in counts.items():
            if n is not None and n not in (1, n_envs):
                raise ValueError(f"{name}: got {n} entries for a batch of {n_envs} envs")
        B = n_envs

        map_index = (
            torch.arange(B, device=device) if n_maps > 1 else torch.zeros(B, dtype=torch.int64, device=device)
        )
        names = [names[i] for i in map_index.tolist()]
        if pooled and n_maps > 1:
            raise NotImplementedError(
                f"pairs=... or starts=None with goals=None need one map shared by all envs, got {n_maps} maps"
            )
        starts_xy = None if starts_xy is None else starts_xy.expand(B, 2).contiguous()

        # ---- endpoint validation (construction only; loops and syncs are fine here)
        def where(b):
            return f"env {b}" + (f" (map {names[b]!r})" if names[b] else "")

        def check_on_grid(xy, which):
            x, y = xy[:, 0], xy[:, 1]
            off = (x < 0) | (x >= width) | (y < 0) | (y >= height)
            if off.any():
                b = _first(off)
                raise EndpointError(
                    f"{where(b)}: {which} (x, y) = ({int(x[b])}, {int(y[b])}) is off the {width}x{height} grid",
                    endpoint=which, cell=(int(x[b]), int(y[b])),
                )
            blocked = obstacles[map_index, y, x]
            if blocked.any():
                b = _first(blocked)
                raise EndpointError(
                    f"{where(b)}: {which} (x, y) = ({int(x[b])}, {int(y[b])}) is on an obstacle",
                    endpoint=which, cell=(int(x[b]), int(y[b])),
                )

        if pooled:
            pool = PairPool.build(obstacles[0], pairs, n_actions=n_actions, corner_cutting=corner_cutting)
            start_cell = goal_cell = torch.full((B,), -1, dtype=torch.int64, device=device)
            start_cand = None
        else:
            pool = None
            goals_xy = goals_xy.expand(B, 2).contiguous()
            check_on_grid(goals_xy, "goal")
            if starts_xy is not None:
                check_on_grid(starts_xy, "start")
            start_cell, start_cand, group = fixed_endpoints(
                obstacles, map_index, starts_xy, goals_xy, n_actions, corner_cutting, where)
            goal_cell = goals_xy[:, 1] * width + goals_xy[:, 0]
            start_cand = None if start_cand is None else start_cand[group]

        if reward_t is None:
            cfgs = reward if isinstance(reward, (str, RewardConfig)) else list(reward) * (B if len(reward) == 1 else 1)
            reward_t = _grid.reward_params(cfgs, B, device)
        reward_t = reward_t.expand(B, 4).contiguous()
        if not bool(torch.isfinite(reward_t).all()):
            raise ValueError(f"reward values must be finite, got {reward_t.unique().tolist()}")
        if max_steps_t is None:
            max_steps_t = torch.full((B,), 4 * n_cells, dtype=torch.int64, device=device)
        max_steps_t = max_steps_t.expand(B).contiguous()
        if (max_steps_t < 1).any():
            raise ValueError(f"max_steps must be >= 1, got {max_steps_t.tolist()}")
        slip_t = slip_t.expand(B).contiguous()
        if not ((slip_t >= 0) & (slip_t <= 1)).all():
            raise ValueError(f"slip_prob must lie in [0, 1], got {slip_t.tolist()}")

        start_full = start_cell if start_cell is not None else torch.full((B,), -1, dtype=torch.int64, device=device)
        return cls(
            tables=_grid.build_tables(obstacles, n_actions, corner_cutting),
            obstacles=obstacles,
            map_index=map_index,
            start_cell=start_full,
            goal_cell=goal_cell,
            start_candidates=start_cand,
            reward=reward_t,
            max_steps=max_steps_t,
            slip_prob=slip_t if bool((slip_t > 0).any()) else None,
            map_names=names,
            pair_pool=pool,
        )

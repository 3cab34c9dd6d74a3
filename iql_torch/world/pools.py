"""Pools of maps: every episode draws its map, start and goal (torch only).

A map-conditioned learner trains on many maps and is judged on maps it never saw. A
*map pool* is where each episode's (map, start, goal) comes from; every draw is a
function of the env's own ``(seed, counter)`` stream (:mod:`iql_torch.core.rng`) at the
reset, so an env alone draws what the same env draws inside a batch.

:class:`RandomMapPool` draws random ``H x W`` maps (solvable by construction),
:class:`MapFilePool` plays the rows of map files (padded to one size with ``pad=True``), and
:func:`parse_pool` reads the command line's pool spec. docs/environment.md gives the random
numbers a reset draws (lanes ``MAP_CELL``, ``MAP_GOAL``, ``MAP_START``, ``MAP_ROW``).

Example:
    >>> import torch
    >>> pool = parse_pool("random:6x5:0.2")
    >>> d = pool.draw(torch.tensor([0, 1]), torch.tensor([0, 0]))
    >>> d.obstacles.shape, bool((d.start != d.goal).all())
    (torch.Size([2, 6, 5]), True)
    >>> alone = pool.draw(torch.tensor([1]), torch.tensor([0]))
    >>> torch.equal(alone.obstacles[0], d.obstacles[1]), int(alone.goal) == int(d.goal[1])
    (True, True)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import torch

from iql_torch.core.rng import Lane, uniform

from .gridmap import GridMap
from .loading import load_map
from .pool_spec import random_pool_spec
from .pairs import check_pairs, drawable_cells, move_labels, parse_pairs, pick_index
from .scenarios import load_scenarios
from .shipped import scenario_file_beside

__all__ = ["PoolDraw", "PoolDrawError", "RandomMapPool", "MapFilePool", "parse_pool"]

MAX_TRIES = 16  #: at most this many redraws of a random map per reset (4 bits of the cell key)
_CELL_BITS = 24
_MAX_COUNTER = 1 << 35  # (counter * 16 + try) * 2**24 + cell stays below 2**63


class PoolDraw(NamedTuple):
    """One reset's draw for each env: ``obstacles`` bool [B, H, W] (True = blocked), flat
    ``start`` and ``goal`` cells int64 [B] (``y * W + x``), and ``row`` int64 [B] (the row
    of a :class:`MapFilePool`, -1 for random maps).

    Example:
        >>> d = RandomMapPool(2, 3, 0.0).draw(torch.tensor([0]), torch.tensor([0]))
        >>> d.obstacles.any().item(), d.row.tolist()
        (False, [-1])
    """

    obstacles: torch.Tensor
    start: torch.Tensor
    goal: torch.Tensor
    row: torch.Tensor


def _check_rules(n_actions, corner_cutting) -> None:
    if n_actions not in (4, 8):
        raise ValueError(f"n_actions must be 4 or 8, got {n_actions!r}")
    if not isinstance(corner_cutting, bool):
        raise TypeError(f"corner_cutting must be a bool, got {corner_cutting!r}")


def _check_seed_counter(seed: torch.Tensor, counter: torch.Tensor) -> None:
    if seed.dtype != torch.int64 or counter.dtype != torch.int64 or seed.shape != counter.shape or seed.dim() != 1:
        raise ValueError(f"seed and counter must be int64 tensors [B] of one shape, got {seed.dtype} "
                         f"{tuple(seed.shape)} and {counter.dtype} {tuple(counter.shape)}")


@dataclass(frozen=True)
class RandomMapPool:
    """Random ``height x width`` maps at ``density``, a solvable (start, goal) pair on each.

    ``n_actions`` and ``corner_cutting`` are the move rules that decide which cells
    connect (use the env's). Each cell is blocked independently with probability
    ``density`` (to 2**-24); docs/environment.md gives the exact draws.

    Example:
        >>> pool = RandomMapPool(8, 8, 0.3)
        >>> d = pool.draw(torch.arange(4), torch.zeros(4, dtype=torch.int64))
        >>> d.obstacles.shape, d.obstacles.view(4, -1).gather(1, d.goal[:, None]).any().item()
        (torch.Size([4, 8, 8]), False)
        >>> pool.spec
        'random:8x8:0.3'
    """

    height: int
    width: int
    density: float
    n_actions: int = 8
    corner_cutting: bool = False
    max_tries: int = MAX_TRIES

    def __post_init__(self):
        for name in ("height", "width", "max_tries"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"RandomMapPool: {name} must be an int >= 1, got {v!r}")
        if self.height * self.width < 2:
            raise ValueError(f"RandomMapPool: a {self.height}x{self.width} map has no room for a start and a goal")
        if self.height * self.width >= 1 << _CELL_BITS:
            raise ValueError(f"RandomMapPool: at most {(1 << _CELL_BITS) - 1} cells, got {self.height * self.width}")
        if self.max_tries > MAX_TRIES:
            raise ValueError(f"RandomMapPool: max_tries must be <= {MAX_TRIES}, got {self.max_tries}")
        d = self.density
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 <= float(d) < 1.0:
            raise ValueError(f"RandomMapPool: density must be a number in [0, 1), got {d!r}")
        _check_rules(self.n_actions, self.corner_cutting)

    @property
    def spec(self) -> str:
        """The pool as a :func:`parse_pool` spec (``random:HxW:DENSITY``)."""
        return f"random:{self.height}x{self.width}:{self.density:g}"

    def draw(self, seed: torch.Tensor, counter: torch.Tensor) -> PoolDraw:
        """A map and a (start, goal) pair for each env from ``uniform(seed, counter, ...)``.

        Raises :class:`PoolDrawError` when ``max_tries`` maps in a row have no two connected
        free cells (a density near 1).
        """
        _check_seed_counter(seed, counter)
        if bool((counter < 0).any()) or bool((counter >= _MAX_COUNTER).any()):
            raise ValueError(f"RandomMapPool: counters must lie in [0, 2**35), got up to {int(counter.max())}")
        B, H, W, S = seed.shape[0], self.height, self.width, self.height * self.width
        dev = seed.device
        cells = torch.arange(S, dtype=torch.int64, device=dev)
        obstacles = torch.zeros(B, S, dtype=torch.bool, device=dev)
        start = torch.zeros(B, dtype=torch.int64, device=dev)
        goal = torch.zeros(B, dtype=torch.int64, device=dev)
        u_goal = uniform(seed, counter, Lane.MAP_GOAL).cpu()
        u_start = uniform(seed, counter, Lane.MAP_START).cpu()
        todo = torch.arange(B, device=dev)
        for k in range(self.max_tries):
            if todo.numel() == 0:
                break
            key = ((counter[todo] * MAX_TRIES + k) << _CELL_BITS).unsqueeze(-1) + cells
            blocked = uniform(seed[todo].unsqueeze(-1), key, Lane.MAP_CELL) < float(self.density)
            obstacles[todo] = blocked
            left = []
            for j, b in enumerate(todo.tolist()):
                comp, first, size = drawable_cells(move_labels(blocked[j].view(H, W), self.n_actions, self.corner_cutting))
                if comp.numel() == 0:
                    left.append(b)
                    continue
                i = pick_index(u_goal[b], comp.numel())
                pos = first[i] + pick_index(u_start[b], size[i] - 1)
                pos = pos + (pos >= i).long()  # skip the goal itself
                goal[b], start[b] = comp[i], comp[pos]
            todo = torch.tensor(left, dtype=torch.int64, device=dev)
        if todo.numel():
            raise PoolDrawError(f"RandomMapPool {self.spec}: {self.max_tries} maps in a row without two connected free "
                               f"cells (env {int(todo[0])}); lower the density")
        return PoolDraw(obstacles.view(B, H, W), start, goal, torch.full((B,), -1, dtype=torch.int64, device=dev))


class PoolDrawError(ValueError, RuntimeError):
    """A random pool that drew ``max_tries`` maps in a row without two connected free cells: its density is too high.

    A ValueError (one line at the command line) and a RuntimeError.

    Example:
        >>> RandomMapPool(1, 2, 0.99, max_tries=1).draw(torch.arange(1), torch.zeros(1, dtype=torch.int64))
        Traceback (most recent call last):
        ...
        iql_torch.world.pools.PoolDrawError: RandomMapPool random:1x2:0.99: 1 maps in a row without two connected free cells (env 0); lower the density
    """


@dataclass(frozen=True)
class MapFilePool:
    """Maps with their (start, goal) rows; each reset plays one row.

    Attributes: ``obstacles`` bool [M, H, W] (padded maps), ``rows`` int64 [R, 3] of
    (map index, start cell, goal cell) (flat cells of the padded size), ``names`` (one
    per map), ``n_actions``, ``corner_cutting``, ``pick``: ``"random"`` (a row uniformly
    on lane ``MAP_ROW``) or ``"seed"`` (an env seeded ``s`` plays row ``s mod R`` at every
    reset: one env per row, for evaluation).

    Build with :meth:`from_maps` or :meth:`from_files` (they validate every row).

    Example:
        >>> m = GridMap.from_ascii("...\\n.#.", name="m")
        >>> pool = MapFilePool.from_maps([m], [[((0, 0), (2, 1)), ((2, 0), (0, 1))]], pick="seed")
        >>> d = pool.draw(torch.tensor([0, 1, 2]), torch.zeros(3, dtype=torch.int64))
        >>> d.row.tolist(), d.start.tolist(), d.goal.tolist()
        ([0, 1, 0], [0, 2, 0], [5, 3, 5])
    """

    obstacles: torch.Tensor
    rows: torch.Tensor
    names: tuple
    n_actions: int = 8
    corner_cutting: bool = False
    pick: str = "random"

    @property
    def height(self) -> int:
        """The (padded) map height H."""
        return self.obstacles.shape[1]

    @property
    def width(self) -> int:
        """The (padded) map width W."""
        return self.obstacles.shape[2]

    @property
    def spec(self) -> str:
        """A short description: the map names and the number of rows."""
        return f"{','.join(self.names)} ({self.rows.shape[0]} rows)"

    @classmethod
    def from_maps(cls, maps, rows, *, pad: bool = False, n_actions: int = 8, corner_cutting: bool = False,
                  pick: str = "random") -> "MapFilePool":
        """A pool from GridMaps and, per map, a list of rows: ``((x, y) start, (x, y) goal)`` pairs
        or :class:`~iql_torch.world.Scenario` objects.

        Raises a ``ValueError`` for maps of different sizes without ``pad``, a map with no
        rows, and an :class:`~iql_torch.world.EndpointError` naming the map and row for a
        row off the map, on an obstacle, with its start at the goal or unreachable.

        Example:
            >>> a, b = GridMap.from_ascii("..", name="a"), GridMap.from_ascii("...\\n...", name="b")
            >>> pool = MapFilePool.from_maps([a, b], [[((0, 0), (1, 0))], [((0, 1), (2, 1))]], pad=True)
            >>> pool.obstacles[0].tolist(), pool.rows.tolist()
            ([[False, False, True], [True, True, True]], [[0, 0, 1], [1, 3, 5]])
        """
        _check_rules(n_actions, corner_cutting)
        if pick not in ("random", "seed"):
            raise ValueError(f"pick must be 'random' or 'seed', got {pick!r}")
        maps = list(maps)
        rows = list(rows)
        if not maps:
            raise ValueError("MapFilePool: no maps given")
        if len(rows) != len(maps):
            raise ValueError(f"MapFilePool: {len(maps)} maps but {len(rows)} lists of rows (one per map)")
        for i, m in enumerate(maps):
            if not isinstance(m, GridMap):
                raise TypeError(f"maps[{i}] must be a GridMap, got {type(m).__name__}")
        H = max(m.height for m in maps)
        W = max(m.width for m in maps)
        if not pad:
            for i, m in enumerate(maps):
                if (m.height, m.width) != (maps[0].height, maps[0].width):
                    raise ValueError(f"MapFilePool: maps[{i}] {m.name!r} is {m.width}x{m.height} but maps[0] "
                                     f"{maps[0].name!r} is {maps[0].width}x{maps[0].height}; pass pad=True to pad "
                                     f"every map to the largest with blocked cells")
        obstacles = torch.ones(len(maps), H, W, dtype=torch.bool)
        out = []
        for i, (m, rs) in enumerate(zip(maps, rows)):
            obstacles[i, : m.height, : m.width] = m.obstacles.cpu()
            pairs = [(tuple(r.start), tuple(r.goal)) if hasattr(r, "start") else tuple(r) for r in rs]
            if not pairs:
                raise ValueError(f"MapFilePool: map {i} {m.name!r} has no (start, goal) rows")
            name = f"rows of map {i} {m.name!r}"
            flat = parse_pairs(pairs, m.width, m.height, name)  # cells of the map's own size
            check_pairs(flat, move_labels(m.obstacles.cpu(), n_actions, corner_cutting), m.width, name)
            x, y = flat % m.width, torch.div(flat, m.width, rounding_mode="floor")
            padded = y * W + x
            out.append(torch.cat((torch.full((flat.shape[0], 1), i, dtype=torch.int64), padded), 1))
        all_rows = torch.cat(out)
        if all_rows.shape[0] >= 1 << _CELL_BITS:
            raise ValueError(f"MapFilePool: at most {(1 << _CELL_BITS) - 1} rows, got {all_rows.shape[0]}")
        return cls(obstacles, all_rows, tuple(m.name for m in maps), n_actions, corner_cutting, pick)

    @classmethod
    def from_files(cls, paths, *, max_rows: int | None = None, **kwargs) -> "MapFilePool":
        """A pool from ``.map`` files and the ``.scen`` file beside each. ``max_rows``: the
        first rows of each file only. Other keywords: :meth:`from_maps`'.

        Raises a ``FileNotFoundError`` naming a map without a scenario file beside it.

        Example:
            >>> from iql_torch.world import shipped_path
            >>> pool = MapFilePool.from_files([shipped_path("empty-8-8")], max_rows=5)
            >>> pool.names, pool.rows.shape
            (('empty-8-8',), torch.Size([5, 3]))
        """
        paths = [Path(p) for p in paths]
        maps, rows = [], []
        for p in paths:
            m = load_map(p)
            scen = scenario_file_beside(p)
            if scen is None:
                raise FileNotFoundError(f"map file {p}: no .scen file beside it")
            sc = [s for s in load_scenarios(scen, m) if s.start != s.goal]  # a start-at-goal row is no problem
            maps.append(m)
            rows.append(sc if max_rows is None else sc[:max_rows])
        return cls.from_maps(maps, rows, **kwargs)

    def draw(self, seed: torch.Tensor, counter: torch.Tensor) -> PoolDraw:
        """One row for each env: uniformly on lane ``MAP_ROW`` at ``counter`` (``pick="seed"``: row ``seed mod R``)."""
        _check_seed_counter(seed, counter)
        R = self.rows.shape[0]
        if self.pick == "seed":
            row = torch.remainder(seed, R)
        else:
            row = pick_index(uniform(seed, counter, Lane.MAP_ROW), R)
        rows = self.rows.to(seed.device)[row]
        return PoolDraw(self.obstacles.to(seed.device)[rows[:, 0]], rows[:, 1], rows[:, 2], row)


def _map_files(spec: str) -> list[Path]:
    p = Path(spec)
    if p.is_dir():
        files = sorted(q for q in p.iterdir() if q.suffix == ".map")
        if not files:
            raise ValueError(f"pool spec {spec!r}: the folder has no .map files")
        return files
    files = [Path(s.strip()) for s in spec.split(",") if s.strip()]
    for f in files:
        if f.suffix != ".map":
            raise ValueError(f"pool spec {spec!r}: {str(f)!r} is not a .map file; expected 'random:HxW:DENSITY', a "
                             f"folder of .map files or a comma-separated list of .map files")
        if not f.is_file():
            raise FileNotFoundError(f"pool spec {spec!r}: no map file {str(f)!r}")
    if not files:
        raise ValueError(f"pool spec {spec!r} names no map file")
    return files


def parse_pool(spec, *, n_actions: int = 8, corner_cutting: bool = False, pad: bool = False, **kwargs):
    """A map pool from its spec: ``random:HxW:DENSITY`` (:class:`RandomMapPool`), a folder of
    ``.map`` files, or a comma-separated list (or a Python list) of ``.map`` files, each with
    the ``.scen`` file beside it (:class:`MapFilePool`; ``pad`` and other keywords go to it).
    A pool object passes through.

    Example:
        >>> parse_pool("random:16x12:0.25")
        RandomMapPool(height=16, width=12, density=0.25, n_actions=8, corner_cutting=False, max_tries=16)
        >>> parse_pool("random:16:0.2")
        Traceback (most recent call last):
        ...
        ValueError: pool spec 'random:16:0.2': expected random:HxW:DENSITY (e.g. random:16x16:0.2), with H, W integers >= 1 and DENSITY in [0, 1)
    """
    if isinstance(spec, (RandomMapPool, MapFilePool)):
        return spec
    if isinstance(spec, (list, tuple)):
        return MapFilePool.from_files([Path(p) for p in spec], n_actions=n_actions, corner_cutting=corner_cutting,
                                      pad=pad, **kwargs)
    if not isinstance(spec, (str, os.PathLike)):
        raise TypeError(f"pool spec must be a string, a path or a list of .map paths, got {type(spec).__name__}")
    spec = os.fspath(spec)
    if spec.startswith("random:"):
        height, width, density = random_pool_spec(spec)
        return RandomMapPool(height, width, density, n_actions, corner_cutting, **kwargs)
    return MapFilePool.from_files(_map_files(spec), n_actions=n_actions, corner_cutting=corner_cutting, pad=pad, **kwargs)

"""Grid dynamics as pure batched functions: headings, transition tables, the step, rewards.

Coordinates, the headings (counter-clockwise from east: 0 E, 1 NE, ... 7 SE, or 0 E, 1 N,
2 W, 3 S with four actions), bumps and the corner rule are laid out in docs/environment.md;
public APIs use ``(x, y)`` cells, inside a cell is the flat index ``row * width + col``.

The step is a table lookup: :func:`build_tables` precomputes, for each map, the next
cell of every (cell, action) pair, so the batched step is one gather however many envs
share or differ in their maps.

Example:
    >>> import torch
    >>> obstacles = torch.tensor([[False, False], [False, True]])
    >>> tables = build_tables(obstacles)
    >>> cell = torch.tensor([0]); action = torch.tensor([7])  # SE into the blocked cell
    >>> nxt, bumped, moved = step_cells(tables, torch.tensor([0]), cell, action)
    >>> nxt.item(), bumped.item()
    (0, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import torch

from .choices import RewardConfig
from .rng import Lane, choose_index, uniform

__all__ = [
    "SQRT2",
    "action_deltas",
    "move_lengths",
    "GridTables",
    "build_tables",
    "moves_onto_free",
    "step_cells",
    "legal_actions",
    "slip_actions",
    "reward_params",
    "transition_reward",
    "circular_distance",
    "Transition",
    "transition",
    "draw_cells",
    "truncated",
]

SQRT2 = math.sqrt(2.0)

# (d_row, d_col) per heading, counter-clockwise from east; north is row - 1.
_DELTAS = {
    8: ((0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)),
    4: ((0, 1), (-1, 0), (0, -1), (1, 0)),
}


def _check_n_actions(n_actions: int) -> None:
    if n_actions not in _DELTAS:
        raise ValueError(f"n_actions must be 4 or 8, got {n_actions}")


def action_deltas(n_actions: int = 8, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Row and column offsets of each heading, as two int64 tensors [A].

    Example:
        >>> dr, dc = action_deltas(8)
        >>> (dr[2].item(), dc[2].item())  # north: one row up
        (-1, 0)
    """
    _check_n_actions(n_actions)
    d = torch.tensor(_DELTAS[n_actions], dtype=torch.int64, device=device)
    return d[:, 0], d[:, 1]


def move_lengths(n_actions: int = 8, device=None, dtype=torch.float32) -> torch.Tensor:
    """Euclidean length of each heading's move: 1 straight, sqrt(2) diagonal.

    Example:
        >>> move_lengths(8)[:2]
        tensor([1.0000, 1.4142])
    """
    dr, dc = action_deltas(n_actions, device)
    return torch.where((dr != 0) & (dc != 0), SQRT2, 1.0).to(dtype)


def circular_distance(a: torch.Tensor, b: torch.Tensor, n_actions: int) -> torch.Tensor:
    """Number of heading steps between headings ``a`` and ``b`` (0 .. A/2).

    Example:
        >>> circular_distance(torch.tensor([0, 7]), torch.tensor([7, 2]), 8)
        tensor([1, 3])
    """
    d = (a - b) % n_actions
    return torch.minimum(d, n_actions - d)


@dataclass(frozen=True)
class GridTables:
    """Precomputed dynamics of one or more maps (M maps, S = H * W cells, A actions).

    Attributes:
        next_cell: int64 [M, S, A], the cell reached by each move (itself on a bump).
        legal: bool [M, S, A], whether the move changes cell (False for bumps and for
            every move out of a blocked cell).
        free: bool [M, S], the passable cells.
        height, width, n_actions, corner_cutting: the grid's shape and move rule.
        lengths: float32 [A], each heading's move length (kept here so the step builds
            no host tensor, which would sync a GPU stream every step).

    Example:
        >>> t = build_tables(torch.zeros(3, 3, dtype=torch.bool))
        >>> t.next_cell.shape, int(t.legal[0, 4].sum())
        (torch.Size([1, 9, 8]), 8)
    """

    next_cell: torch.Tensor
    legal: torch.Tensor
    free: torch.Tensor
    height: int
    width: int
    n_actions: int
    corner_cutting: bool
    lengths: torch.Tensor | None = None

    def __post_init__(self):
        if self.lengths is None:
            object.__setattr__(self, "lengths", move_lengths(self.n_actions, self.next_cell.device))

    @property
    def n_maps(self) -> int:
        return self.next_cell.shape[0]

    @property
    def n_cells(self) -> int:
        return self.height * self.width

    @property
    def device(self) -> torch.device:
        return self.next_cell.device

    def to(self, device) -> "GridTables":
        """The same tables on another device."""
        return GridTables(
            self.next_cell.to(device), self.legal.to(device), self.free.to(device),
            self.height, self.width, self.n_actions, self.corner_cutting, self.lengths.to(device),
        )


def build_tables(
    obstacles: torch.Tensor, n_actions: int = 8, corner_cutting: bool = False
) -> GridTables:
    """Transition tables for one map [H, W] or a stack of maps [M, H, W] (True = blocked).

    Example:
        >>> obs = torch.tensor([[False, True], [False, False]])
        >>> t = build_tables(obs)            # from (0,0) NE/E are blocked, SE cuts a corner
        >>> t.legal[0, 0].nonzero().flatten().tolist()
        [6]
        >>> build_tables(obs, corner_cutting=True).legal[0, 0].nonzero().flatten().tolist()
        [6, 7]
    """
    _check_n_actions(n_actions)
    if not isinstance(obstacles, torch.Tensor) or obstacles.dtype != torch.bool:
        raise TypeError("obstacles must be a bool tensor [H, W] or [M, H, W] (True = blocked)")
    if obstacles.dim() == 2:
        obstacles = obstacles.unsqueeze(0)
    if obstacles.dim() != 3 or obstacles.shape[1] == 0 or obstacles.shape[2] == 0:
        raise ValueError(f"obstacles must have shape [H, W] or [M, H, W], got {tuple(obstacles.shape)}")
    m, h, w = obstacles.shape
    device = obstacles.device
    free = ~obstacles
    rows = torch.arange(h, device=device).view(h, 1).expand(h, w)
    cols = torch.arange(w, device=device).view(1, w).expand(h, w)
    dr, dc = action_deltas(n_actions, device)
    legal = moves_onto_free(obstacles, n_actions, corner_cutting) & free.unsqueeze(-1)
    here = (rows * w + cols).unsqueeze(-1)  # [H, W, 1]
    target = here + (dr * w + dc).view(1, 1, n_actions)
    next_cell = torch.where(legal, target.unsqueeze(0), here.unsqueeze(0))
    return GridTables(
        next_cell.reshape(m, h * w, n_actions).contiguous(),
        legal.reshape(m, h * w, n_actions).contiguous(),
        free.reshape(m, h * w).contiguous(),
        h, w, n_actions, corner_cutting,
    )


def moves_onto_free(obstacles: torch.Tensor, n_actions: int = 8, corner_cutting: bool = False) -> torch.Tensor:
    """Whether each move from each cell lands on a free cell of the map, bool [M, H, W, A] for
    ``obstacles`` [M, H, W] (True = blocked): off the map counts as blocked, and a diagonal without
    ``corner_cutting`` also needs both cells it passes free. The move rule of :func:`build_tables`
    without its check of the start cell (a move from a blocked cell may be True here).

    Example:
        >>> obs = torch.tensor([[[False, True], [False, False]]])
        >>> moves_onto_free(obs)[0, 0, 1].nonzero().flatten().tolist()   # from the blocked (0, 1): W, SW, S
        [4, 5, 6]
    """
    m, h, w = obstacles.shape
    pad = torch.zeros(m, h + 2, w + 2, dtype=torch.bool, device=obstacles.device)
    pad[:, 1:-1, 1:-1] = ~obstacles  # a blocked border: off-grid targets read as blocked
    dr, dc = action_deltas(n_actions)
    out = torch.empty(m, h, w, n_actions, dtype=torch.bool, device=obstacles.device)
    for a, (r, c) in enumerate(zip(dr.tolist(), dc.tolist())):
        ok = pad[:, 1 + r : 1 + r + h, 1 + c : 1 + c + w]
        if r != 0 and c != 0 and not corner_cutting:
            ok = ok & pad[:, 1 + r : 1 + r + h, 1 : 1 + w] & pad[:, 1 : 1 + h, 1 + c : 1 + c + w]
        out[..., a] = ok
    return out


def legal_actions(tables: GridTables, map_index: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
    """Bool [B, A] mask of the moves that change cell, for each env's (map, cell).

    Example:
        >>> t = build_tables(torch.zeros(2, 2, dtype=torch.bool))
        >>> legal_actions(t, torch.tensor([0]), torch.tensor([0])).nonzero()[:, 1].tolist()
        [0, 6, 7]
    """
    row = cell if tables.n_maps == 1 else map_index * tables.n_cells + cell  # one map: every index is 0
    return tables.legal.reshape(-1, tables.n_actions).index_select(0, row)


def step_cells(
    tables: GridTables, map_index: torch.Tensor, cell: torch.Tensor, action: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One deterministic move for each env.

    Args:
        tables: from :func:`build_tables`.
        map_index: int64 [B], which map each env uses (zeros for a shared map).
        cell, action: int64 [B].

    Returns:
        ``(next_cell, bumped, moved_length)``: the new cell, whether the move was blocked,
        and the Euclidean length actually travelled (0 on a bump).

    Actions must lie in [0, A). They are not checked here, to keep the step free of host
    syncs: ``GridWorldEnv`` checks what users send, and the trainers only produce valid
    ones.

    Example:
        >>> t = build_tables(torch.zeros(3, 3, dtype=torch.bool))
        >>> nxt, bumped, length = step_cells(t, torch.tensor([0, 0]), torch.tensor([4, 0]), torch.tensor([1, 4]))
        >>> nxt.tolist(), bumped.tolist()   # centre NE -> (row 0, col 2); corner W -> bump
        ([2, 0], [False, True])
    """
    a_n = tables.n_actions
    row = cell if tables.n_maps == 1 else map_index * tables.n_cells + cell  # one map: every index is 0
    flat = row * a_n + action
    nxt = tables.next_cell.view(-1).index_select(0, flat)  # index_select: the fastest gather on the CPU
    bumped = ~tables.legal.view(-1).index_select(0, flat)
    length = tables.lengths.index_select(0, action).masked_fill(bumped, 0.0)
    return nxt, bumped, length


def slip_actions(
    action: torch.Tensor, slip_prob: torch.Tensor, u_slip: torch.Tensor, u_dir: torch.Tensor, n_actions: int
) -> torch.Tensor:
    """Stochastic moves: with probability ``slip_prob`` the heading turns to a neighbour.

    The executed heading is ``a - 1`` if ``u_dir < 0.5`` else ``a + 1`` (mod A) when
    ``u_slip < slip_prob``, and ``a`` otherwise.

    Example:
        >>> slip_actions(torch.tensor([0, 0]), torch.tensor([1.0, 0.0]), torch.tensor([0.3, 0.3]),
        ...              torch.tensor([0.2, 0.2]), 8).tolist()
        [7, 0]
    """
    turn = torch.where(u_dir < 0.5, -1, 1)
    return torch.where(u_slip < slip_prob, (action + turn) % n_actions, action)


def reward_params(configs, batch: int, device=None) -> torch.Tensor:
    """float32 [B, 4] reward parameters from one config/preset name or one per env.

    Example:
        >>> reward_params(["octile", "paper"], 2)[:, 0].tolist()
        [0.0, 1.0]
    """
    if isinstance(configs, (str, RewardConfig)):
        return torch.tensor(RewardConfig.preset(configs).as_row(), dtype=torch.float32).expand(batch, 4).contiguous().to(device)
    configs = list(configs)
    if len(configs) != batch:
        raise ValueError(f"got {len(configs)} reward configs for a batch of {batch}")
    rows: dict = {}  # one tensor row per distinct config (batches are large, configs few)
    idx = [rows.setdefault(RewardConfig.preset(c), len(rows)) for c in configs]
    table = torch.tensor([c.as_row() for c in rows], dtype=torch.float32)
    return table[torch.tensor(idx, dtype=torch.int64)].to(device)


def transition_reward(
    params: torch.Tensor, action: torch.Tensor, bumped: torch.Tensor, reached: torch.Tensor, n_actions: int
) -> torch.Tensor:
    """Reward of each env's transition from its [B, 4] parameters (see :class:`RewardConfig`).

    ``action`` is the executed heading (after any slip).

    Example:
        >>> p = reward_params("octile", 2)
        >>> transition_reward(p, torch.tensor([1, 0]), torch.tensor([False, True]),
        ...                   torch.tensor([False, False]), 8)
        tensor([-1.4142, -6.0000])
    """
    diag = (action & 1).bool() if n_actions == 8 else torch.zeros_like(bumped)  # odd headings (actions >= 0)
    r = torch.where(diag, params[:, 2], params[:, 1])
    r = r + params[:, 3] * bumped  # a bool factor promotes to r's dtype (0 or 1: exact)
    return r + params[:, 0] * reached


class Transition(NamedTuple):
    """The outcome of one batched grid step (all [B]).

    ``executed`` is the heading actually moved (after a slip), ``moved`` the Euclidean
    length travelled (0 on a bump), ``terminated`` whether the goal was reached.

    Example:
        >>> t = build_tables(torch.zeros(2, 2, dtype=torch.bool))
        >>> z = torch.zeros(1, dtype=torch.int64)
        >>> out = transition(t, z, z, torch.tensor([7]), torch.tensor([3]), reward_params("octile", 1), None, z, z)
        >>> out.next_cell.item(), out.terminated.item(), out.executed.item()
        (3, True, 7)
    """

    next_cell: torch.Tensor
    reward: torch.Tensor
    terminated: torch.Tensor
    bumped: torch.Tensor
    moved: torch.Tensor
    executed: torch.Tensor


_LANES: dict = {}


def _lanes(device, *lanes: int) -> torch.Tensor:
    """A cached int64 tensor of lanes per device (no host-to-device copy per step)."""
    key = (str(device), lanes)
    t = _LANES.get(key)
    if t is None:
        t = _LANES[key] = torch.tensor([int(x) for x in lanes], dtype=torch.int64, device=device)
    return t


def transition(
    tables: GridTables,
    map_index: torch.Tensor,
    cell: torch.Tensor,
    action: torch.Tensor,
    goal_cell: torch.Tensor,
    reward_params: torch.Tensor,
    slip_prob: "torch.Tensor | None",
    seed: torch.Tensor,
    counter: torch.Tensor,
) -> Transition:
    """The whole environment step: slip, move, reward, termination.

    This is the single implementation of the grid's dynamics; ``GridWorldEnv._step``
    and the fused trainer both call it. ``slip_prob=None`` skips the slip draws (the
    deterministic grid). Slip draws use lanes SLIP and SLIP_DIR at ``counter``.

    Example:
        >>> t = build_tables(torch.zeros(1, 3, dtype=torch.bool))
        >>> z = torch.zeros(1, dtype=torch.int64)
        >>> out = transition(t, z, z, z, torch.tensor([1]), reward_params("octile", 1), None, z, z)
        >>> out.next_cell.item(), out.reward.item(), out.terminated.item()
        (1, -1.0, True)
    """
    executed = action
    if slip_prob is not None:
        u = uniform(seed.unsqueeze(-1), counter.unsqueeze(-1), _lanes(seed.device, Lane.SLIP, Lane.SLIP_DIR))
        executed = slip_actions(action, slip_prob, u[:, 0], u[:, 1], tables.n_actions)
    nxt, bumped, moved = step_cells(tables, map_index, cell, executed)
    reached = nxt == goal_cell
    reward = transition_reward(reward_params, executed, bumped, reached, tables.n_actions)
    return Transition(nxt, reward, reached, bumped, moved, executed)


def truncated(t: torch.Tensor, max_steps: torch.Tensor, terminated: torch.Tensor) -> torch.Tensor:
    """The step cap: an episode that did not reach its goal by ``max_steps`` steps is truncated.

    Example:
        >>> truncated(torch.tensor([3, 3, 2]), torch.tensor([3, 3, 3]), torch.tensor([False, True, False])).tolist()
        [True, False, False]
    """
    return (t >= max_steps) & ~terminated


def draw_cells(candidates: torch.Tensor, seed: torch.Tensor, counter: torch.Tensor) -> torch.Tensor:
    """A random cell per env among the True entries of ``candidates`` [B, S] (lane START).

    Example:
        >>> m = torch.tensor([[False, False, True, False]])
        >>> draw_cells(m, torch.tensor([0]), torch.tensor([0])).item()
        2
    """
    return choose_index(candidates, uniform(seed, counter, Lane.START))

"""Greedy rollouts of learned Q-tables: :func:`greedy_paths` and its :class:`GreedyPaths`.

Example:
    >>> GreedyPaths(torch.tensor([[4, 5]]), torch.tensor([True]), torch.tensor([1]),
    ...             torch.tensor([1.0], dtype=torch.float64)).path(0, width=4)
    [(0, 1), (1, 1)]
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from iql_torch.core.explore import masked_argmax
from iql_torch.core.grid import step_cells

__all__ = ["GreedyPaths", "greedy_paths"]


@dataclass
class GreedyPaths:
    """Greedy rollouts from each env's start (all [B] unless noted).

    Attributes:
        cells: int64 [B, T+1] visited cells, padded with the last cell.
        reached: whether the goal was reached.
        moves: moves taken until the goal (or the first revisit of a cell, or the step cap).
        octile: Euclidean length of those moves.

    Example:
        >>> g = GreedyPaths(torch.tensor([[0, 1, 2, 2]]), torch.tensor([True]), torch.tensor([2]),
        ...                 torch.tensor([2.0], dtype=torch.float64))
        >>> g.path(0, width=3)
        [(0, 0), (1, 0), (2, 0)]
    """

    cells: torch.Tensor
    reached: torch.Tensor
    moves: torch.Tensor
    octile: torch.Tensor

    def path(self, index: int, width: int) -> list[tuple[int, int]]:
        """Env ``index``'s path as (x, y) cells, start to end.

        Example:
            >>> g = GreedyPaths(torch.tensor([[0, 4, 8]]), torch.tensor([True]), torch.tensor([2]),
            ...                 torch.tensor([2.83], dtype=torch.float64))
            >>> g.path(0, width=4)
            [(0, 0), (0, 1), (0, 2)]
        """
        n = int(self.moves[index])
        return [(int(c) % width, int(c) // width) for c in self.cells[index, : n + 1]]


def greedy_paths(q: torch.Tensor, problem, start_cell: torch.Tensor | None = None, max_steps: int | None = None) -> GreedyPaths:
    """Follow the greedy (legal, lowest-index tie-break) policy of each env's Q-table, all envs at once.

    The greedy moves are deterministic, so a rollout that comes back to a cell it has
    visited loops forever: each env stops at the goal, at its first revisit, or at its step
    cap ``min(problem.max_steps, max_steps, S)``, whichever comes first, and the loop ends
    when every env has stopped. The cost is one batched step per move of the longest
    rollout (not S steps), and the memory ``B * S`` bits of visited cells plus the path.

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(1, 4, dtype=torch.bool), starts=[(0, 0), (1, 0)], goals=(3, 0))
        >>> q = torch.zeros(2, 4, 8); q[:, :, 0] = 1.0      # always east
        >>> g = greedy_paths(q, p)
        >>> g.reached.tolist(), g.moves.tolist(), g.path(0, 4), g.cells.shape
        ([True, True], [3, 2], [(0, 0), (1, 0), (2, 0), (3, 0)], torch.Size([2, 4]))
        >>> q[:, :, 0] = 0.0; q[:, :, 4] = 1.0                # west, east at the wall: a loop, stopped at once
        >>> g = greedy_paths(q, p)
        >>> g.reached.tolist(), g.moves.tolist(), g.path(1, 4)
        ([False, False], [2, 2], [(1, 0), (0, 0), (1, 0)])
    """
    tables = problem.tables
    cell = (problem.start_cell if start_cell is None else start_cell).clone()
    if bool((cell < 0).any()):
        raise ValueError("greedy_paths needs fixed starts: pass start_cell for random-start problems")
    B, S = cell.shape[0], tables.n_cells
    cap = problem.max_steps.to(cell.device).clamp(max=S if max_steps is None else min(max_steps, S))
    rows = torch.arange(B, device=q.device)
    reached = cell == problem.goal_cell
    moves = torch.zeros_like(cell)
    octile = torch.zeros(cell.shape, dtype=torch.float64, device=cell.device)
    visited = torch.zeros(B, S, dtype=torch.bool, device=cell.device)
    visited[rows, cell] = True
    active = ~reached & (cap > 0)
    cols = [cell]
    while bool(active.any()):
        legal = tables.legal[problem.map_index, cell]
        a = masked_argmax(q[rows, cell], legal)
        nxt, _, moved = step_cells(tables, problem.map_index, cell, a)
        cell = torch.where(active, nxt, cell)
        moves += active.to(moves.dtype)
        octile += torch.where(active, moved.to(torch.float64), 0.0)
        reached |= active & (cell == problem.goal_cell)
        looped = visited[rows, cell]
        visited[rows, cell] = True
        active &= ~reached & ~looped & (moves < cap)
        cols.append(cell)
    return GreedyPaths(torch.stack(cols, 1), reached, moves, octile)

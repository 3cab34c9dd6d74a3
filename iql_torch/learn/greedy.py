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
        moves: moves taken until the goal (or the rollout cap).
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
    """Follow the greedy (legal, lowest-index tie-break) policy of each env's Q-table.

    A deterministic policy on a finite grid that has not reached the goal after S steps
    loops forever, so the rollout is capped at ``min(max_steps, S)`` moves.

    Example:
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
        >>> q = torch.zeros(1, 3, 8); q[0, :, 0] = 1.0      # always east
        >>> g = greedy_paths(q, p)
        >>> g.reached.tolist(), g.moves.tolist(), g.path(0, 3)
        ([True], [2], [(0, 0), (1, 0), (2, 0)])
    """
    tables = problem.tables
    cell = (problem.start_cell if start_cell is None else start_cell).clone()
    if bool((cell < 0).any()):
        raise ValueError("greedy_paths needs fixed starts: pass start_cell for random-start problems")
    cap = tables.n_cells if max_steps is None else min(max_steps, tables.n_cells)
    rows = torch.arange(q.shape[0], device=q.device)
    reached = cell == problem.goal_cell
    moves = torch.zeros_like(cell)
    octile = torch.zeros(cell.shape, dtype=torch.float64, device=cell.device)
    cells = torch.empty(cell.shape[0], cap + 1, dtype=cell.dtype, device=cell.device)  # filled column by column
    cells[:, 0] = cell
    n = 1
    for _ in range(cap):
        if bool(reached.all()):
            break
        legal = tables.legal[problem.map_index, cell]
        a = masked_argmax(q[rows, cell], legal)
        nxt, _, moved = step_cells(tables, problem.map_index, cell, a)
        go = ~reached
        cell = torch.where(go, nxt, cell)
        moves += go.to(moves.dtype)
        octile += torch.where(go, moved.to(torch.float64), 0.0)
        reached |= cell == problem.goal_cell
        cells[:, n] = cell
        n += 1
    return GreedyPaths(cells if n == cap + 1 else cells[:, :n].clone(), reached, moves, octile)

"""What a learner knows, as arrays over the map: action values, state values, greedy actions.

A *value source* is anything that maps observations to action values:

* a Q-table tensor ``[S, A]`` (one env) or ``[B, S, A]`` (a batch);
* an object with a ``q`` tensor attribute (a :class:`~iql_torch.train.TrainResult`, a
  :class:`~iql_torch.train.TorchLoop`, a :class:`~iql_torch.train.NativeLoop`);
* a callable ``f(cells) -> action values``: it gets int64 ``cells [B, S]`` (every flat
  cell ``row * width + col`` of the map, for each env of the problem) and returns
  ``[B, S, A]`` (a neural Q-network, a TorchRL module behind a one-line adapter, see the
  recipes).

Example:
    >>> import torch
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.tensor([[False, False, True]]), starts=(0, 0), goals=(1, 0))
    >>> q = torch.zeros(3, 8); q[0, 4] = 5.0    # west out of the map: illegal, ignored
    >>> state_values(q, p)[0].tolist(), greedy_actions(q, p)[0].tolist()
    ([[0.0, 0.0, nan]], [[0, -1, -1]])
"""

from __future__ import annotations

import torch

from iql_torch.core.explore import masked_argmax
from iql_torch.world import GridProblem

__all__ = ["action_values", "state_values", "greedy_actions", "env_list"]


def _check_problem(problem) -> GridProblem:
    if not isinstance(problem, GridProblem):
        raise TypeError(f"problem must be a GridProblem, got {type(problem).__name__}")
    return problem


def action_values(source, problem: GridProblem) -> torch.Tensor:
    """The source's action values as float ``[B, S, A]`` on the CPU (B: the problem's batch).

    A one-env table ``[S, A]`` is broadcast to every env of the problem; a batch must have
    the problem's batch size. ValueError names a shape that does not fit.

    Example:
        >>> import torch
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(1, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 0), batch_size=2)
        >>> action_values(lambda cells: torch.ones(*cells.shape, 8) * cells[..., None], p)[1, :, 0].tolist()
        [0.0, 1.0]
        >>> action_values(torch.zeros(2, 4), p)
        Traceback (most recent call last):
        ...
        ValueError: action values: expected [S, A] or [B, S, A] with S = 2 cells and A = 8 actions, got (2, 4)
    """
    problem = _check_problem(problem)
    b, s, a = problem.batch, problem.n_cells, problem.n_actions
    q = getattr(source, "q", source)
    if not isinstance(q, torch.Tensor):
        if not callable(q):
            raise TypeError(f"a value source is a Q-table tensor, an object with a .q tensor or a callable "
                            f"cells -> action values; got {type(source).__name__}")
        cells = torch.arange(s, device=problem.device).expand(b, s)
        with torch.no_grad():
            q = q(cells)
        q = getattr(q, "get", lambda k, d=None: d)("action_value", q)  # a TensorDict back: its action_value
        if not isinstance(q, torch.Tensor):
            raise TypeError(f"the value callable returned {type(q).__name__}, not a tensor [B, S, A]")
    q = q.detach().to("cpu", torch.float32)
    shape = tuple(q.shape)
    if q.dim() == 2:
        q = q.unsqueeze(0).expand(b, -1, -1)
    if q.dim() != 3 or tuple(q.shape[1:]) != (s, a):
        raise ValueError(f"action values: expected [S, A] or [B, S, A] with S = {s} cells and A = {a} actions, "
                         f"got {shape}")
    if q.shape[0] != b:
        raise ValueError(f"action values: a batch of {q.shape[0]} tables for a problem of {b} envs")
    return q


def _legal(problem: GridProblem) -> torch.Tensor:
    """bool [B, S, A]: each env's legal moves."""
    return problem.tables.legal[problem.map_index].cpu()


def state_values(source, problem: GridProblem) -> torch.Tensor:
    """``V(s) = max over the LEGAL actions of Q(s, .)`` as float ``[B, H, W]``, NaN on blocked cells.

    (With an optimistic Q0 the never-tried illegal moves keep Q0; they are not values of
    the state.) A free cell without a legal move gets its plain maximum.

    Example:
        >>> import torch
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(1, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 0))
        >>> q = torch.full((2, 8), -3.0); q[0, 0] = -1.0; q[0, 2] = 9.0   # north is off the map
        >>> state_values(q, p).tolist()
        [[[-1.0, -3.0]]]
    """
    q = action_values(source, problem)
    legal = _legal(problem)
    any_legal = legal.any(-1, keepdim=True)
    v = q.masked_fill(~(legal | ~any_legal), float("-inf")).amax(-1)
    free = problem.tables.free[problem.map_index].cpu()
    v = torch.where(free, v, float("nan"))
    return v.view(problem.batch, problem.height, problem.width)


def greedy_actions(source, problem: GridProblem) -> torch.Tensor:
    """The greedy action of every cell, int64 ``[B, H, W]``: the masked argmax over legal
    moves, lowest index on ties (:func:`~iql_torch.core.explore.masked_argmax`, the rule
    the learners act by); -1 on blocked cells, at the (fixed) goal and where no move is legal.

    Headings are numbered counter-clockwise from east (8 actions: 0 E, 1 NE, 2 N, ... 7 SE).

    Example:
        >>> import torch
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
        >>> q = torch.zeros(4, 8); q[:, 6] = 1.0; q[:, 7] = 1.0      # S and SE tie: S (6) wins
        >>> greedy_actions(q, p)[0].tolist()
        [[6, 6], [0, -1]]
    """
    q = action_values(source, problem)
    legal = _legal(problem)
    a = masked_argmax(q, legal)
    ok = legal.any(-1)
    goal = problem.goal_cell.cpu()
    fixed = goal >= 0  # a goal drawn per episode (-1) has no fixed cell
    ok[torch.arange(problem.batch)[fixed], goal[fixed]] = False
    return torch.where(ok, a, -1).view(problem.batch, problem.height, problem.width)


def env_list(envs, batch: int) -> list[int]:
    """``envs`` (an int, a sequence of ints or None for env 0) as a checked list of env indices.

    Example:
        >>> env_list(None, 3), env_list(2, 3), env_list([0, 2], 3)
        ([0], [2], [0, 2])
        >>> env_list([3], 3)
        Traceback (most recent call last):
        ...
        ValueError: envs: env 3 is outside the batch of 3 envs (0..2)
    """
    if envs is None:
        envs = [0]
    elif isinstance(envs, int) and not isinstance(envs, bool):
        envs = [envs]
    out = []
    for e in envs:
        if isinstance(e, bool) or not isinstance(e, int):
            raise TypeError(f"envs: an env index must be an int, got {e!r}")
        if not 0 <= e < batch:
            raise ValueError(f"envs: env {e} is outside the batch of {batch} envs (0..{batch - 1})")
        out.append(e)
    if not out:
        raise ValueError("envs: give at least one env")
    return out

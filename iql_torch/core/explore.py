"""Exploration: epsilon schedules, the heuristic rule set and action selection.

One function, :func:`select_actions`, chooses every action in the library (TorchRL
modules and the fused trainer alike). Its randomness comes in as uniform numbers drawn
by :mod:`iql_torch.core.rng`, so it is itself a pure function.

Staged exploration (the paper's Alg. 1) and the reconstructed heuristic rules a)-d) are laid
out in docs/reproduction.md. A rule is any callable of a :class:`HeuristicContext` returning
a bool mask [B, A]; the built-in ones are frozen dataclasses (:class:`TowardGoal`,
:class:`KeepHeading`), so a rule set (:class:`HeuristicRules`) compares, hashes and pickles.

Example:
    >>> import torch
    >>> ctx = HeuristicContext(row=torch.tensor([2]), col=torch.tensor([2]),
    ...     goal_row=torch.tensor([0]), goal_col=torch.tensor([4]),
    ...     prev_action=torch.tensor([0]), legal=torch.ones(1, 8, dtype=torch.bool), n_actions=8)
    >>> HeuristicRules.default()(ctx).nonzero()[:, 1].tolist()   # goal is to the NE
    [1]
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch

from .choices import Schedule
from .grid import circular_distance
from .rng import choose_index

__all__ = [
    "schedule_tensor",
    "schedule_value",
    "epsilon_at",
    "HeuristicContext",
    "HeuristicRules",
    "HeuristicTable",
    "GoalHeadings",
    "goal_heading",
    "TowardGoal",
    "KeepHeading",
    "masked_argmax",
    "select_actions",
    "REPEAT_LIMIT",
]

#: Alg. 1: a state repeated fewer than this many times gets a heuristic random action.
REPEAT_LIMIT = 3

def schedule_tensor(schedule: Schedule) -> torch.Tensor:
    """float32 [4]: a :class:`~iql_torch.core.choices.Schedule` as (kind code, eps0, eps_min, decay).

    Example:
        >>> schedule_tensor(Schedule("inverse", eps0=1.0)).tolist()
        [3.0, 1.0, 0.009999999776482582, 0.9950000047683716]
    """
    return torch.tensor(schedule.as_row(), dtype=torch.float32)


def schedule_value(schedule: Schedule, episode: int) -> float:
    """Epsilon of ``schedule`` in episode ``episode`` (1-based), as a float.

    Example:
        >>> schedule_value(Schedule("inverse", eps0=1.0), 4)
        0.25
        >>> schedule_value(Schedule("multiplicative", eps0=1.0, eps_min=0.01, decay=0.995), 1)
        1.0
    """
    return float(epsilon_at(schedule_tensor(schedule).unsqueeze(0), torch.tensor([episode]))[0])


def epsilon_at(params: torch.Tensor, episode: torch.Tensor) -> torch.Tensor:
    """Per-env epsilon for episode index ``episode`` (1-based) from [B, 4] schedule params.

    Computed in float64 and returned as float32.

    Example:
        >>> p = torch.stack([schedule_tensor(Schedule("inverse")), schedule_tensor(Schedule("constant", eps0=0.1))])
        >>> epsilon_at(p, torch.tensor([2, 2])).tolist()
        [0.5, 0.10000000149011612]
    """
    p = params.to(torch.float64)
    kind, eps0, eps_min, decay = p.unbind(-1)
    i = episode.to(torch.float64).clamp_min(1.0)
    lin = eps0 - (eps0 - eps_min) * ((i - 1.0) / decay.clamp_min(1.0)).clamp_max(1.0)
    mult = eps0 * torch.pow(decay, i - 1.0)
    inv = eps0 / i
    eps = torch.where(kind == 0, eps0, torch.where(kind == 1, lin, torch.where(kind == 2, mult, inv)))
    eps = torch.where(kind == 0, eps, torch.maximum(eps, eps_min))
    return eps.to(torch.float32)


class HeuristicContext(NamedTuple):
    """What a heuristic rule may look at, all batched over envs (int64 [B] unless noted).

    ``legal`` is the bool [B, A] mask of legal moves; ``prev_action`` the previous
    heading in this episode (at an episode's start, the goal heading).

    Example:
        >>> ctx = HeuristicContext(torch.tensor([3]), torch.tensor([0]), torch.tensor([3]), torch.tensor([5]),
        ...                        torch.tensor([0]), torch.ones(1, 8, dtype=torch.bool), 8)
        >>> TowardGoal(0)(ctx).nonzero()[:, 1].tolist()      # the goal is due east
        [0]
    """

    row: torch.Tensor
    col: torch.Tensor
    goal_row: torch.Tensor
    goal_col: torch.Tensor
    prev_action: torch.Tensor
    legal: torch.Tensor
    n_actions: int


def goal_heading(row, col, goal_row, goal_col, n_actions: int) -> torch.Tensor:
    """The heading (0 .. A-1) pointing most directly from (row, col) at the goal.

    Angles are measured counter-clockwise from east with north = row - 1 and rounded to
    the nearest heading.

    Example:
        >>> goal_heading(torch.tensor([5, 5]), torch.tensor([5, 5]), torch.tensor([0, 9]),
        ...              torch.tensor([5, 9]), 8).tolist()   # north, then south-east
        [2, 7]
    """
    dy = (row - goal_row).to(torch.float64)  # up is positive
    dx = (goal_col - col).to(torch.float64)
    ang = torch.atan2(dy, dx)
    k = torch.round(ang / (2 * math.pi / n_actions)).long()
    return k % n_actions


def _rule_name(rule) -> str:
    """A rule's name for messages: a function's ``__name__``, else its ``repr``."""
    return getattr(rule, "__name__", None) or repr(rule)


def _non_negative_int(name: str, value) -> int:
    if isinstance(value, bool):
        raise TypeError(f"{name} must be an int, got {value!r}")
    try:
        value = operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an int, got {value!r}") from None
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value}")
    return value


@dataclass(frozen=True)
class TowardGoal:
    """Rule: the headings exactly ``offset`` steps from the goal heading a_g.

    ``TowardGoal(0)`` is rule a) (a_g itself), ``TowardGoal(1)`` rule b) (a_g - 1 or
    a_g + 1), ``TowardGoal(2)`` rule c). Calling it on a :class:`HeuristicContext` gives
    the bool [B, A] mask of those headings (legal or not; :class:`HeuristicRules`
    intersects with the legal moves). A frozen dataclass: comparable, hashable and
    picklable, and the native trainer reads its ``offset``.

    Example:
        >>> ctx = HeuristicContext(torch.tensor([0]), torch.tensor([0]), torch.tensor([0]),
        ...     torch.tensor([3]), torch.tensor([0]), torch.ones(1, 8, dtype=torch.bool), 8)
        >>> TowardGoal(1)(ctx).nonzero()[:, 1].tolist()      # the goal is due east
        [1, 7]
        >>> TowardGoal(1)
        TowardGoal(offset=1)
    """

    offset: int

    #: looks only at the goal heading (lets :class:`HeuristicTable` tabulate it)
    heading_only: ClassVar[bool] = True

    def __post_init__(self):
        object.__setattr__(self, "offset", _non_negative_int("TowardGoal.offset", self.offset))

    def __call__(self, ctx: HeuristicContext) -> torch.Tensor:
        a_g = goal_heading(ctx.row, ctx.col, ctx.goal_row, ctx.goal_col, ctx.n_actions)
        a = torch.arange(ctx.n_actions, device=ctx.legal.device)
        return circular_distance(a.unsqueeze(0), a_g.unsqueeze(-1), ctx.n_actions) == self.offset


@dataclass(frozen=True)
class KeepHeading:
    """Rule d): the headings within ``spread`` of the previous one (a-1 / a / a+1).

    A frozen dataclass like :class:`TowardGoal`; the native trainer reads its ``spread``.

    Example:
        >>> ctx = HeuristicContext(torch.tensor([0]), torch.tensor([0]), torch.tensor([0]),
        ...     torch.tensor([3]), torch.tensor([0]), torch.ones(1, 8, dtype=torch.bool), 8)
        >>> KeepHeading()(ctx).nonzero()[:, 1].tolist()     # previous heading: east
        [0, 1, 7]
        >>> KeepHeading(0) == KeepHeading(spread=0), KeepHeading(0)
        (True, KeepHeading(spread=0))
    """

    spread: int = 1

    #: looks only at the previous heading (lets :class:`HeuristicTable` tabulate it)
    heading_only: ClassVar[bool] = True

    def __post_init__(self):
        object.__setattr__(self, "spread", _non_negative_int("KeepHeading.spread", self.spread))

    def __call__(self, ctx: HeuristicContext) -> torch.Tensor:
        a = torch.arange(ctx.n_actions, device=ctx.legal.device)
        return circular_distance(a.unsqueeze(0), ctx.prev_action.unsqueeze(-1), ctx.n_actions) <= self.spread


@dataclass(frozen=True)
class HeuristicRules:
    """An ordered, pluggable rule set: the first rule offering a legal move decides.

    ``rules`` is any sequence of callables ``HeuristicContext -> bool [B, A]`` (kept as a
    tuple): :class:`TowardGoal` and :class:`KeepHeading` objects, or your own functions.
    Calling the set returns the bool [B, A] candidate mask (a subset of ``ctx.legal``; all
    legal moves where no rule applies). The random choice among candidates is made by
    :func:`select_actions`. A frozen dataclass: comparable, hashable and picklable when
    its rules are (the built-in rules always are; so is a module-level function).

    Example:
        >>> rules = HeuristicRules([KeepHeading(0)])            # always keep heading
        >>> legal = torch.tensor([[False] + [True] * 7])        # east is blocked
        >>> ctx = HeuristicContext(torch.tensor([1]), torch.tensor([1]), torch.tensor([1]),
        ...     torch.tensor([3]), torch.tensor([0]), legal, 8)
        >>> rules(ctx).sum().item()                              # falls back to all legal
        7
        >>> rules
        HeuristicRules(rules=(KeepHeading(spread=0),))
    """

    rules: tuple

    def __post_init__(self):
        rules = tuple(self.rules)
        if not all(callable(r) for r in rules):
            raise TypeError("every heuristic rule must be callable(HeuristicContext) -> bool [B, A]")
        object.__setattr__(self, "rules", rules)

    @classmethod
    def default(cls) -> "HeuristicRules":
        """Our reconstruction of the paper's rules a)-d) (docs/reproduction.md).

        Example:
            >>> HeuristicRules.default().rules
            (TowardGoal(offset=0), TowardGoal(offset=1), TowardGoal(offset=2), KeepHeading(spread=1))
        """
        return cls((TowardGoal(0), TowardGoal(1), TowardGoal(2), KeepHeading(1)))

    def __call__(self, ctx: HeuristicContext) -> torch.Tensor:
        legal = ctx.legal
        out = torch.zeros_like(legal)
        found = torch.zeros(legal.shape[:-1], dtype=torch.bool, device=legal.device)
        for rule in self.rules:
            m = rule(ctx)
            if m.shape != legal.shape or m.dtype != torch.bool:
                raise ValueError(
                    f"heuristic rule {_rule_name(rule)!r} returned {m.dtype} {tuple(m.shape)}, "
                    f"expected bool {tuple(legal.shape)}"
                )
            m = m & legal & ~found.unsqueeze(-1)
            out |= m
            found |= m.any(-1)
        return torch.where(found.unsqueeze(-1), out, legal)

    @property
    def heading_only(self) -> bool:
        """Whether every rule looks only at the goal heading, the previous heading and the
        legal moves (:class:`TowardGoal` and :class:`KeepHeading`, or any rule with a true
        ``heading_only`` attribute), so that the set can be tabulated (:class:`HeuristicTable`).

        Example:
            >>> HeuristicRules.default().heading_only, HeuristicRules([lambda ctx: ctx.legal]).heading_only
            (True, False)
        """
        return all(getattr(r, "heading_only", False) for r in self.rules)


class GoalHeadings:
    """:func:`goal_heading` from each cell to each env's fixed goal, by lookup.

    The heading depends only on the offset from the cell to the goal, so one table over
    the (2H - 1) * (2W - 1) offsets, filled by :func:`goal_heading` itself, serves every
    env: a call is two gathers and an add instead of a float64 ``atan2``.

    Example:
        >>> g = GoalHeadings(8, height=5, width=5, goal_cell=torch.tensor([4, 20]))
        >>> cell = torch.tensor([20, 4])
        >>> g(cell).tolist() == goal_heading(cell // 5, cell % 5, torch.tensor([0, 4]), torch.tensor([4, 0]), 8).tolist()
        True
    """

    def __init__(self, n_actions: int, height: int, width: int, goal_cell: torch.Tensor):
        dev = goal_cell.device
        rows, cols = 2 * height - 1, 2 * width - 1
        off_r = torch.arange(-(height - 1), height).view(-1, 1).expand(rows, cols)  # row - goal_row
        off_c = torch.arange(-(width - 1), width).view(1, -1).expand(rows, cols)  # goal_col - col
        z = torch.zeros_like(off_r)
        self.table = goal_heading(off_r, z, z, off_c, n_actions).flatten().to(dev)
        cells = torch.arange(height * width, device=dev)
        self.cell_key = torch.div(cells, width, rounding_mode="floor") * cols - cells % width
        gr, gc = torch.div(goal_cell, width, rounding_mode="floor"), goal_cell % width
        self.goal_key = ((height - 1 - gr) * cols + gc + (width - 1)).to(torch.int64)

    def __call__(self, cell: torch.Tensor) -> torch.Tensor:
        """int64 [B]: the goal heading at each env's ``cell``."""
        return self.table[self.cell_key[cell] + self.goal_key]


class HeuristicTable:
    """A :class:`HeuristicRules` set as two lookup tables, for the fused trainer.

    For rule sets that look only at the goal heading, the previous heading and the legal
    moves (:attr:`HeuristicRules.heading_only`), the candidate set is a function of
    ``(goal heading, previous heading, legal set)``: 8 * 8 * 256 entries, tabulated once by
    calling the rules themselves; the goal heading comes from :class:`GoalHeadings`. A
    step then costs a few gathers instead of the rules' [B, A] tensor work, with exactly
    the same candidate sets.

    Use :meth:`build`, which returns None for rule sets it cannot tabulate.

    Example:
        >>> import torch
        >>> from iql_torch.core.bits import pack, unpack
        >>> t = HeuristicTable.build(HeuristicRules.default(), 8, height=5, width=5, goal_cell=torch.tensor([4]))
        >>> legal = torch.ones(1, 8, dtype=torch.bool)
        >>> unpack(t(torch.tensor([20]), torch.tensor([0]), pack(legal)), 8).nonzero()[:, 1].tolist()  # goal NE
        [1]
    """

    def __init__(self, table: torch.Tensor, headings: GoalHeadings, n_actions: int):
        self.table, self.headings, self.n_actions = table, headings, n_actions

    @classmethod
    def build(cls, rules: "HeuristicRules", n_actions: int, height: int, width: int,
              goal_cell: torch.Tensor, headings: GoalHeadings | None = None) -> "HeuristicTable | None":
        """Tables for ``rules`` on an H x W grid with per-env goals ``goal_cell`` [B] (None if
        the rules are not :attr:`~HeuristicRules.heading_only` or there are more than 8 actions)."""
        from .bits import MAX_ACTIONS, pack, unpack
        from .grid import action_deltas

        if not isinstance(rules, HeuristicRules) or not rules.heading_only or n_actions > MAX_ACTIONS:
            return None
        a = n_actions
        # every (goal heading g, previous heading p, legal set l): a cell two steps from the goal along g
        dr, dc = action_deltas(a)
        g, p, legal = torch.meshgrid(torch.arange(a), torch.arange(a), torch.arange(256), indexing="ij")
        g, p, legal = g.flatten(), p.flatten(), legal.flatten()
        row = torch.full_like(g, 2)
        col = torch.full_like(g, 2)
        ctx = HeuristicContext(row, col, row + 2 * dr[g], col + 2 * dc[g], p, unpack(legal, a), a)
        if not torch.equal(goal_heading(ctx.row, ctx.col, ctx.goal_row, ctx.goal_col, a), g):
            raise AssertionError("synthetic goal headings do not round-trip")  # pragma: no cover
        table = pack(rules(ctx)).to(goal_cell.device)
        if headings is None:
            headings = GoalHeadings(a, height, width, goal_cell)
        return cls(table, headings, a)

    def __call__(self, cell: torch.Tensor, prev_action: torch.Tensor, legal_bits: torch.Tensor) -> torch.Tensor:
        """uint8 [B] candidate sets: exactly ``pack(rules(ctx))`` for these cells."""
        key = (self.headings(cell) * self.n_actions + prev_action) * 256 + legal_bits.to(torch.int64)
        return self.table[key]


def masked_argmax(q: torch.Tensor, legal: torch.Tensor) -> torch.Tensor:
    """Greedy action among legal ones; ties go to the lowest action index.

    Rows with no legal action fall back to the unmasked argmax.

    Example:
        >>> masked_argmax(torch.tensor([[1.0, 3.0, 3.0]]), torch.tensor([[True, True, True]])).item()
        1
        >>> masked_argmax(torch.tensor([[1.0, 3.0, 3.0]]), torch.tensor([[True, False, False]])).item()
        0
    """
    any_legal = legal.any(-1, keepdim=True)
    m = legal | ~any_legal
    return q.masked_fill(~m, float("-inf")).argmax(-1)


def select_actions(
    q: torch.Tensor,
    legal: torch.Tensor,
    eps: torch.Tensor,
    u_explore: torch.Tensor,
    u_choice: torch.Tensor,
    heuristic: torch.Tensor | None = None,
    use_heuristic: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Epsilon-greedy selection with optional heuristic random actions (Alg. 1).

    Args:
        q: action values [B, A].
        legal: bool [B, A]; greedy and random actions are drawn among legal moves.
        eps: float [B], per-env epsilon.
        u_explore, u_choice: float [B] uniforms (lanes EXPLORE and CHOICE).
        heuristic: bool [B, A] heuristic candidates (from :class:`HeuristicRules`).
        use_heuristic: bool [B], where a random action is drawn from ``heuristic``
            instead of all legal moves (IQL envs whose state was repeated < 3 times).

    Returns:
        ``(action, explored)``: int64 [B] actions and bool [B] whether they were random.

    Example:
        >>> q = torch.tensor([[0.0, 1.0, 0.0, 0.0]]); legal = torch.ones(1, 4, dtype=torch.bool)
        >>> select_actions(q, legal, torch.tensor([0.1]), torch.tensor([0.5]), torch.tensor([0.0]))[0].item()
        1
        >>> select_actions(q, legal, torch.tensor([0.9]), torch.tensor([0.5]), torch.tensor([0.0]))[0].item()
        0
    """
    greedy = masked_argmax(q, legal)
    explored = u_explore < eps
    cand = legal
    if heuristic is not None:
        if use_heuristic is None:
            cand = heuristic
        else:
            cand = torch.where(use_heuristic.unsqueeze(-1), heuristic, legal)
    cand = cand | ~cand.any(-1, keepdim=True)  # never an empty candidate set
    random_action = choose_index(cand, u_choice)
    return torch.where(explored, random_action, greedy), explored

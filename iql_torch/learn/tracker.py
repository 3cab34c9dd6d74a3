"""The episode tracker: per-env visit counts, path identity, the stop rule and metrics.

Example:
    >>> tr = EpisodeTracker(2, n_cells=4, width=2, n_actions=8, max_episodes=3, repeat=1)
    >>> tr.episode.tolist(), tr.converged.tolist()
    ([1, 1], [False, False])
"""

from __future__ import annotations

import torch

from iql_torch.core.explore import GoalHeadings, goal_heading
from iql_torch.core.inplace import put_
from iql_torch.core.tracking import PathHash, Streak, count_visit

__all__ = ["EpisodeTracker", "HISTORY_CHUNK", "MemoryLimitError"]


class MemoryLimitError(ValueError, MemoryError):
    """A run would need more memory than there is (the message names the options that drive it).

    A MemoryError, and a ValueError: a usage error the command line reports in one line.

    Example:
        >>> issubclass(MemoryLimitError, MemoryError) and issubclass(MemoryLimitError, ValueError)
        True
    """

HISTORY_CHUNK = 64
"""Episodes of history a tracker stores at first (its storage then doubles as episodes run)."""


class EpisodeTracker:
    """Per-env episode bookkeeping and metrics: visits, path identity, the stop rule.

    State (all [B] unless noted): ``episode`` (1-based index of the current episode),
    ``visits`` [B, S] (this episode; int16 when ``max_visits`` fits, else int32; None
    with ``count_visits=False``), ``visits_here`` (visits to the current cell, int64),
    ``prev_action``, ``moves`` and ``octile``
    (this episode's steps and Euclidean length), ``converged``, ``converged_episode``
    (-1 if never), ``finished`` (stopped learning: converged with ``stop_on_converge``,
    or out of episodes), ``last_moves`` / ``last_octile`` (the last successful path),
    ``successes``; and, if ``history`` is on, ``steps_history`` int32 [B, H] and
    ``success_history`` bool [B, H]: the first H episodes, where the storage H grows
    with the episodes run (from :data:`HISTORY_CHUNK`, doubling, up to E), so a huge
    budget with an early stop costs little. Where the tracker may not read the host
    (``host_sync`` False: captured blocks, accelerators) it holds all E at once.

    ``max_episodes`` (the episode budget) and ``repeat`` (the stop rule: the same path to
    the goal ``repeat`` times in a row) are training settings, with their defaults in
    ``iql_torch.train.TrainSettings``; here they must be given.
    ``count_visits=False`` skips the visit counts (a batch without heuristic
    exploration never reads them): ``visits`` is None and ``visits_here`` stays 0.
    ``max_visits`` bounds a count (the step cap + 1) so that the counts can be int16.
    ``headings`` (:class:`~iql_torch.core.explore.GoalHeadings` for the envs' fixed
    goals) looks the start headings up instead of computing them.
    ``max_env_steps`` (None: none) is a per-env budget of steps over all episodes: the
    step that spends it truncates its episode (:meth:`spends_budget`, for the driver's
    truncation) and :meth:`end` then finishes the env, as out of episodes.

    Example:
        >>> tr = EpisodeTracker(1, n_cells=3, width=3, n_actions=8, max_episodes=5, repeat=2)
        >>> m = torch.tensor([True])
        >>> for _ in range(2):
        ...     tr.start(m, torch.tensor([0]), torch.tensor([2]))
        ...     tr.step(m, torch.tensor([0]), torch.tensor([1]), torch.tensor([1.0]))
        ...     tr.step(m, torch.tensor([0]), torch.tensor([2]), torch.tensor([1.0]))
        ...     _ = tr.end(m, torch.tensor([True]))
        >>> tr.converged_episode.tolist(), tr.finished.tolist(), tr.last_moves.tolist()
        ([2], [True], [2])
    """

    def __init__(
        self,
        batch: int,
        n_cells: int,
        width: int,
        n_actions: int,
        max_episodes: int,
        repeat: int,
        stop_on_converge: bool = True,
        history: bool = True,
        device=None,
        count_visits: bool = True,
        max_visits: int | None = None,
        headings: GoalHeadings | None = None,
        max_env_steps: int | None = None,
    ):
        if max_episodes < 1 or repeat < 1:
            raise ValueError(f"max_episodes and repeat must be >= 1, got {max_episodes}, {repeat}")
        if max_env_steps is not None and max_env_steps < 1:
            raise ValueError(f"max_env_steps must be None or >= 1, got {max_env_steps}")
        self.max_env_steps = max_env_steps
        self.width, self.n_actions = width, n_actions
        self.max_episodes, self.repeat, self.stop_on_converge = max_episodes, repeat, stop_on_converge
        i64 = lambda: torch.zeros(batch, dtype=torch.int64, device=device)  # noqa: E731
        self.episode = i64() + 1
        small = max_visits is not None and max_visits <= torch.iinfo(torch.int16).max
        vdt = torch.int16 if small else torch.int32
        self.visits = torch.zeros(batch, n_cells, dtype=vdt, device=device) if count_visits else None
        self._base = torch.arange(batch, device=device) * n_cells  # row offsets into visits.view(-1)
        self._headings = headings
        self.visits_here = i64()
        self.prev_action = i64()
        self.moves = i64()
        self.octile = torch.zeros(batch, dtype=torch.float64, device=device)
        self.path = PathHash.empty(batch, device)
        self.streak = Streak.empty(batch, device)
        self.converged = torch.zeros(batch, dtype=torch.bool, device=device)
        self.finished = torch.zeros(batch, dtype=torch.bool, device=device)
        self.converged_episode = i64() - 1
        self.last_moves = i64() - 1
        self.last_octile = torch.full((batch,), float("nan"), dtype=torch.float64, device=device)
        self.successes = i64()
        self.total_steps = i64()
        self.history = history
        if history:
            h = min(max_episodes, HISTORY_CHUNK)
            self.steps_history = torch.zeros(batch, h, dtype=torch.int32, device=device)
            self.success_history = torch.zeros(batch, h, dtype=torch.bool, device=device)
        # may start() read a mask on the host? True on the CPU (cheap there); the fused trainer
        # sets it False where a step must never wait for the host (captured blocks, accelerators)
        self.host_sync = torch.device(device or "cpu").type == "cpu"

    @property
    def host_sync(self) -> bool:
        """May the tracker read a mask on the host (a sync)? Set False, it first stores the whole history."""
        return self._host_sync

    @host_sync.setter
    def host_sync(self, value: bool) -> None:
        self._host_sync = bool(value)
        if not value and self.history:
            self.set_history_capacity(self.max_episodes)

    @property
    def history_capacity(self) -> int:
        """Episodes the history storage holds now (0 without history)."""
        return self.steps_history.shape[1] if self.history else 0

    def set_history_capacity(self, n: int) -> None:
        """Store the first ``n`` episodes' history (``n`` <= E; at least the episodes run): kept, zeros after.

        Example:
            >>> tr = EpisodeTracker(1, n_cells=2, width=2, n_actions=4, max_episodes=500, repeat=1)
            >>> tr.history_capacity, (tr.set_history_capacity(200), tr.history_capacity)[1]
            (64, 200)
        """
        if not self.history or n == self.history_capacity:
            return
        if not 1 <= n <= self.max_episodes:
            raise ValueError(f"history capacity must lie in 1..{self.max_episodes}, got {n}")
        b, old = self.steps_history.shape
        keep = min(old, n)
        try:
            steps = torch.zeros(b, n, dtype=torch.int32, device=self.steps_history.device)
            succ = torch.zeros(b, n, dtype=torch.bool, device=self.steps_history.device)
        except RuntimeError as e:  # the allocator's "can't allocate"
            raise MemoryLimitError(f"the per-episode history of {b} runs x {n} episodes ({b * n * 5 / 1e9:.2f} GB) does "
                              f"not fit in memory: lower --episodes or --seeds ({str(e).splitlines()[0]})") from None
        steps[:, :keep] = self.steps_history[:, :keep]
        succ[:, :keep] = self.success_history[:, :keep]
        self.steps_history, self.success_history = steps, succ

    def start(self, mask: torch.Tensor, cell: torch.Tensor, goal_cell: torch.Tensor) -> None:
        """Begin an episode at ``cell`` for the envs where ``mask`` is True.

        Counts the visit to ``cell`` and sets the previous heading to the goal heading.

        Example:
            >>> tr = EpisodeTracker(2, n_cells=9, width=3, n_actions=8, max_episodes=3, repeat=1)
            >>> tr.start(torch.tensor([True, True]), torch.tensor([0, 6]), torch.tensor([2, 0]))
            >>> tr.prev_action.tolist(), tr.visits_here.tolist()      # east, north
            ([0, 2], [1, 1])
        """
        if self.visits is not None:
            if self.host_sync:  # touch only the rows that start (a host sync)
                rows = mask.nonzero().flatten()
                self.visits.index_fill_(0, rows, 0)
                self.visits.view(-1)[self._base[rows] + cell[rows]] = 1  # = count_visit on cleared rows
            else:
                self.visits.masked_fill_(mask.unsqueeze(-1), 0)
                count_visit(self.visits, mask, cell, self._base)
            self.visits_here.copy_(torch.where(mask, 1, self.visits_here))
        if self._headings is not None:
            a_g = self._headings(cell)
        else:
            w = self.width
            a_g = goal_heading(cell // w, cell % w, goal_cell // w, goal_cell % w, self.n_actions)
        self.prev_action.copy_(torch.where(mask, a_g, self.prev_action))
        self.moves.masked_fill_(mask, 0)
        self.octile.masked_fill_(mask, 0.0)
        self.path.reset(mask, cell)

    def step(self, mask: torch.Tensor, action: torch.Tensor, next_cell: torch.Tensor, moved: torch.Tensor) -> None:
        """Record one step (chosen ``action``, new cell, length moved) for ``mask`` envs.

        Example:
            >>> tr = EpisodeTracker(1, n_cells=4, width=2, n_actions=8, max_episodes=3, repeat=1)
            >>> m = torch.tensor([True])
            >>> tr.start(m, torch.tensor([0]), torch.tensor([3]))
            >>> tr.step(m, torch.tensor([7]), torch.tensor([3]), torch.tensor([2 ** 0.5]))
            >>> tr.moves.tolist(), tr.prev_action.tolist(), round(tr.octile.item(), 4)
            ([1], [7], 1.4142)
        """
        self.prev_action.copy_(torch.where(mask, action, self.prev_action))
        if self.visits is not None:
            count = count_visit(self.visits, mask, next_cell, self._base)
            self.visits_here.copy_(torch.where(mask, count.to(torch.int64), self.visits_here))
        self.path.push(mask, next_cell)
        inc = mask.to(torch.int64)
        self.moves += inc
        self.total_steps += inc
        self.octile += torch.where(mask, moved.to(torch.float64), 0.0)

    def end(self, mask: torch.Tensor, reached: torch.Tensor) -> torch.Tensor:
        """Close the episode of ``mask`` envs (``reached``: it ended at the goal).

        Applies the stop rule, records metrics and advances the episode index.
        Returns the bool [B] mask of envs that converged at this episode.
        """
        ok = mask & reached
        count = self.streak.end_episode(mask, self.path, reached)
        newly = mask & ~self.converged & (count >= self.repeat)
        self.converged_episode.copy_(torch.where(newly, self.episode, self.converged_episode))
        self.converged |= newly
        self.last_moves.copy_(torch.where(ok, self.moves, self.last_moves))
        self.last_octile.copy_(torch.where(ok, self.octile, self.last_octile))
        self.successes += ok.to(torch.int64)
        if self.history:
            e = self.history_capacity
            if e < self.max_episodes:  # host_sync: room for the furthest episode, doubling
                need = int(self.episode.max())
                if need > e:
                    self.set_history_capacity(min(self.max_episodes, max(need, 2 * e)))
                    e = self.history_capacity
            rows = torch.arange(mask.shape[0], device=mask.device)
            col = (self.episode - 1).clamp_max(e - 1)
            flat = rows * e + col
            steps, succ = self.steps_history, self.success_history
            put_(steps, (rows, col), torch.where(mask, self.moves.to(torch.int32), steps.view(-1)[flat]), flat)
            put_(succ, (rows, col), torch.where(mask, reached, succ.view(-1)[flat]), flat)
        out_of_budget = mask & (self.episode >= self.max_episodes)
        if self.max_env_steps is not None:
            out_of_budget |= mask & (self.total_steps >= self.max_env_steps)
        stop = newly if self.stop_on_converge else torch.zeros_like(newly)
        self.finished |= out_of_budget | stop
        self.episode += (mask & ~self.finished).to(torch.int64)
        return newly

    def spends_budget(self, terminated: torch.Tensor) -> torch.Tensor | None:
        """bool [B]: the step about to be recorded spends the env's ``max_env_steps`` and does
        not reach the goal, so it truncates the episode (None without a budget). Call it
        before :meth:`step`; or the driver's truncation with it, like the step cap's.

        Example:
            >>> tr = EpisodeTracker(2, n_cells=2, width=2, n_actions=4, max_episodes=9, repeat=1, max_env_steps=3)
            >>> tr.total_steps += torch.tensor([2, 1])
            >>> tr.spends_budget(torch.tensor([False, False])).tolist(), tr.spends_budget(torch.tensor([True, False])).tolist()
            ([True, False], [False, False])
        """
        if self.max_env_steps is None:
            return None
        return (self.total_steps >= self.max_env_steps - 1) & ~terminated

    @property
    def episodes_run(self) -> torch.Tensor:
        """Episodes each env has completed.

        Example:
            >>> tr = EpisodeTracker(2, n_cells=2, width=2, n_actions=4, max_episodes=1, repeat=1)
            >>> m = torch.tensor([True, False])
            >>> tr.start(m, torch.tensor([0, 0]), torch.tensor([1, 1]))
            >>> _ = tr.end(m, torch.tensor([False, False]))
            >>> tr.episodes_run.tolist(), tr.finished.tolist()     # env 0 is out of episodes
            ([1, 0], [True, False])
        """
        return torch.where(self.finished, self.episode, self.episode - 1)

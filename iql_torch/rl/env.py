"""A batched grid-world path-planning environment: a thin TorchRL shell over the core.

Every rule lives in :mod:`iql_torch.core`: a step is :func:`~iql_torch.core.grid.transition`
(slip, move by table lookup, reward, termination) on tables from
:func:`~iql_torch.core.grid.build_tables`, a random start is
:func:`~iql_torch.core.grid.draw_cells`, and all randomness comes from each env's own
``(seed, counter)`` stream (:mod:`iql_torch.core.rng`) -- the same calls, on the same
streams, as the fused trainer's (:attr:`GridWorldEnv.problem` hands it this batch). This
module only keeps the state, validates the inputs and speaks TorchRL.

Example:
    >>> import torch
    >>> from torchrl.envs.utils import check_env_specs
    >>> obstacles = torch.zeros(4, 5, dtype=torch.bool)
    >>> obstacles[1:3, 2] = True                       # a wall in column 2
    >>> env = GridWorldEnv(obstacles, starts=(0, 0), goals=[(4, 0), (4, 3)])
    >>> env.batch_size
    torch.Size([2])
    >>> check_env_specs(env)
    >>> td = env.reset()
    >>> td["position"].tolist(), td["goal"].tolist()
    ([[0, 0], [0, 0]], [[4, 0], [4, 3]])
    >>> td["action"] = torch.tensor([0, 7])            # east, south-east
    >>> out = env.step(td)["next"]
    >>> out["position"].tolist(), out["reward"].flatten().tolist()
    ([[1, 0], [1, 1]], [-1.0, -1.4142135381698608])
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from iql_torch.core import grid as _grid
from iql_torch.world import GridProblem
from iql_torch.world.problem import _is_int, _parse_per_env

__all__ = ["GridWorldEnv"]


# --------------------------------------------------------------------------- the env


class _State:
    """The mutable per-env state (a plain slots object: cheap to update every step)."""

    __slots__ = ("cell", "t", "seed", "counter", "episode_start")

    def to(self, device) -> None:
        for name in self.__slots__:
            setattr(self, name, getattr(self, name).to(device))


class GridWorldEnv(EnvBase):
    """A batch of B grid-world path-planning tasks (TorchRL :class:`~torchrl.envs.EnvBase`).

    Each env moves an agent on an occupancy grid from a start cell to a goal cell with 8
    (or 4) headings numbered counter-clockwise from east (see :mod:`iql_torch.core.grid`).
    A blocked, off-grid or (with ``corner_cutting=False``) corner-cutting move is a *bump*:
    the agent stays and pays the bump penalty. An episode terminates on reaching the goal
    and is truncated after ``max_steps`` steps.

    The env is stateful (like most batched simulators): it keeps each env's cell, step
    count ``t`` and random stream ``(rng_seed, rng_counter)``, exposed as read-only
    properties. ``reset()`` honours TorchRL's ``"_reset"`` mask (only the selected envs
    are reset) and ``step()`` a ``"_step"`` mask (unselected envs neither move nor advance
    their counters; they report reward 0 and done False).

    Args:
        grid_map: a :class:`~iql_torch.world.maps.GridMap` or a bool tensor ``[H, W]`` (True =
            blocked) shared by all envs, or a bool tensor ``[B, H, W]`` / a list of B
            GridMaps of the same size, one per env.
        starts: one ``(x, y)`` for all envs, a list of B of them or an integer tensor
            ``[B, 2]``. ``None`` (default): a random start every episode, uniform over the
            free cells, other than the goal, from which the goal is reachable.
        goals: like ``starts`` (required).
        batch_size: the number of envs B (an int or a 1-D size). Defaults to the number of
            maps / starts / goals / per-env settings given; single values are broadcast.
        n_actions: 8 (default) or 4.
        corner_cutting: allow a diagonal move past a blocked orthogonal neighbour.
        reward: a preset name (``"octile"``, ``"paper"``), a
            :class:`~iql_torch.core.grid.RewardConfig`, a list of B of them, or a float
            tensor ``[4]`` / ``[B, 4]`` of (goal, straight, diagonal, bump).
        max_steps: steps before truncation, an int or one per env; default ``4 * H * W``.
        slip_prob: probability that a move turns to a neighbouring heading, a float or
            one per env (default 0: deterministic).
        seed: env b's random stream is seeded ``seed + b`` (see :meth:`set_seed`).
        device: where all buffers live; defaults to the map tensor's device, else CPU.

    Raises:
        iql_torch.world.maps.EndpointError: a start or goal is off the grid or on an obstacle,
            a start equals its goal, the goal is unreachable from the start, or (random
            starts) no cell can reach the goal. The message names the env, the endpoint
            and its (x, y).
        TypeError, ValueError: inputs of the wrong type, dtype or shape, or batch sizes
            that do not match (the message names the argument).

    Observations (all with leading batch dim B):

    * ``"observation"``: int64 ``[B]``, the flat cell ``y * W + x`` (``Categorical(H * W)``);
    * ``"position"``, ``"goal"``: int64 ``[B, 2]``, the agent's and the goal's (x, y);
    * ``"action_mask"``: bool ``[B, A]``, the moves that change cell (never a bump). A cell
      with no legal move at all gets an all-True mask so masked sampling never breaks;
      the env's validation means an agent can never actually stand on such a cell;
    * ``"rng"``: int64 ``[B, 2]``, ``(rng_seed, rng_counter)``, the key exploration modules
      pass to :func:`~iql_torch.core.rng.uniform` to draw the same numbers as a fused
      trainer;
    * ``"moved"``: float32 ``[B]``, the Euclidean length moved by the last step (0 on a
      bump and at reset).

    The step also emits ``"reward"`` float32 ``[B, 1]`` and ``"done"``, ``"terminated"``,
    ``"truncated"`` bool ``[B, 1]``. The action is ``"action"``, int64 ``[B]`` in
    ``[0, A)`` (``Categorical(A)``; other values raise a ``ValueError`` naming the env, on
    an accelerator through an asynchronous device assert). Every
    heading is allowed, an illegal one is a bump, so the action spec is unmasked and
    ``env.rand_action()`` draws all A headings. For masked sampling, wrap the env in
    TorchRL's ``ActionMask()`` transform (``TransformedEnv(env, ActionMask())``), which
    masks the action spec with ``"action_mask"`` at every step, or read the key in the
    policy. (A mask kept in the env's own spec would go stale in the copies that
    ``RandomPolicy`` and collectors take of it.)

    Random numbers: ``rng_counter[b]`` counts env b's steps since seeding. A step draws
    its slip numbers ``uniform(rng_seed, rng_counter, Lane.SLIP / Lane.SLIP_DIR)`` with the
    counter *before* the step, then increments the counter of every stepped env. A reset
    to a random start draws ``uniform(rng_seed, rng_counter, Lane.START)`` with the current
    counter and does not increment it.

    Example:
        >>> import torch
        >>> from torchrl.envs.utils import check_env_specs
        >>> obstacles = torch.zeros(3, 3, dtype=torch.bool)
        >>> env = GridWorldEnv(obstacles, starts=(0, 0), goals=(2, 2), batch_size=4)
        >>> check_env_specs(env)
        >>> td = env.reset()
        >>> td["action"] = torch.full((4,), 7)           # south-east, twice
        >>> td = env.step(td)["next"]
        >>> td["action"] = torch.full((4,), 7)
        >>> out = env.step(td)["next"]
        >>> out["position"][0].tolist(), out["terminated"].all().item()
        ([2, 2], True)
        >>> rollout = env.rollout(50, break_when_any_done=False)
        >>> rollout.batch_size
        torch.Size([4, 50])
    """

    _action_key_name = "action"

    def __init__(
        self,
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
        seed: int = 0,
        device=None,
    ):
        problem = GridProblem.build(
            grid_map, starts, goals, batch_size, n_actions=n_actions, corner_cutting=corner_cutting,
            reward=reward, max_steps=max_steps, slip_prob=slip_prob, device=device,
        )
        if not _is_int(seed):
            raise TypeError(f"seed must be an int, got {seed!r}")
        device = problem.device
        B, tables = problem.batch, problem.tables
        height, width, n_cells = tables.height, tables.width, tables.n_cells
        fixed = not problem.random_start
        start_cell = problem.start_cell if fixed else None
        slip_t = problem.slip_prob if problem.slip_prob is not None else torch.zeros(B, device=device)

        super().__init__(device=device, batch_size=torch.Size([B]))
        self._problem = problem
        self._obstacles = problem.obstacles
        self._map_names = problem.map_names
        self._tables = tables
        # the same tables with an all-True row for cells without any legal move, so the
        # emitted action mask is never empty (read through core.grid.legal_actions)
        self._mask_tables = dataclasses.replace(
            tables, legal=tables.legal | ~tables.legal.any(-1, keepdim=True)
        )
        self._map_index = problem.map_index
        self._n_actions = n_actions
        self._corner_cutting = bool(corner_cutting)
        self._height, self._width = height, width
        self._goal_cell = problem.goal_cell
        self._goal_xy = problem.cell_to_xy(problem.goal_cell)
        self._start_cell = start_cell
        self._start_xy = None if start_cell is None else problem.cell_to_xy(start_cell)
        self._start_cand = problem.start_candidates
        self._reward_params = problem.reward
        self._max_steps = problem.max_steps
        self._slip_prob = slip_t
        self._any_slip = problem.slip_prob is not None
        rows = torch.arange(n_cells, device=device)
        self._xy_table = torch.stack((rows % width, rows // width), -1)
        self._s = _State()
        self._s.seed = int(seed) + torch.arange(B, dtype=torch.int64, device=device)
        self._s.counter = torch.zeros(B, dtype=torch.int64, device=device)
        self._s.t = torch.zeros(B, dtype=torch.int64, device=device)
        self._s.cell = self._start_cell if start_cell is not None else self._draw_starts(None)
        self._s.episode_start = self._s.cell
        self._make_specs()

    # ------------------------------------------------------------------ specs

    def _make_specs(self) -> None:
        B, A, S = self.batch_size[0], self._n_actions, self.n_cells
        dev = self.device
        high = torch.tensor([self._width - 1, self._height - 1], dtype=torch.int64, device=dev).expand(B, 2)
        xy_spec = Bounded(low=torch.zeros_like(high), high=high, shape=(B, 2), dtype=torch.int64, device=dev)
        self.observation_spec = Composite(
            observation=Categorical(n=S, shape=(B,), dtype=torch.int64, device=dev),
            position=xy_spec,
            goal=xy_spec.clone(),
            action_mask=Binary(n=A, shape=(B, A), dtype=torch.bool, device=dev),
            rng=Unbounded(shape=(B, 2), dtype=torch.int64, device=dev),
            moved=Bounded(low=0.0, high=_grid.SQRT2, shape=(B,), dtype=torch.float32, device=dev),
            shape=(B,),
            device=dev,
        )
        # unmasked on purpose: RandomPolicy (what a collector builds for policy=None)
        # clones the spec, and a clone's mask would go stale and bias it. Masked sampling
        # comes from TorchRL's ActionMask() transform, which reads "action_mask".
        self.action_spec = Categorical(n=A, shape=(B,), dtype=torch.int64, device=dev)
        self.reward_spec = Unbounded(shape=(B, 1), dtype=torch.float32, device=dev)
        done = Categorical(n=2, shape=(B, 1), dtype=torch.bool, device=dev)
        self.full_done_spec = Composite(
            done=done, terminated=done.clone(), truncated=done.clone(), shape=(B,), device=dev
        )

    # ------------------------------------------------------------------ core plumbing

    def _action_mask(self, cell: torch.Tensor) -> torch.Tensor:
        return _grid.legal_actions(self._mask_tables, self._map_index, cell)

    def _draw_starts(self, mask: torch.Tensor | None) -> torch.Tensor:
        """Start cells for the envs in ``mask`` (all if None); others keep their cell.

        The one draw of :meth:`GridProblem.reset_cells` (what the fused trainer calls), made
        for every row and selected by mask: no host sync, the same cells.
        """
        drawn = self._problem.reset_cells(mask, self._s.seed, self._s.counter)
        return drawn if mask is None else torch.where(mask, drawn, self._s.cell)

    def _observe(self, cell: torch.Tensor, moved: torch.Tensor, source: dict) -> TensorDict:
        source["observation"] = cell.clone()
        source["position"] = self._xy_table[cell]
        source["goal"] = self._goal_xy.clone()  # never hand out the env's own buffers
        source["action_mask"] = self._action_mask(cell)
        source["rng"] = torch.stack((self._s.seed, self._s.counter), -1)
        source["moved"] = moved
        return TensorDict(source, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None:
            mask = mask.reshape(self.batch_size)
        if self._start_cell is not None:
            new = self._start_cell
        else:
            new = self._draw_starts(mask)
        if mask is None:
            self._s.cell = new
            self._s.t = torch.zeros_like(self._s.t)
            self._s.episode_start = new
        else:
            self._s.cell = torch.where(mask, new, self._s.cell)
            self._s.t = self._s.t.masked_fill(mask, 0)
            self._s.episode_start = torch.where(mask, new, self._s.episode_start)
        z = self._s.t.new_zeros((self.batch_size[0], 1), dtype=torch.bool)
        return self._observe(
            self._s.cell,
            torch.zeros_like(self._slip_prob),
            {"done": z, "terminated": z.clone(), "truncated": z.clone()},
        )

    def _check_actions(self, action: torch.Tensor) -> None:
        """Reject non-integer or out-of-range actions (a wrong index would read another row of the tables)."""
        if action.dtype.is_floating_point or action.dtype == torch.bool or action.dtype.is_complex:
            raise TypeError(f"actions must be integer headings in [0, {self._n_actions}), got dtype {action.dtype}")
        if action.shape != (self.batch_size[0],):
            raise ValueError(f"expected one action per env, shape ({self.batch_size[0]},), got {tuple(action.shape)}")
        bad = (action < 0) | (action >= self._n_actions)
        if action.device.type == "cpu":
            if bool(bad.any()):
                b = int(bad.nonzero()[0, 0])
                raise ValueError(f"env {b}: action {int(action[b])} is not a heading in [0, {self._n_actions})")
        else:  # no host sync on accelerators: the check fails the stream asynchronously
            torch._assert_async(~bad.any(), f"actions must lie in [0, {self._n_actions})")

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self._action_key_name)
        action = action.reshape(-1) if action.dim() > 1 else action
        self._check_actions(action)
        cell = self._s.cell
        out = _grid.transition(
            self._tables, self._map_index, cell, action, self._goal_cell, self._reward_params,
            self._slip_prob if self._any_slip else None, self._s.seed, self._s.counter,
        )
        nxt, reward, reached, moved = out.next_cell, out.reward, out.terminated, out.moved
        t = self._s.t + 1
        counter = self._s.counter + 1
        stepped = tensordict.get("_step", None)
        if stepped is not None:  # partial step: the others stand still
            stepped = stepped.reshape(-1)
            nxt = torch.where(stepped, nxt, cell)
            t = torch.where(stepped, t, self._s.t)
            counter = torch.where(stepped, counter, self._s.counter)
            reward = reward.masked_fill(~stepped, 0.0)
            moved = moved.masked_fill(~stepped, 0.0)
            reached = reached & stepped
            truncated = _grid.truncated(t, self._max_steps, reached) & stepped
        else:
            truncated = _grid.truncated(t, self._max_steps, reached)
        self._s.cell, self._s.t, self._s.counter = nxt, t, counter
        done = reached | truncated
        return self._observe(
            nxt,
            moved,
            {
                "reward": reward.unsqueeze(-1),
                "done": done.unsqueeze(-1),
                "terminated": reached.unsqueeze(-1),
                "truncated": truncated.unsqueeze(-1),
            },
        )

    # ------------------------------------------------------------------ seeding

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            return
        if not _is_int(seed):
            raise TypeError(f"seed must be an int, got {seed!r}")
        B = self.batch_size[0]
        self.set_seeds(int(seed) + torch.arange(B, dtype=torch.int64, device=self.device))

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        """Seed env b's random stream with ``seed + b`` and reset all counters to 0.

        So env b of a batch seeded ``s`` draws exactly what a single env seeded ``s + b``
        draws. ``seed=None`` leaves the streams as they are. Returns the next free seed,
        ``seed + B`` (``seed`` itself with ``static_seed=True``), for the next env created.
        The current episode's cells are kept; call :meth:`reset` to start afresh.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), goals=(2, 2), batch_size=3)
            >>> env.set_seed(10)
            13
            >>> env.rng_seed.tolist(), env.rng_counter.tolist()
            ([10, 11, 12], [0, 0, 0])
        """
        self._set_seed(seed)
        if seed is None or static_seed:
            return seed
        return int(seed) + self.batch_size[0]

    def set_seeds(self, seeds) -> None:
        """Set explicit per-env seeds (an int tensor or list ``[B]``) and reset the counters.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), goals=(2, 2), batch_size=2)
            >>> env.set_seeds(torch.tensor([7, 3]))
            >>> env.rng_seed.tolist()
            [7, 3]
        """
        seeds = _parse_per_env(seeds, "seeds", torch.int64, self.device)
        B = self.batch_size[0]
        if seeds.numel() != B:
            raise ValueError(f"seeds: got {seeds.numel()} seeds for a batch of {B} envs")
        self._s.seed = seeds.clone()
        self._s.counter = torch.zeros(B, dtype=torch.int64, device=self.device)

    # ------------------------------------------------------------------ device

    def to(self, device) -> "GridWorldEnv":
        """Move the env (specs, tables and state) to ``device``.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
            >>> env.to("cpu").cell.device.type
            'cpu'
        """
        device = torch.device(device)
        out = super().to(device)
        for name, value in list(vars(self).items()):
            if isinstance(value, torch.Tensor):
                self.__dict__[name] = value.to(device)
        self._s.to(device)
        self._problem = self._problem.to(device)
        self._tables = self._problem.tables
        self._mask_tables = self._mask_tables.to(device)
        return out

    # ------------------------------------------------------------------ read-only views

    @property
    def tables(self) -> _grid.GridTables:
        """The transition tables of the M distinct maps (:class:`~iql_torch.core.grid.GridTables`)."""
        return self._tables

    @property
    def map_index(self) -> torch.Tensor:
        """int64 [B]: which of :attr:`tables`' maps each env uses (zeros for a shared map)."""
        return self._map_index

    @property
    def obstacles(self) -> torch.Tensor:
        """bool [M, H, W]: the distinct maps (True = blocked)."""
        return self._obstacles

    @property
    def height(self) -> int:
        return self._height

    @property
    def width(self) -> int:
        return self._width

    @property
    def n_cells(self) -> int:
        return self._height * self._width

    @property
    def n_actions(self) -> int:
        return self._n_actions

    @property
    def corner_cutting(self) -> bool:
        return self._corner_cutting

    @property
    def cell(self) -> torch.Tensor:
        """int64 [B]: each env's current flat cell ``y * W + x``."""
        return self._s.cell

    @property
    def position(self) -> torch.Tensor:
        """int64 [B, 2]: each env's current (x, y)."""
        return self._xy_table[self._s.cell]

    @property
    def t(self) -> torch.Tensor:
        """int64 [B]: steps taken in the current episode."""
        return self._s.t

    @property
    def rng_seed(self) -> torch.Tensor:
        """int64 [B]: each env's random-stream seed."""
        return self._s.seed

    @property
    def rng_counter(self) -> torch.Tensor:
        """int64 [B]: each env's steps since seeding (the random-stream counter)."""
        return self._s.counter

    @property
    def goal_cell(self) -> torch.Tensor:
        """int64 [B]: each env's goal as a flat cell."""
        return self._goal_cell

    @property
    def goal_xy(self) -> torch.Tensor:
        """int64 [B, 2]: each env's goal (x, y)."""
        return self._goal_xy

    @property
    def start_cell(self) -> torch.Tensor | None:
        """int64 [B]: each env's fixed start cell, or None for random starts."""
        return self._start_cell

    @property
    def start_xy(self) -> torch.Tensor | None:
        """int64 [B, 2]: each env's fixed start (x, y), or None for random starts."""
        return self._start_xy

    @property
    def episode_start_cell(self) -> torch.Tensor:
        """int64 [B]: the cell each env's current episode started from."""
        return self._s.episode_start

    @property
    def start_candidates(self) -> torch.Tensor | None:
        """bool [B, S]: the cells a random start is drawn from (None for fixed starts).

        A reset draws ``choose_index(start_candidates, uniform(rng_seed, rng_counter, Lane.START))``.
        """
        return self._start_cand

    @property
    def problem(self):
        """The same batch as a :class:`~iql_torch.world.problem.GridProblem` (for the fused trainer).

        The env is a shell around it: the problem was built (and validated) by
        :meth:`GridProblem.build` and shares its tables and buffers with the env; its
        ``start_cell`` is -1 for random starts.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=2)
            >>> p = env.problem
            >>> p.batch, p.start_cell.tolist(), p.goal_cell.tolist()
            (2, [0, 0], [8, 8])
        """
        return self._problem

    @property
    def reward_params(self) -> torch.Tensor:
        """float32 [B, 4]: (goal, straight, diagonal, bump) per env (see ``core.grid.reward_params``)."""
        return self._reward_params

    @property
    def max_steps(self) -> torch.Tensor:
        """int64 [B]: the truncation horizon of each env."""
        return self._max_steps

    @property
    def slip_prob(self) -> torch.Tensor:
        """float32 [B]: each env's slip probability."""
        return self._slip_prob

    # ------------------------------------------------------------------ helpers

    def cell_to_xy(self, cell) -> torch.Tensor:
        """(x, y) int64 ``[..., 2]`` of flat cells ``[...]``.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1))
            >>> env.cell_to_xy(torch.tensor([4])).tolist()
            [[1, 1]]
        """
        cell = torch.as_tensor(cell, dtype=torch.int64, device=self.device)
        return torch.stack((cell % self._width, cell // self._width), -1)

    def xy_to_cell(self, xy) -> torch.Tensor:
        """Flat cells ``y * W + x`` (int64 ``[...]``) of (x, y) pairs ``[..., 2]``.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1))
            >>> env.xy_to_cell([[1, 1], [2, 0]]).tolist()
            [4, 2]
        """
        xy = torch.as_tensor(xy, dtype=torch.int64, device=self.device)
        if xy.shape[-1:] != (2,):
            raise ValueError(f"xy must have shape [..., 2], got {tuple(xy.shape)}")
        return xy[..., 1] * self._width + xy[..., 0]

    def render(self, index: int = 0, mode: str = "rgb", paths=None, **kwargs):
        """Picture of env ``index``: its map, agent, episode start and goal, plus ``paths``.

        ``mode="rgb"`` returns :func:`iql_torch.world.render.render_rgb`'s uint8 array (extra
        keyword arguments such as ``scale`` are passed on), ``mode="ascii"`` a string from
        :func:`iql_torch.world.render.render_ascii`.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1))
            >>> print(env.render(mode="ascii"))
            A..
            ..G
        """
        from iql_torch.world import render as _render

        B = self.batch_size[0]
        if not 0 <= index < B:
            raise IndexError(f"index {index} is out of range for a batch of {B} envs")
        obstacles = self._obstacles[self._map_index[index]]
        cells = dict(
            agent=self.cell_to_xy(self._s.cell[index]).tolist(),
            start=self.cell_to_xy(self._s.episode_start[index]).tolist(),
            goal=self._goal_xy[index].tolist(),
            paths=paths,
        )
        if mode == "rgb":
            return _render.render_rgb(obstacles, **cells, **kwargs)
        if mode == "ascii":
            return _render.render_ascii(obstacles, **cells, **kwargs)
        raise ValueError(f"mode must be 'rgb' or 'ascii', got {mode!r}")

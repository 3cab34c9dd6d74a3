"""A batched grid-world path-planning environment: a thin TorchRL shell over the core.

Every rule lives in :mod:`iql_torch.core` (a step is :func:`~iql_torch.core.grid.transition`
on the tables of the env's :class:`~iql_torch.world.GridProblem`, randomness comes from each
env's own ``(seed, counter)`` stream, :mod:`iql_torch.core.rng`), the same calls as the torch
loop's; this module keeps the mutable state (:class:`EnvState`) and speaks TorchRL.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import multiprocessing
import os

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from iql_torch.core import grid as _grid
from iql_torch.train import per_env_seeds
from iql_torch.world import GridProblem, render_ascii, render_rgb

from .envstate import EnvState
from .specs import grid_specs

__all__ = ["EnvState", "GridWorldEnv", "unseeded_base"]

_BUILT_UNSEEDED = itertools.count()


def unseeded_base() -> int:
    """The base seed of an env built with ``seed=None``: distinct per env, process and torch seed.

    A hash of torch's seed (:func:`torch.initial_seed`, set by :func:`torch.manual_seed`), the
    multiprocessing identity of the process (empty in the main process; one index per
    worker that a collector or a ``ParallelEnv`` starts) and how many unseeded envs this
    process has built before. So every unseeded env, in every worker, draws its own
    streams, and a script that calls ``torch.manual_seed`` builds the same ones on every
    run. It reads no random generator (nothing else's draws change). A value in
    ``[0, 2**48)``.

    Example:
        >>> a, b = unseeded_base(), unseeded_base()
        >>> a != b, 0 <= a < 2**48
        (True, True)
    """
    key = (torch.initial_seed(), tuple(multiprocessing.current_process()._identity), next(_BUILT_UNSEEDED))
    return int.from_bytes(hashlib.blake2b(repr(key).encode(), digest_size=6).digest(), "little")


class GridWorldEnv(EnvBase):
    """A batch of B grid-world path-planning tasks (TorchRL :class:`~torchrl.envs.EnvBase`).

    Each env moves an agent on an occupancy grid from a start cell to a goal cell with 8
    (or 4) headings numbered counter-clockwise from east (see :mod:`iql_torch.core.grid`).
    A blocked, off-grid or (with ``corner_cutting=False``) corner-cutting move is a *bump*:
    the agent stays and pays the bump penalty. An episode terminates on reaching the goal
    and is truncated after ``max_steps`` steps.

    The env is a shell around a :class:`~iql_torch.world.GridProblem` (:attr:`problem`:
    the maps' tables, each env's map, start, goal, rewards, step cap and slip) plus its
    mutable state (:attr:`state`: each env's cell, step count and random stream).
    ``reset()`` honours TorchRL's ``"_reset"`` mask (only the selected envs are reset) and
    a ``seed`` keyword (:meth:`set_seed`, then the reset); ``step()`` honours a ``"_step"``
    mask (unselected envs neither move nor advance their counters; they report reward 0
    and done False).

    Args:
        grid_map: a :class:`~iql_torch.world.GridMap` or a bool tensor ``[H, W]`` (True =
            blocked) shared by all envs, or a bool tensor ``[B, H, W]`` / a list of B
            GridMaps of the same size, one per env.
        starts: one ``(x, y)`` for all envs, a list of B of them or an integer tensor
            ``[B, 2]``. ``None`` (default): a random start every episode, uniform over the
            free cells, other than the goal, from which the goal is reachable.
        goals: like ``starts``. ``starts=None, goals=None``: a random (start, goal) pair
            every episode among all valid pairs of the map (see ``pairs``).
        pairs: a pool of (start, goal) pairs, an integer tensor ``[P, 2, 2]`` of (x, y)
            (or ``[P, 2]`` of flat cells); every reset draws one pair uniformly for each
            env (instead of ``starts`` / ``goals``). Both pool kinds need one map shared
            by all envs; they run in this env only (not the fused trainer). See
            :class:`iql_torch.world.pairs.PairPool` for the exact distributions.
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
        seed: an int (env b's random stream is seeded ``seed + b``) or B ints, one per
            env (see :meth:`set_seed`). None (default): ``unseeded_base() + b``, a base of
            its own for every env built (see :func:`unseeded_base`), so two workers of a
            collector, or two sub-envs of a ``SerialEnv`` / ``ParallelEnv``, never share a
            stream. Seeding the collector or the batched env (``set_seed(s)``) then gives
            TorchRL's chain: each env gets the seed the previous one returned (``s + B``
            after a batch of B).
        device: where all buffers live; defaults to the map tensor's device, else CPU.

    Raises:
        iql_torch.world.EndpointError: a start or goal is off the grid or on an obstacle,
            a start equals its goal, the goal is unreachable from the start, or (random
            starts) no cell can reach the goal. The message names the env, the endpoint
            and its (x, y).
        TypeError, ValueError: inputs of the wrong type, dtype or shape, or batch sizes
            that do not match (the message names the argument); NotImplementedError: a pool
            of pairs on several maps. All of these come from
            :meth:`GridProblem.build <iql_torch.world.GridProblem.build>`.

    Observations, reward, done flags and the action: see :mod:`iql_torch.rl.specs`; an
    action outside ``[0, A)`` raises a ``ValueError`` naming the env. A step draws its slip
    numbers with each env's counter before the step, then increments it; a reset's draws
    (random start, pair) do not increment it. Everything else about the batch is read off
    the problem (``env.problem.tables``, ``.map_index``, ``.goal_cell``, ...).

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
        seed=None,
        device=None,
        pairs=None,
    ):
        problem = GridProblem.build(
            grid_map, starts, goals, batch_size, n_actions=n_actions, corner_cutting=corner_cutting,
            reward=reward, max_steps=max_steps, slip_prob=slip_prob, device=device, pairs=pairs,
        )
        super().__init__(device=problem.device, batch_size=torch.Size([problem.batch]))
        self._problem = problem
        self._derive()
        B, dev = problem.batch, problem.device
        # an unseeded env sent to another process (a collector's or ParallelEnv's worker)
        # draws a base of its own there (see __setstate__)
        self._unseeded_in = os.getpid() if seed is None else None
        seeds = per_env_seeds(unseeded_base() if seed is None else seed, B, dev)
        zeros = torch.zeros(B, dtype=torch.int64, device=dev)
        cell, goal = problem.reset_episode(None, seeds, zeros)
        self._state = EnvState(cell=cell, t=zeros, rng_seed=seeds, rng_counter=zeros, episode_start=cell, goal=goal)
        specs = grid_specs(B, problem.height, problem.width, problem.n_actions, dev)
        self.observation_spec, self.action_spec, self.reward_spec, self.full_done_spec = specs

    def __setstate__(self, state) -> None:
        """Unpickling: an env built unseeded and never seeded since draws fresh streams in a new process.

        So the copies of one unseeded env that a ``MultiSyncCollector`` or a
        ``ParallelEnv`` sends to its workers do not share a stream. A copy in the same
        process (``copy.deepcopy``) keeps the streams; a seeded env always does.

        Example:
            >>> import pickle, torch
            >>> env = GridWorldEnv(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1), seed=3)
            >>> pickle.loads(pickle.dumps(env)).state.rng_seed.tolist()
            [3]
        """
        super().__setstate__(state)
        built_in = self.__dict__.get("_unseeded_in")
        if built_in is not None and built_in != os.getpid():
            self.set_seeds(per_env_seeds(unseeded_base(), self.batch_size[0], self.device))
            self._unseeded_in = os.getpid()  # still unseeded by the user: its own copies redraw too

    def _derive(self) -> None:
        """Lookups derived from the problem (never copies of its fields)."""
        tables = self._problem.tables
        # the legal-move table with an all-True row for cells without any legal move, so
        # the emitted action mask is never empty (read through core.grid.legal_actions)
        self._mask_tables = dataclasses.replace(tables, legal=tables.legal | ~tables.legal.any(-1, keepdim=True))
        rows = torch.arange(tables.n_cells, device=self._problem.device)
        self._xy = torch.stack((rows % tables.width, rows // tables.width), -1)  # cell -> (x, y)
        # the reward parameters [B, 4] laid out column by column: the step reads whole columns
        self._reward_cols = self._problem.reward.t().contiguous().t()

    # ------------------------------------------------------------------ public views

    @property
    def problem(self) -> GridProblem:
        """The batch as a :class:`~iql_torch.world.GridProblem` (what the fused trainer runs on).

        The one place for the maps' tables, each env's map, start (``start_cell`` -1 for
        random starts), goal, reward parameters, step cap and slip probability (None when
        deterministic). The env steps on it and never changes it.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=2)
            >>> p = env.problem
            >>> p.batch, p.start_cell.tolist(), p.goal_cell.tolist(), p.max_steps.tolist()
            (2, [0, 0], [8, 8], [36, 36])
        """
        return self._problem

    @property
    def state(self) -> EnvState:
        """The env's mutable state now (an :class:`EnvState` snapshot).

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
            >>> _ = env.reset(); _ = env.step(env.reset().set("action", torch.tensor([0])))
            >>> env.state.cell.tolist(), env.state.t.tolist(), env.state.rng_counter.tolist()
            ([1], [1], [1])
        """
        return self._state

    @property
    def last_moved(self) -> torch.Tensor:
        """float32 ``[B]``: the Euclidean length each env moved in the last step (0 on a bump, at
        a reset and for envs a partial step left standing). Book-keeping, not an observation:
        :class:`~iql_torch.rl.EpisodeTracking` publishes it as ``"moved"``.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
            >>> _ = env.step(env.reset().set("action", torch.tensor([7])))
            >>> [round(m, 4) for m in env.last_moved.tolist()]
            [1.4142]
        """
        moved = getattr(self, "_last_moved", None)
        return torch.zeros(self.batch_size, device=self.device) if moved is None else moved.clone()

    @property
    def height(self) -> int:
        """The grid's height H (rows).

        Example:
            >>> import torch
            >>> GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1)).height
            2
        """
        return self._problem.height

    @property
    def width(self) -> int:
        """The grid's width W (columns); a cell ``(x, y)`` is ``y * W + x``.

        Example:
            >>> import torch
            >>> GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1)).width
            3
        """
        return self._problem.width

    @property
    def n_cells(self) -> int:
        """``H * W``, the size of the ``"observation"`` space.

        Example:
            >>> import torch
            >>> GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1)).n_cells
            6
        """
        return self._problem.n_cells

    @property
    def n_actions(self) -> int:
        """The number of headings A (8 or 4).

        Example:
            >>> import torch
            >>> GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1), n_actions=4).n_actions
            4
        """
        return self._problem.n_actions

    # ------------------------------------------------------------------ reset and step

    def _per_env(self, td: TensorDictBase | None, key: str) -> torch.Tensor | None:
        """``td[key]`` as a [B] tensor (given as [B] or [B, 1]), None if absent."""
        value = None if td is None else td.get(key, None)
        if value is None:
            return None
        B = self.batch_size[0]
        if tuple(value.shape) not in ((B,), (B, 1)):
            raise ValueError(f"{key!r} must have shape ({B},) or ({B}, 1), one entry per env; got {tuple(value.shape)}")
        return value.reshape(B)

    def _fill(self, cell: torch.Tensor, source: dict) -> dict:
        """Add the observation tensors of the agents at ``cell`` to ``source`` (plain tensors, no TensorDict)."""
        s, p = self._state, self._problem
        source["observation"] = cell.clone()
        source["position"] = self._xy.index_select(0, cell)
        source["goal"] = self._xy.index_select(0, s.goal)  # a gather: never hands out the state's buffers
        source["action_mask"] = _grid.legal_actions(self._mask_tables, p.map_index, cell)
        return source

    def _observe(self, cell: torch.Tensor, moved: torch.Tensor, source: dict) -> TensorDict:
        # every entry is built here with the spec's shape, dtype and device: no validation needed
        return TensorDict._new_unsafe(self._fill(cell, source), batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, *, seed=None, **kwargs) -> TensorDictBase:
        if kwargs:
            raise TypeError(f"{type(self).__name__}.reset() got unexpected keyword arguments {sorted(kwargs)}")
        if seed is not None:  # EnvBase.reset forwards its keywords here
            self.set_seed(seed)
        mask = self._per_env(tensordict, "_reset")
        pending, self._restored = getattr(self, "_restored", None), None
        if pending is not None and mask is None:  # the first full reset after restore(): the state as is
            self._last_moved = pending
            return self._observe(self._state.cell, pending, self._no_done())
        return TensorDict._new_unsafe(self._reset_tensors(mask), batch_size=self.batch_size, device=self.device)

    def _reset_tensors(self, mask: torch.Tensor | None) -> dict:
        """Start episodes for ``mask`` (None: all); the observation and done tensors after it (a dict)."""
        self._restored = None  # a restored state waits for the first reset only
        self._start_episodes(mask)  # then nobody has moved yet
        if mask is None:
            self._last_moved = torch.zeros(self.batch_size, dtype=torch.float32, device=self.device)
        else:
            self._last_moved = self.last_moved.masked_fill(mask.to(torch.bool), 0.0)
        return self._fill(self._state.cell, self._no_done())

    def _start_episodes(self, mask: torch.Tensor | None) -> None:
        """New episodes for the envs in ``mask`` (None: all): cell, step count, start and goal."""
        s = self._state
        new, new_goal = self._problem.reset_episode(mask, s.rng_seed, s.rng_counter)
        if mask is None:
            cell, t, start, goal = new, torch.zeros_like(s.t), new, new_goal
        else:
            mask = mask.to(torch.bool)
            cell = torch.where(mask, new, s.cell)
            t = s.t.masked_fill(mask, 0)
            start = torch.where(mask, new, s.episode_start)
            goal = torch.where(mask, new_goal, s.goal)
        self._state = s._replace(cell=cell, t=t, episode_start=start, goal=goal)

    def _no_done(self) -> dict:
        z = torch.zeros((self.batch_size[0], 1), dtype=torch.bool, device=self.device)
        return {"done": z, "terminated": z.clone(), "truncated": z.clone()}

    def restore(self, state: EnvState, moved: torch.Tensor | None = None) -> None:
        """Set the env's state to a snapshot (:attr:`state`, e.g. from a checkpoint) and resume from it.

        The next full ``reset()`` (no ``"_reset"`` mask: what a ``Collector`` calls on start)
        returns the restored state's observation (``moved``: each env's last step length,
        default 0) without drawing an episode, so a collector built after it continues exactly.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(1, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 0))
            >>> _ = env.step(env.reset().set("action", torch.tensor([0])))
            >>> snap = env.state
            >>> env2 = GridWorldEnv(torch.zeros(1, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 0))
            >>> env2.restore(snap)
            >>> env2.reset()["position"].tolist(), env2.state.t.tolist()
            ([[1, 0]], [1])
        """
        b = self.batch_size[0]
        self._state = EnvState.checked(state, b, self.device)
        self._unseeded_in = None
        moved = torch.zeros(b, device=self.device) if moved is None else torch.as_tensor(moved, device=self.device)
        self._restored = moved.to(torch.float32).reshape(b).clone()

    def _check_actions(self, action: torch.Tensor) -> None:
        """Reject non-integer or out-of-range actions (a wrong index would read another row of the tables)."""
        A = self.n_actions
        if action.dtype.is_floating_point or action.dtype == torch.bool or action.dtype.is_complex:
            raise TypeError(f"actions must be integer headings in [0, {A}), got dtype {action.dtype}")
        if action.device.type == "cpu":  # one pass over the actions, then the offender (if any)
            bounds = torch.aminmax(action)
            if int(bounds.min) < 0 or int(bounds.max) >= A:
                b = int(((action < 0) | (action >= A)).nonzero()[0, 0])
                raise ValueError(f"env {b}: action {int(action[b])} is not a heading in [0, {A})")
        else:  # no host sync on accelerators: the check fails the stream asynchronously
            torch._assert_async(~((action < 0) | (action >= A)).any(), f"actions must lie in [0, {A})")

    def _action(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """The [B] actions, with a shape error that names the usual cause: a module built on another spec."""
        try:
            return self._per_env(tensordict, self._action_key_name)
        except ValueError as e:
            B = self.batch_size[0]
            raise ValueError(f"{e}: a policy built with spec=env.action_spec reads the batch dim B={B} as the "
                             f"action's own; build TorchRL's QValueActor / QValueModule / EGreedyModule with "
                             f"spec=env.action_spec_unbatched (one env's Categorical({self.n_actions}), good for "
                             f"any batch size)") from None

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        source = self._step_tensors(self._checked_action(tensordict), self._per_env(tensordict, "_step"))
        return TensorDict._new_unsafe(source, batch_size=self.batch_size, device=self.device)

    def _step_tensors(self, action: torch.Tensor, stepped: torch.Tensor | None = None) -> dict:
        """Step every env (``stepped``: only those) by legal [B] actions; the step's tensors (reward, done flags,
        the observation after it) as a dict."""
        s, p = self._state, self._problem
        out = _grid.transition(
            p.tables, p.map_index, s.cell, action, s.goal, self._reward_cols, p.slip_prob, s.rng_seed, s.rng_counter,
        )
        nxt, reward, reached, moved = out.next_cell, out.reward, out.terminated, out.moved
        t = s.t + 1
        counter = s.rng_counter + 1
        if stepped is not None:  # partial step: the others stand still
            stepped = stepped.to(torch.bool)
            nxt = torch.where(stepped, nxt, s.cell)
            t = torch.where(stepped, t, s.t)
            counter = torch.where(stepped, counter, s.rng_counter)
            reward = reward.masked_fill(~stepped, 0.0)
            moved = moved.masked_fill(~stepped, 0.0)
            reached = reached & stepped
            truncated = _grid.truncated(t, p.max_steps, reached) & stepped
        else:
            truncated = _grid.truncated(t, p.max_steps, reached)
        self._state = s._replace(cell=nxt, t=t, rng_counter=counter)
        self._last_moved = moved  # book-keeping, not an observation (see last_moved)
        done = reached | truncated
        source = {"reward": reward.unsqueeze(-1), "done": done.unsqueeze(-1), "terminated": reached.unsqueeze(-1),
                  "truncated": truncated.unsqueeze(-1)}
        return self._fill(nxt, source)

    def _step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """TorchRL's ``step_and_maybe_reset`` (a collector's step), the same outputs, as tensor code.

        For a plain TensorDict of tensors at the env's batch size, with no ``"_step"`` or ``"next"`` entry and no
        type checks or step-mdp hooks: the step (its ``"next"`` set on ``tensordict``), TorchRL's ``step_mdp``
        (the root but the reward and old done flags, the next observation and done flags) and the partial reset
        of the done envs, whose merge (``TensorDict.where`` with ``pad=0`` over every key) becomes the reset's
        tensors for the env's own keys and a zero fill at the reset envs for the others (all envs done: the
        others kept). The same random draws as the generic reset. Anything else: TorchRL's own.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(1, 0), batch_size=2)
            >>> out, nxt = env.step_and_maybe_reset(env.reset().set("action", torch.tensor([0, 4])))
            >>> out["next", "done"].view(-1).tolist(), nxt["observation"].tolist(), nxt["action"].tolist()
            ([True, False], [0, 0], [0, 4])
        """
        if not self._plain_input(tensordict):
            return super()._step_and_maybe_reset(tensordict)
        source = self._step_tensors(self._checked_action(tensordict))
        tensordict._set_str("next", TensorDict._new_unsafe(source, batch_size=self.batch_size, device=self.device),
                            validated=True, inplace=False)
        dropped, carried = self._step_mdp_keys
        root = {k: v for k, v in tensordict.items() if k not in dropped}
        root.update((k, source[k]) for k in carried)
        done = source["done"]
        if bool(done.any()):
            mask = done.view(-1)
            fresh = self._reset_tensors(mask)
            if not bool(mask.all()):
                for k, v in root.items():
                    if k not in fresh:
                        root[k] = v.masked_fill(mask.view(-1, *(1,) * (v.dim() - 1)), 0)
            root.update(fresh)
        return tensordict, TensorDict._new_unsafe(root, batch_size=self.batch_size, device=self.device)

    def _plain_input(self, tensordict: TensorDictBase) -> bool:
        """Whether :meth:`_step_and_maybe_reset` may run as tensor code on ``tensordict`` (see there)."""
        if type(tensordict) is not TensorDict or tensordict.batch_size != self.batch_size or \
                tensordict.device != self.device or self.run_type_checks or self._post_step_mdp_hooks is not None \
                or self.__dict__.get("_torchrl_native_autoreset", False):
            return False
        if "_step" in tensordict.keys() or "next" in tensordict.keys():
            return False
        return all(isinstance(v, torch.Tensor) for v in tensordict.values())

    @property
    def _step_mdp_keys(self) -> tuple[set, list]:
        """(the root keys TorchRL's ``step_mdp`` drops, the keys it carries up from ``"next"``: the observations and
        done flags)."""
        keys = self.__dict__.get("_step_mdp_key_sets")
        if keys is None:
            done = list(self._done_keys_step_mdp)
            keys = ({"next", "_reset", *done, *self._reward_keys_step_mdp}, [*self._observation_keys_step_mdp, *done])
            self.__dict__["_step_mdp_key_sets"] = keys
        return keys

    def _checked_action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The [B] actions of ``tensordict``, checked (:meth:`_step`'s errors)."""
        action = self._action(tensordict)
        if action is None:
            raise KeyError(f"GridWorldEnv.step needs an {self._action_key_name!r} entry")
        self._check_actions(action)
        return action

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        """:meth:`_step` emits every reward and done key at its spec's shape: nothing to complete
        (TorchRL's own pass still runs with ``run_type_checks``)."""
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    # ------------------------------------------------------------------ seeding

    def _set_seed(self, seed) -> None:
        if seed is not None:
            self.set_seeds(per_env_seeds(seed, self.batch_size[0], self.device))

    def set_seed(self, seed=None, static_seed: bool = False):
        """Seed env b's random stream with ``seed + b`` and reset all counters to 0.

        So env b of a batch seeded ``s`` draws exactly what a single env seeded ``s + b``
        draws. ``seed`` may also be B ints, one per env (as :meth:`set_seeds`);
        ``seed=None`` leaves the streams as they are. Returns the next free seed,
        ``seed + B`` (``seed`` itself with ``static_seed=True`` or per-env seeds), for the
        next env created. The current episode's cells are kept; ``env.reset(seed=s)``
        seeds and starts afresh in one call.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), goals=(2, 2), batch_size=3)
            >>> env.set_seed(10)
            13
            >>> env.state.rng_seed.tolist(), env.state.rng_counter.tolist()
            ([10, 11, 12], [0, 0, 0])
        """
        self._set_seed(seed)
        if seed is None or static_seed or not isinstance(seed, int):
            return seed
        return int(seed) + self.batch_size[0]

    def set_seeds(self, seeds) -> None:
        """Set explicit per-env seeds (B ints: a tensor or a list) and reset the counters.

        (An int ``s`` means ``s + b`` for env b, as in :meth:`set_seed`.)

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), goals=(2, 2), batch_size=2)
            >>> env.set_seeds(torch.tensor([7, 3]))
            >>> env.state.rng_seed.tolist()
            [7, 3]
        """
        seeds = per_env_seeds(seeds, self.batch_size[0], self.device)
        self._state = self._state._replace(rng_seed=seeds.clone(), rng_counter=torch.zeros_like(seeds))
        self._unseeded_in = None

    # ------------------------------------------------------------------ device

    def to(self, device) -> "GridWorldEnv":
        """Move the env (specs, problem and state) to ``device``.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
            >>> env.to("cpu").state.cell.device.type
            'cpu'
        """
        device = torch.device(device)
        out = super().to(device)
        self._problem = self._problem.to(device)
        self._derive()
        self._state = EnvState(*(t.to(device) for t in self._state))
        return out

    # ------------------------------------------------------------------ helpers

    def cell_to_xy(self, cell) -> torch.Tensor:
        """(x, y) int64 ``[..., 2]`` of flat cells ``[...]``.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1))
            >>> env.cell_to_xy(torch.tensor([4])).tolist(), env.cell_to_xy(env.problem.goal_cell).tolist()
            ([[1, 1]], [[2, 1]])
        """
        return self._problem.cell_to_xy(torch.as_tensor(cell, dtype=torch.int64, device=self.device))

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
        return xy[..., 1] * self.width + xy[..., 0]

    def render(self, index: int = 0, mode: str = "rgb", paths=None, **kwargs):
        """Picture of env ``index``: its map, agent, episode start and goal, plus ``paths``.

        ``mode="rgb"`` returns :func:`iql_torch.world.render_rgb`'s uint8 array (extra
        keyword arguments such as ``scale`` are passed on), ``mode="ascii"`` a string from
        :func:`iql_torch.world.render_ascii`.

        Example:
            >>> import torch
            >>> env = GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1))
            >>> print(env.render(mode="ascii"))
            A..
            ..G
        """
        B = self.batch_size[0]
        if not 0 <= index < B:
            raise IndexError(f"index {index} is out of range for a batch of {B} envs")
        p, s = self._problem, self._state
        cells = dict(
            agent=self._xy[s.cell[index]].tolist(),
            start=self._xy[s.episode_start[index]].tolist(),
            goal=self._xy[s.goal[index]].tolist(),
            paths=paths,
        )
        obstacles = p.obstacles[p.map_index[index]]
        if mode == "rgb":
            return render_rgb(obstacles, **cells, **kwargs)
        if mode == "ascii":
            return render_ascii(obstacles, **cells, **kwargs)
        raise ValueError(f"mode must be 'rgb' or 'ascii', got {mode!r}")

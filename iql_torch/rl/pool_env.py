"""A batch of grid envs that draw their map, start and goal at every reset from a map pool.

:class:`MapPoolEnv` is a :class:`~iql_torch.rl.GridWorldEnv` whose maps are per-env state:
each env has its own current map (``problem.obstacles`` [B, H, W] and its move tables
``problem.tables``, one map per env, ``problem.map_index = arange(B)``), replaced at each
of its resets by a draw from a pool (:mod:`iql_torch.world.pools`: random maps, or map
files with their scenario rows) on its own ``(seed, counter)`` stream. So env b of a
batch seeded ``s`` is the single env seeded ``s + b``, map for map. The step is the base
env's (:func:`iql_torch.core.grid.transition` on those tables).

Besides the base env's keys, every observation carries the map as channels, ``"map"``
bool ``[B, 3, H, W]``: obstacles (True = blocked), the goal's cell, the agent's cell
(:func:`map_channels`; a ``Binary`` spec).

Memory: the tables take ``B * H * W * A * 10`` bytes (int64 next cells, bool legal moves
and the action-mask copy): 21 MB for 256 envs on 32x32 maps with 8 moves. A reset
rebuilds the tables of the reset envs only (:func:`iql_torch.core.grid.build_tables`,
batched) and writes them into their rows.

The fused and native trainers and ``TrainResult`` refuse such a problem (its
``problem.map_pool`` is set): they run fixed maps.

Example:
    >>> import torch
    >>> from torchrl.envs.utils import check_env_specs
    >>> env = MapPoolEnv("random:5x6:0.2", batch_size=3, seed=0)
    >>> check_env_specs(env)
    >>> td = env.reset(seed=0)                         # counters back to 0: the maps env was built with
    >>> td["map"].shape, td["map"].dtype, td["map"][:, 1].sum((1, 2)).tolist()
    (torch.Size([3, 3, 5, 6]), torch.bool, [1, 1, 1])
    >>> alone = MapPoolEnv("random:5x6:0.2", batch_size=1, seed=2).reset()
    >>> torch.equal(alone["map"][0], td["map"][2]), alone["goal"][0].tolist() == td["goal"][2].tolist()
    (True, True)
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary
from torchrl.envs import EnvBase, Transform

from iql_torch.core.grid import build_tables
from iql_torch.train import per_env_seeds
from iql_torch.world import GridProblem, MapFilePool, RandomMapPool, parse_pool

from .env import EnvState, GridWorldEnv, unseeded_base
from .keys import resolve_keys
from .specs import grid_specs

__all__ = ["MapPoolEnv", "MapObservation", "map_channels"]


def map_channels(obstacles: torch.Tensor, goal: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
    """bool [B, 3, H, W]: obstacles (True = blocked), the goal's cell and the agent's cell.

    ``obstacles`` bool [B, H, W]; ``goal``, ``cell`` flat cells int64 [B]. (Bool, not float:
    a quarter of the memory in a replay buffer; the networks convert it.)

    Example:
        >>> obs = torch.tensor([[[False, True], [False, False]]])
        >>> map_channels(obs, torch.tensor([3]), torch.tensor([0])).int().tolist()
        [[[[0, 1], [0, 0]], [[0, 0], [0, 1]], [[1, 0], [0, 0]]]]
    """
    B, H, W = obstacles.shape
    out = torch.zeros(B, 3, H * W, dtype=torch.bool, device=obstacles.device)
    out[:, 0] = obstacles.reshape(B, H * W)
    rows = torch.arange(B, device=obstacles.device)
    out[rows, 1, goal] = True
    out[rows, 2, cell] = True
    return out.view(B, 3, H, W)


class MapPoolEnv(GridWorldEnv):
    """B grid envs, each drawing its map, start and goal from ``pool`` at every reset.

    Args:
        pool: a :class:`~iql_torch.world.RandomMapPool`, a
            :class:`~iql_torch.world.MapFilePool` or a spec for
            :func:`~iql_torch.world.parse_pool` (``"random:16x16:0.2"``, a folder or a
            comma-separated list of ``.map`` files). The pool's ``n_actions`` and
            ``corner_cutting`` are the env's move rules.
        batch_size: the number of envs B (an int).
        reward, max_steps, slip_prob, seed, device: as :class:`GridWorldEnv`'s
            (``max_steps`` defaults to ``4 * H * W``).
        map_key: the key of the map channels (default ``"map"``).

    Random numbers: a reset draws the map and the pair at the env's current counter
    without ticking it (lanes ``MAP_CELL``, ``MAP_GOAL``, ``MAP_START``, ``MAP_ROW``); a
    step is the base env's. The env is built with the maps of counter 0 (what the first
    ``reset()`` draws again). :attr:`map_counter` is the counter each env's current map
    was drawn at and :attr:`map_row` its file-pool row (-1 for random maps), so a map can
    be drawn again from ``(rng_seed, map_counter)``.

    Example:
        >>> env = MapPoolEnv("random:4x4:0.0", batch_size=2, seed=5)
        >>> td = env.reset()
        >>> td["map"][:, 0].sum().item(), env.problem.obstacles.shape, env.problem.map_index.tolist()
        (0, torch.Size([2, 4, 4]), [0, 1])
    """

    def __init__(self, pool, batch_size: int = 1, *, reward="octile", max_steps=None, slip_prob=0.0, seed=None,
                 device=None, map_key: str = "map"):
        pool = parse_pool(pool)
        if not isinstance(pool, (RandomMapPool, MapFilePool)):
            raise TypeError(f"pool must be a RandomMapPool, a MapFilePool or a pool spec, got {type(pool).__name__}")
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
        if not isinstance(map_key, str) or not map_key:
            raise ValueError(f"map_key must be a non-empty string, got {map_key!r}")
        B = batch_size
        seeds = per_env_seeds(unseeded_base() if seed is None else seed, B)
        zeros = torch.zeros(B, dtype=torch.int64)
        d = pool.draw(seeds, zeros)
        W = pool.width
        xy = lambda c: torch.stack((c % W, torch.div(c, W, rounding_mode="floor")), -1)  # noqa: E731
        dev = None if device is None else torch.device(device)
        problem = GridProblem.build(
            d.obstacles.clone().to(dev), xy(d.start), xy(d.goal), B, n_actions=pool.n_actions,
            corner_cutting=pool.corner_cutting, reward=reward, max_steps=max_steps, slip_prob=slip_prob, device=dev,
        )
        dev = problem.device
        minus = torch.full((B,), -1, dtype=torch.int64, device=dev)
        problem = dataclasses.replace(problem, start_cell=minus, goal_cell=minus.clone(), map_pool=pool,
                                      map_names=[None] * B)
        EnvBase.__init__(self, device=dev, batch_size=torch.Size([B]))
        self._problem = problem
        self._pool = pool
        self._map_key = map_key
        self._derive()
        seeds, zeros = seeds.to(dev), zeros.to(dev)
        start, goal = d.start.to(dev), d.goal.to(dev)
        self._state = EnvState(cell=start, t=zeros, rng_seed=seeds, rng_counter=zeros, episode_start=start, goal=goal)
        self._map_counter = zeros.clone()
        self._map_row = d.row.to(dev)
        H = pool.height
        obs, self.action_spec, self.reward_spec, self.full_done_spec = grid_specs(B, H, W, pool.n_actions, dev)
        obs[map_key] = Binary(n=W, shape=(B, 3, H, W), dtype=torch.bool, device=dev)
        self.observation_spec = obs

    # ------------------------------------------------------------------ views

    @property
    def pool(self):
        """The map pool the envs draw from.

        Example:
            >>> MapPoolEnv("random:3x3:0.1").pool.spec
            'random:3x3:0.1'
        """
        return self._pool

    @property
    def map_key(self) -> str:
        """The key of the map channels."""
        return self._map_key

    @property
    def map_counter(self) -> torch.Tensor:
        """int64 [B]: the counter at which each env's current map was drawn.

        Example:
            >>> env = MapPoolEnv("random:3x3:0.1", batch_size=2)
            >>> _ = env.reset(); env.map_counter.tolist()
            [0, 0]
        """
        return self._map_counter

    @property
    def map_row(self) -> torch.Tensor:
        """int64 [B]: each env's current row of a :class:`~iql_torch.world.MapFilePool` (-1 for random maps)."""
        return self._map_row

    # ------------------------------------------------------------------ reset

    def _install(self, idx: torch.Tensor, obstacles: torch.Tensor) -> None:
        """Write the maps of envs ``idx`` and their move tables into the problem's rows."""
        p = self._problem
        t = build_tables(obstacles, p.n_actions, p.tables.corner_cutting)
        p.obstacles[idx] = obstacles
        p.tables.next_cell[idx] = t.next_cell
        p.tables.legal[idx] = t.legal
        p.tables.free[idx] = t.free
        self._mask_tables.legal[idx] = t.legal | ~t.legal.any(-1, keepdim=True)

    def _fill(self, cell, source):
        source[self._map_key] = map_channels(self._problem.obstacles, self._state.goal, cell)
        return super()._fill(cell, source)

    def _start_episodes(self, mask: torch.Tensor | None) -> None:
        """New episodes for the envs in ``mask`` (None: all): a map, start and goal drawn for each."""
        s = self._state
        B = self.batch_size[0]
        if mask is None:
            idx = torch.arange(B, device=self.device)
        else:
            idx = mask.to(torch.bool).nonzero().squeeze(-1)
        cell, t, start, goal = s.cell.clone(), s.t.clone(), s.episode_start.clone(), s.goal.clone()
        if idx.numel():
            d = self._pool.draw(s.rng_seed[idx], s.rng_counter[idx])
            self._install(idx, d.obstacles.to(self.device))
            cell[idx], start[idx], goal[idx], t[idx] = d.start.to(self.device), d.start.to(self.device), \
                d.goal.to(self.device), 0
            self._map_counter = self._map_counter.index_put((idx,), s.rng_counter[idx])
            self._map_row = self._map_row.index_put((idx,), d.row.to(self.device))
        self._state = s._replace(cell=cell, t=t, episode_start=start, goal=goal)

    def restore(self, state: EnvState, moved: torch.Tensor | None = None, map_counter=None) -> None:
        """Resume from a snapshot (:attr:`state` and :attr:`map_counter`, e.g. from a checkpoint).

        As :meth:`GridWorldEnv.restore`, and each env's map is drawn again from its
        ``(state.rng_seed, map_counter)`` (the draw is a pure function of the two), so its
        map, file-pool row and move tables are the snapshot's. ``map_counter`` None: the
        maps stay as they are (only right if they are the snapshot's).

        Example:
            >>> env = MapPoolEnv("random:5x5:0.3", batch_size=2, seed=3)
            >>> td = env.reset()
            >>> for _ in range(30):
            ...     td = env.step_and_maybe_reset(td.set("action", td["action_mask"].float().argmax(-1)))[1]
            >>> other = MapPoolEnv("random:5x5:0.3", batch_size=2, seed=3)
            >>> other.restore(env.state, map_counter=env.map_counter)
            >>> back = other.reset()
            >>> torch.equal(back["map"], td["map"]), torch.equal(other.map_counter, env.map_counter)
            (True, True)
        """
        super().restore(state, moved)
        if map_counter is None:
            return
        counter = torch.as_tensor(map_counter, dtype=torch.int64).to(self.device).reshape(-1)
        B = self.batch_size[0]
        if counter.shape[0] != B:
            raise ValueError(f"MapPoolEnv.restore: map_counter must hold {B} counters, got {counter.shape[0]}")
        d = self._pool.draw(self._state.rng_seed.cpu(), counter.cpu())
        self._install(torch.arange(B, device=self.device), d.obstacles.to(self.device))
        self._map_counter = counter.clone()
        self._map_row = d.row.to(self.device)

    def to(self, device) -> "MapPoolEnv":
        """Move the env (specs, problem, state and map bookkeeping) to ``device``.

        Example:
            >>> MapPoolEnv("random:3x3:0.1").to("cpu").map_counter.device.type
            'cpu'
        """
        out = super().to(device)
        self._map_counter = self._map_counter.to(device)
        self._map_row = self._map_row.to(device)
        return out


class MapObservation(Transform):
    """The map channels (:func:`map_channels`) for a fixed-map :class:`GridWorldEnv`, as a TorchRL transform.

    So a map-conditioned network (:class:`~iql_torch.rl.ConvQ`, :class:`~iql_torch.rl.VINQ`)
    runs on an env whose maps never change (one map, pools of pairs). It keeps each env's
    map (``obstacles`` bool [B, H, W]) and writes ``"map"`` bool [B, 3, H, W] from the
    ``"position"`` and ``"goal"`` of every reset and step. (:class:`MapPoolEnv` emits the
    channels itself: its maps change.)

    Args:
        obstacles: bool [B, H, W], each env's map (:meth:`for_env` reads it off an env).
        in_keys, out_keys: for the roles ``("position", "goal")`` and ``("map",)``.

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl.envs.utils import check_env_specs
        >>> base = GridWorldEnv(torch.tensor([[False, True], [False, False]]), starts=(0, 0), goals=(1, 1), batch_size=2)
        >>> env = TransformedEnv(base, MapObservation.for_env(base))
        >>> check_env_specs(env)
        >>> env.reset()["map"][0].int().tolist()
        [[[0, 1], [0, 0]], [[0, 0], [0, 1]], [[1, 0], [0, 0]]]
    """

    def __init__(self, obstacles: torch.Tensor, in_keys=None, out_keys=None):
        if not isinstance(obstacles, torch.Tensor) or obstacles.dtype != torch.bool or obstacles.dim() != 3:
            raise TypeError("MapObservation: obstacles must be a bool tensor [B, H, W] (True = blocked)")
        super().__init__(in_keys=resolve_keys(("position", "goal"), in_keys, "MapObservation in_keys"),
                         out_keys=resolve_keys(("map",), out_keys, "MapObservation out_keys"))
        self.register_buffer("obstacles", obstacles.clone())

    @classmethod
    def for_env(cls, env: GridWorldEnv, **keys) -> "MapObservation":
        """The transform for ``env``'s maps (``env.problem.obstacles[env.problem.map_index]``).

        Raises a ``ValueError`` for a :class:`MapPoolEnv` (its maps change; it emits the channels).
        """
        if isinstance(env, MapPoolEnv):
            raise ValueError("MapObservation: a MapPoolEnv emits its map channels itself (its maps change)")
        p = env.problem
        return cls(p.obstacles[p.map_index], **keys)

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        pos, goal = td.get(self.in_keys[0]), td.get(self.in_keys[1])
        B, H, W = self.obstacles.shape
        if pos.shape != (B, 2):
            raise ValueError(f"MapObservation: {self.in_keys[0]!r} must be (x, y) [{B}, 2], got {tuple(pos.shape)}")
        cell = pos[:, 1] * W + pos[:, 0]
        return td.set(self.out_keys[0], map_channels(self.obstacles, goal[:, 1] * W + goal[:, 0], cell))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict)

    def transform_observation_spec(self, observation_spec):
        """Add the ``"map"`` spec (``Binary``, bool [B, 3, H, W])."""
        B, H, W = self.obstacles.shape
        observation_spec[self.out_keys[0]] = Binary(n=W, shape=(B, 3, H, W), dtype=torch.bool,
                                                    device=observation_spec.device)
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The channels for a tensordict holding ``position`` and ``goal`` (outside an env)."""
        return self._write(tensordict)

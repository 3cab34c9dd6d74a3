"""Gymnasium environments over :class:`~iql_torch.rl.GridWorldEnv`: the door for Gymnasium and SB3 code.

Needs the ``gymnasium`` extra; ``import iql_torch`` never imports it. Both classes step a
:class:`~iql_torch.rl.GridWorldEnv`, so dynamics, rewards, termination, truncation (``max_steps``),
slips and random streams are the library's own. :class:`GridGymEnv` is one task (batch 1);
:class:`GridVectorEnv` is ``num_envs`` tasks with Gymnasium's next-step autoreset (the step after
an episode ends resets that env, ignores its action and reports reward 0, no done flags).
docs/gymnasium.md describes the spaces (``observation="xy"`` or ``"cell"``), the action masks and
seeding (before any ``reset(seed=...)``, the ``seed`` keyword's stream or the env's own).

Example:
    >>> from iql_torch.world import load_shipped
    >>> grid, _ = load_shipped("empty-8-8")
    >>> env = GridGymEnv(grid, start=(0, 0), goal=(2, 1))
    >>> obs, info = env.reset(seed=0)
    >>> obs.tolist(), info["action_mask"].tolist()
    ([0, 0, 2, 1], [True, False, False, False, False, False, True, True])
    >>> obs, reward, terminated, truncated, info = env.step(7)     # south-east
    >>> obs.tolist(), round(reward, 4), terminated, truncated
    ([1, 1, 2, 1], -1.4142, False, False)
    >>> env.step(0)[1:3]                                            # east, onto the goal
    (-1.0, True)
"""

from __future__ import annotations

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from tensordict import TensorDict

from iql_torch.rl import GridWorldEnv

__all__ = ["GridGymEnv", "GridVectorEnv", "OBSERVATIONS"]

OBSERVATIONS = ("xy", "cell")
_RENDER_MODES = ["ansi", "rgb_array"]
_KEYS = ("observation", "position", "goal", "action_mask")  # what the observations are read from


class _Grid:
    """A GridWorldEnv of ``n`` tasks and the numpy views Gymnasium wants of it."""

    def __init__(self, grid_map, start, goal, n, observation, render_mode, env_kwargs):
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {list(OBSERVATIONS)}, got {observation!r}")
        if render_mode is not None and render_mode not in _RENDER_MODES:
            raise ValueError(f"render_mode must be None or one of {_RENDER_MODES}, got {render_mode!r}")
        self.render_mode = render_mode
        self.env = GridWorldEnv(grid_map, starts=start, goals=goal, batch_size=n, **env_kwargs)
        self.observation = observation
        h, w = self.env.height, self.env.width
        self.space = spaces.Discrete(h * w) if observation == "cell" else spaces.MultiDiscrete([w, h, w, h])
        self.n = n
        self.last = None

    def seed(self, seed) -> None:
        if seed is not None:
            self.env.set_seed(seed)

    def reset(self, mask=None) -> TensorDict:
        """All envs, or those in ``mask`` (the others keep their last observation)."""
        if mask is None or self.last is None:
            self.last = self.env.reset()
            return self.last
        m = torch.as_tensor(mask).reshape(self.n)
        new = self.env.reset(TensorDict({"_reset": m.reshape(self.n, 1)}, batch_size=[self.n]))
        keep = self.last
        self.last = TensorDict(
            {k: torch.where(m.reshape((self.n,) + (1,) * (keep[k].dim() - 1)), new[k], keep[k]) for k in _KEYS},
            batch_size=[self.n],
        )
        return self.last

    def step(self, actions, stepped=None) -> TensorDict:
        a = torch.as_tensor(np.asarray(actions)).reshape(self.n)
        td = TensorDict({"action": a}, batch_size=[self.n])
        if stepped is not None:
            td["_step"] = torch.as_tensor(stepped).reshape(self.n)
        self.last = self.env.step(td)["next"]
        return self.last

    def obs(self, td: TensorDict) -> np.ndarray:
        if self.observation == "cell":
            return td["observation"].numpy().astype(np.int64)
        return torch.cat((td["position"], td["goal"]), -1).numpy().astype(np.int64)

    @staticmethod
    def mask(td: TensorDict) -> np.ndarray:
        return td["action_mask"].numpy().copy()

    def render(self):
        """The first env's picture in the render mode (None without one)."""
        if self.render_mode is None:
            return None
        return self.env.render(0, mode="ascii" if self.render_mode == "ansi" else "rgb")


class GridGymEnv(gymnasium.Env):
    """One grid path-planning task as a ``gymnasium.Env`` (docs/gymnasium.md describes the spaces).

    Args:
        grid_map: a :class:`~iql_torch.world.GridMap` or a bool tensor ``[H, W]`` (True = blocked).
        start, goal: ``(x, y)`` cells; ``None``: drawn every episode as GridWorldEnv draws them.
        observation: ``"xy"`` (default) or ``"cell"``.
        render_mode: ``None``, ``"ansi"`` (the map as text) or ``"rgb_array"``.
        **env_kwargs: passed on to :class:`~iql_torch.rl.GridWorldEnv` (``n_actions``,
            ``corner_cutting``, ``reward``, ``max_steps``, ``slip_prob``, ``seed``, ``pairs``).

    Example:
        >>> import torch
        >>> from gymnasium.utils.env_checker import check_env
        >>> env = GridGymEnv(torch.zeros(3, 4, dtype=torch.bool), goal=(3, 2), observation="cell", n_actions=4)
        >>> env.observation_space, env.action_space
        (Discrete(12), Discrete(4))
        >>> check_env(env, skip_render_check=True)
        >>> env.reset(seed=5)[0] == env.reset(seed=5)[0]
        True
    """

    metadata = {"render_modes": _RENDER_MODES, "render_fps": 4}

    def __init__(self, grid_map, start=None, goal=None, *, observation: str = "xy", render_mode=None, **env_kwargs):
        self._grid = _Grid(grid_map, start, goal, 1, observation, render_mode, env_kwargs)
        self.observation_space = self._grid.space
        self.action_space = spaces.Discrete(self._grid.env.n_actions)
        self.render_mode = render_mode

    @property
    def grid_env(self) -> GridWorldEnv:
        """The :class:`~iql_torch.rl.GridWorldEnv` (batch 1) this env steps.

        Example:
            >>> import torch
            >>> GridGymEnv(torch.zeros(2, 3, dtype=torch.bool), start=(0, 0), goal=(2, 1)).grid_env.n_cells
            6
        """
        return self._grid.env

    def _out(self, td):
        obs = self._grid.obs(td)
        return (int(obs[0]) if self._grid.observation == "cell" else obs[0]), {"action_mask": self._grid.mask(td)[0]}

    def reset(self, *, seed=None, options=None):
        """Start an episode; ``seed`` seeds the env's stream first. Returns ``(observation, info)``.

        Example:
            >>> import torch
            >>> env = GridGymEnv(torch.zeros(3, 3, dtype=torch.bool), goal=(2, 2), observation="cell")
            >>> [env.reset(seed=1)[0], env.reset()[0]] == [env.reset(seed=1)[0], env.reset()[0]]
            True
        """
        super().reset(seed=seed)
        self._grid.seed(seed)
        return self._out(self._grid.reset())

    def step(self, action):
        """One move: ``(observation, reward, terminated, truncated, info)``.

        Example:
            >>> import torch
            >>> env = GridGymEnv(torch.zeros(1, 3, dtype=torch.bool), start=(0, 0), goal=(2, 0), max_steps=1)
            >>> _ = env.reset()
            >>> env.step(4)[1:4]                     # west, off the grid: a bump (-1 - 5), then the step cap
            (-6.0, False, True)
        """
        td = self._grid.step([int(action)])
        obs, info = self._out(td)
        return obs, float(td["reward"][0, 0]), bool(td["terminated"][0, 0]), bool(td["truncated"][0, 0]), info

    def action_masks(self) -> np.ndarray:
        """The legal headings now (bool ``[A]``), the name sb3-contrib's maskable algorithms call.

        Example:
            >>> import torch
            >>> env = GridGymEnv(torch.zeros(1, 2, dtype=torch.bool), start=(0, 0), goal=(1, 0), n_actions=4)
            >>> _ = env.reset(); env.action_masks().tolist()
            [True, False, False, False]
        """
        e = self._grid.env
        return e.problem.tables.legal[e.problem.map_index[0], e.state.cell[0]].numpy().copy()

    def render(self):
        """The env's picture: text (``"ansi"``) or a uint8 ``[H', W', 3]`` array (``"rgb_array"``).

        Example:
            >>> import torch
            >>> env = GridGymEnv(torch.zeros(2, 3, dtype=torch.bool), start=(0, 0), goal=(2, 1), render_mode="ansi")
            >>> _ = env.reset(); print(env.render())
            A..
            ..G
        """
        return self._grid.render()


class GridVectorEnv(VectorEnv):
    """``num_envs`` grid tasks as one ``gymnasium.vector.VectorEnv`` over a batched GridWorldEnv.

    Arguments as :class:`GridGymEnv`'s, plus ``num_envs``; ``start`` / ``goal`` may also be
    one ``(x, y)`` per env. Autoreset is Gymnasium's next-step mode. ``reset(seed=s)``
    seeds env b with ``s + b`` (or ``seed`` a list of ``num_envs`` ints);
    ``reset(options={"reset_mask": mask})`` resets only the envs in the bool mask.

    Example:
        >>> import torch
        >>> envs = GridVectorEnv(torch.zeros(1, 3, dtype=torch.bool), num_envs=2, start=(0, 0), goal=(1, 0))
        >>> obs, info = envs.reset(seed=0)
        >>> obs.tolist(), envs.single_action_space
        ([[0, 0, 1, 0], [0, 0, 1, 0]], Discrete(8))
        >>> obs, reward, terminated, truncated, info = envs.step([0, 4])   # east to the goal; west: a bump
        >>> reward.tolist(), terminated.tolist()
        ([-1.0, -6.0], [True, False])
        >>> obs, reward, terminated, truncated, info = envs.step([4, 0])   # env 0 autoresets
        >>> obs.tolist(), reward.tolist(), terminated.tolist()
        ([[0, 0, 1, 0], [1, 0, 1, 0]], [0.0, -1.0], [False, True])
    """

    metadata = {"render_modes": _RENDER_MODES, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, grid_map, num_envs: int = 1, start=None, goal=None, *, observation: str = "xy",
                 render_mode=None, **env_kwargs):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        self._grid = _Grid(grid_map, start, goal, num_envs, observation, render_mode, env_kwargs)
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.single_observation_space = self._grid.space
        self.single_action_space = spaces.Discrete(self._grid.env.n_actions)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._autoreset = np.zeros(num_envs, dtype=bool)

    @property
    def grid_env(self) -> GridWorldEnv:
        """The batched :class:`~iql_torch.rl.GridWorldEnv` these envs step.

        Example:
            >>> import torch
            >>> GridVectorEnv(torch.zeros(2, 2, dtype=torch.bool), 3, goal=(1, 1)).grid_env.batch_size
            torch.Size([3])
        """
        return self._grid.env

    def reset(self, *, seed=None, options=None):
        """Reset every env (or those in ``options["reset_mask"]``): ``(observations, infos)``.

        Example:
            >>> import torch
            >>> envs = GridVectorEnv(torch.zeros(3, 3, dtype=torch.bool), 2, goal=(2, 2), observation="cell")
            >>> envs.reset(seed=4)[0].tolist() == envs.reset(seed=4)[0].tolist()
            True
        """
        super().reset(seed=seed if isinstance(seed, int) else None)
        self._grid.seed(seed)
        mask = None if options is None else options.get("reset_mask")
        if mask is not None:
            mask = np.asarray(mask, dtype=bool).reshape(self.num_envs)
            self._autoreset &= ~mask
        else:
            self._autoreset[:] = False
        td = self._grid.reset(mask)
        return self._grid.obs(td), {"action_mask": self._grid.mask(td)}

    def step(self, actions):
        """One move in every env (envs whose episode ended last step reset instead).

        Returns ``(observations, rewards, terminations, truncations, infos)``, numpy arrays
        with ``num_envs`` rows; ``infos["action_mask"]`` is bool ``[num_envs, A]``.

        Example:
            >>> import torch
            >>> envs = GridVectorEnv(torch.zeros(2, 2, dtype=torch.bool), 2, start=(0, 0), goal=(1, 1))
            >>> _ = envs.reset()
            >>> envs.step([7, 6])[1].tolist()                       # the diagonal, then one row down
            [-1.4142135381698608, -1.0]
        """
        auto = self._autoreset
        n = self.num_envs
        if auto.all():
            reward = np.zeros(n, dtype=np.float32)
            terminated = truncated = np.zeros(n, dtype=bool)
        else:
            td = self._grid.step(actions, stepped=~auto if auto.any() else None)
            reward = td["reward"].reshape(n).numpy().copy()
            terminated = td["terminated"].reshape(n).numpy().copy()
            truncated = td["truncated"].reshape(n).numpy().copy()
        if auto.any():
            td = self._grid.reset(auto.copy())
        self._autoreset = terminated | truncated
        return self._grid.obs(td), reward, terminated, truncated.copy(), {"action_mask": self._grid.mask(td)}

    def render(self):
        """The first env's picture (as :meth:`GridGymEnv.render`), or None without a render mode.

        Example:
            >>> import torch
            >>> envs = GridVectorEnv(torch.zeros(1, 2, dtype=torch.bool), 2, start=(0, 0), goal=(1, 0), render_mode="ansi")
            >>> _ = envs.reset(); print(envs.render())
            AG
        """
        return self._grid.render()

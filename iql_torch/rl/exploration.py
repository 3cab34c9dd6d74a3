"""Exploration as policy modules over action values (like TorchRL's ``EGreedyModule``).

The modules call :class:`iql_torch.learn.Explorer`, the one implementation of action
selection that the fused trainer uses too. They read the per-env random-stream key
``"rng"`` (the :class:`~iql_torch.rl.GridWorldEnv`'s, published by the
:class:`~iql_torch.rl.EpisodeTracking` transform: it is no observation) and the episode
state (``"episode"``, ``"converged"``, ``"visits"``, ``"prev_action"``) that transform writes; ``in_keys`` / ``out_keys`` rename them
(see :mod:`iql_torch.rl.keys`). Under ``ExplorationType.DETERMINISTIC`` (or MODE / MEAN)
they act greedily.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from iql_torch.learn import ALGOS, AlgoConfig, Explorer, resolve_algos
from iql_torch.core.choices import Schedule
from iql_torch.core.explore import HeuristicRules, masked_argmax

from .keys import require_keys, resolve_keys

__all__ = ["Exploration", "EpsilonGreedy", "StagedExploration", "FrameEpsilon"]

# who writes each role's key (named in the error when a key is missing)
_WRITERS = {"action_value": "the Q module (TabularQ or a network writing 'action_value')", "action_mask": "GridWorldEnv",
            "observation": "GridWorldEnv", "goal": "GridWorldEnv", "rng": "EpisodeTracking", "episode": "EpisodeTracking",
            "converged": "EpisodeTracking", "visits": "EpisodeTracking", "prev_action": "EpisodeTracking"}


class Exploration(TensorDictModuleBase):
    """Epsilon-greedy / staged action selection for a batch of tabular learners.

    Args:
        algos: one name or :class:`~iql_torch.learn.AlgoConfig`, or one per env.
        batch: the number of envs (needed when ``algos`` is a single one).
        width: the grid's width (to turn ``"goal"`` (x, y) into a cell).
        n_actions: 4 or 8.
        rules: the heuristic rule set for configs with ``heuristic=True``.
        in_keys: the keys read, for the roles :attr:`IN_ROLES` = ``("action_value",
            "action_mask", "observation", "goal", "rng", "episode", "converged", "visits",
            "prev_action")``; default: the role names.
        out_keys: the key written, for the role ``"action"``; default ``["action"]``.

    Example:
        >>> ex = Exploration(["cql", "iql"], width=5)
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"episode": torch.tensor([1, 4]), "converged": torch.tensor([False, False])}, [2])
        >>> ex.epsilon(td).tolist()            # CQL: 0.995 ** 0; IQL: stage 2, 1 / 4
        [1.0, 0.25]
        >>> Exploration("cql", batch=2, width=5, in_keys={"visits": "n_visits"}, out_keys="move").out_keys
        ['move']
    """

    IN_ROLES = ("action_value", "action_mask", "observation", "goal", "rng", "episode", "converged", "visits",
                "prev_action")
    OUT_ROLES = ("action",)

    def __init__(
        self,
        algos: "str | AlgoConfig | Sequence[str | AlgoConfig]",
        *,
        batch: int | None = None,
        width: int,
        n_actions: int = 8,
        rules: HeuristicRules | None = None,
        device=None,
        in_keys=None,
        out_keys=None,
    ):
        super().__init__()
        if batch is None:
            if isinstance(algos, (str, AlgoConfig)):
                raise ValueError("give batch= when one algorithm is shared by all envs")
            batch = len(algos)
        self.configs = resolve_algos(algos, batch)
        self.explorer = Explorer(self.configs, n_actions, rules, device)
        self.width = width
        self._set_keys(in_keys, out_keys)

    def _set_keys(self, in_keys, out_keys) -> None:
        self.in_keys = resolve_keys(self.IN_ROLES, in_keys, f"{type(self).__name__} in_keys")
        self.out_keys = resolve_keys(self.OUT_ROLES, out_keys, f"{type(self).__name__} out_keys")
        self._in = dict(zip(self.IN_ROLES, self.in_keys))
        self._writers = {self._in[r]: w for r, w in _WRITERS.items()}

    def _require(self, td: TensorDictBase, roles) -> None:
        require_keys(td, [self._in[r] for r in roles], type(self).__name__, self._writers)

    @property
    def action_key(self):
        """The key the chosen action is written to (``out_keys[0]``).

        Example:
            >>> EpsilonGreedy(batch=1, width=3, out_keys=["move"]).action_key
            'move'
        """
        return self.out_keys[0]

    def epsilon(self, td: TensorDictBase) -> torch.Tensor:
        """Each env's current epsilon, read off the episode state in ``td``.

        Example:
            >>> from tensordict import TensorDict
            >>> ex = Exploration("iql", batch=2, width=3)       # stage 3 after convergence: eps_final
            >>> td = TensorDict({"episode": torch.tensor([10, 10]), "converged": torch.tensor([False, True])}, [2])
            >>> [round(e, 3) for e in ex.epsilon(td).tolist()]
            [0.1, 0.001]
        """
        self._require(td, ("episode", "converged"))
        return self.explorer.epsilon(td[self._in["episode"]], td[self._in["converged"]])

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """Write each env's action into ``td`` (greedy under a deterministic exploration type).

        Example:
            >>> from tensordict import TensorDict
            >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
            >>> m = EpsilonGreedy(batch=1, width=3, n_actions=4)
            >>> td = TensorDict({"action_value": torch.tensor([[0., 0., 5., 1.]]),
            ...                  "action_mask": torch.tensor([[True, True, False, True]])}, [1])
            >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
            ...     m(td)["action"].tolist()                 # the best legal move
            [3]
        """
        k = self._in
        greedy = exploration_type() in (ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN)
        self._require(td, ("action_value", "action_mask") if greedy else self.IN_ROLES)
        q = td[k["action_value"]]
        legal = td[k["action_mask"]]
        if greedy:
            td.set(self.action_key, masked_argmax(q, legal))
            return td
        action = self._act(q, legal, td[k["observation"]], td[k["goal"]], td[k["rng"]], td[k["prev_action"]],
                           td[k["visits"]], self.epsilon(td))
        td.set(self.action_key, action)
        return td

    def _act(self, q, legal, observation, goal, rng, prev_action, visits, eps, draws=None) -> torch.Tensor:
        """The exploring choice from the tensors :meth:`forward` reads (``goal`` (x, y), ``rng`` (seed, counter);
        ``draws``: the explorer's draws for ``rng``, when made beforehand)."""
        if draws is None:
            draws = self.explorer.draws(rng[..., 0], rng[..., 1])
        return self.explorer.select_drawn(q, legal, observation, goal[..., 1] * self.width + goal[..., 0],
                                          self.width, prev_action, visits, eps, draws)


class EpsilonGreedy(Exploration):
    """Plain epsilon-greedy with a schedule over episodes (constant, linear, multiplicative, inverse).

    Example:
        >>> from tensordict import TensorDict
        >>> m = EpsilonGreedy(Schedule("constant", eps0=0.0), batch=2, width=3, n_actions=4)
        >>> td = TensorDict({"action_value": torch.tensor([[0., 1., 0., 0.], [2., 0., 0., 0.]]),
        ...     "action_mask": torch.ones(2, 4, dtype=torch.bool), "observation": torch.tensor([0, 1]),
        ...     "goal": torch.tensor([[2, 2], [2, 2]]), "rng": torch.zeros(2, 2, dtype=torch.int64),
        ...     "episode": torch.tensor([1, 1]), "converged": torch.tensor([False, False]),
        ...     "visits": torch.tensor([1, 1]), "prev_action": torch.tensor([0, 0])}, batch_size=[2])
        >>> m(td)["action"].tolist()
        [1, 0]
    """

    def __init__(self, schedule: Schedule | None = None, *, batch: int, width: int, n_actions: int = 8, device=None,
                 in_keys=None, out_keys=None):
        cfg = ALGOS["cql"] if schedule is None else ALGOS["cql"].replace(schedule=schedule)
        super().__init__(cfg, batch=batch, width=width, n_actions=n_actions, device=device, in_keys=in_keys,
                         out_keys=out_keys)


class StagedExploration(Exploration):
    """The paper's Alg. 1: heuristic random actions, decaying epsilon, then frozen epsilon.

    Stage 1 (the first ``heuristic_episodes``): epsilon 1; stage 2: the schedule (the
    paper: eps0 / i); stage 3 (after the stop rule fired): ``eps_final``. A random action
    is drawn by the heuristic rule set while the state was repeated fewer than 3 times
    in the episode, else uniformly among legal moves.

    Example:
        >>> m = StagedExploration(batch=4, width=25)
        >>> m.explorer.stage(torch.tensor([1, 2, 2, 9]), torch.tensor([False, False, True, True])).tolist()
        [1, 2, 3, 3]
    """

    def __init__(self, config: AlgoConfig | None = None, *, batch: int, width: int, n_actions: int = 8,
                 in_keys=None, out_keys=None,
                 rules: HeuristicRules | None = None, device=None):
        cfg = ALGOS["iql"] if config is None else config
        if not cfg.staged:
            cfg = cfg.replace(staged=True)
        super().__init__(cfg, batch=batch, width=width, n_actions=n_actions, rules=rules, device=device)
        self._set_keys(in_keys, out_keys)


class FrameEpsilon(Exploration):
    """Epsilon decaying linearly over the frames this module has explored: a schedule over frames (for networks).

    ``eps = eps_start + (eps_end - eps_start) * min(1, frames / decay_steps)``, with
    ``frames`` the exploring calls so far (:attr:`frames`, in the ``state_dict``): the count
    belongs to the policy, so reseeding or resetting the env does not restart it, and greedy
    calls do not count. ``staged=True`` keeps the paper's stage 1 (epsilon 1 in the first
    ``heuristic_episodes`` episodes) and heuristic random actions, with this schedule in
    place of stage 2's ``eps0 / i`` and stage 3's stop rule: a run gets the same exploration
    budget whatever its episodes.

    Example:
        >>> from tensordict import TensorDict
        >>> m = FrameEpsilon(1.0, 0.1, decay_steps=10, batch=3, width=4)
        >>> td = TensorDict({"episode": torch.tensor([1, 2, 3])}, [3])
        >>> [round(e, 3) for e in m.epsilon(td).tolist()]
        [1.0, 1.0, 1.0]
        >>> m.frames = 5
        >>> [round(e, 3) for e in m.epsilon(td).tolist()]
        [0.55, 0.55, 0.55]
        >>> s = FrameEpsilon(1.0, 0.1, decay_steps=10, staged=True, heuristic_episodes=2, batch=3, width=4)
        >>> s.frames = 50
        >>> [round(e, 3) for e in s.epsilon(td).tolist()]
        [1.0, 1.0, 0.1]
    """

    def __init__(self, eps_start: float = 1.0, eps_end: float = 0.05, decay_steps: float = 1000, *, staged: bool = False,
                 heuristic_episodes: int = 1, batch: int, width: int, n_actions: int = 8,
                 rules: HeuristicRules | None = None, device=None, in_keys=None, out_keys=None):
        for name, v in (("eps_start", eps_start), ("eps_end", eps_end)):
            if not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"FrameEpsilon: {name} must lie in [0, 1], got {v}")
        if not float(decay_steps) > 0:
            raise ValueError(f"FrameEpsilon: decay_steps must be > 0, got {decay_steps}")
        cfg = ALGOS["iql"].replace(heuristic_episodes=int(heuristic_episodes)) if staged else ALGOS["cql"]
        super().__init__(cfg, batch=batch, width=width, n_actions=n_actions, rules=rules, device=device,
                         in_keys=in_keys, out_keys=out_keys)
        self.eps_start, self.eps_end, self.decay_steps = float(eps_start), float(eps_end), float(decay_steps)
        self.staged, self.heuristic_episodes = bool(staged), int(heuristic_episodes)
        self.register_buffer("_frames", torch.zeros((), dtype=torch.int64, device=device))

    @property
    def frames(self) -> int:
        """The exploring calls so far (each env's steps under the schedule); settable, e.g. on a resume.

        Example:
            >>> m = FrameEpsilon(1.0, 0.1, decay_steps=10, batch=1, width=4)
            >>> m.frames = 3
            >>> m.frames, m.state_dict()["_frames"].item()
            (3, 3)
        """
        return int(self._frames)

    @frames.setter
    def frames(self, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"FrameEpsilon.frames must be an int >= 0, got {value!r}")
        self._frames.fill_(value)

    def epsilon(self, td: TensorDictBase) -> torch.Tensor:
        """Each env's epsilon from the frames explored so far (and, staged, its episode index).

        Example:
            >>> from tensordict import TensorDict
            >>> FrameEpsilon(0.5, 0.1, decay_steps=4, batch=2, width=3).epsilon(TensorDict({}, [2])).tolist()
            [0.5, 0.5]
        """
        if self.staged:
            self._require(td, ("episode",))
        return self._epsilon(td.batch_size, td[self._in["episode"]] if self.staged else None)

    def _epsilon(self, batch_size, episode: torch.Tensor | None, frames: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`epsilon` from the batch size and (staged) each env's episode index (``frames``: the frame
        counts to use, broadcast to ``batch_size``; default :attr:`frames`)."""
        frac = ((self._frames if frames is None else frames).to(torch.float64) / self.decay_steps).clamp_max(1.0)
        eps = (self.eps_start + (self.eps_end - self.eps_start) * frac).expand(batch_size)
        if self.staged:
            eps = torch.where(episode <= self.heuristic_episodes, 1.0, eps)
        return eps.to(torch.float32)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """Choose the actions (as :meth:`Exploration.forward`), then count the frame unless greedy.

        Example:
            >>> from tensordict import TensorDict
            >>> m = FrameEpsilon(1.0, 0.0, decay_steps=4, batch=1, width=3, n_actions=4)
            >>> td = TensorDict({"action_value": torch.tensor([[0., 2., 0., 0.]]),
            ...     "action_mask": torch.ones(1, 4, dtype=torch.bool), "observation": torch.tensor([0]),
            ...     "goal": torch.tensor([[2, 0]]), "rng": torch.zeros(1, 2, dtype=torch.int64),
            ...     "episode": torch.tensor([1]), "converged": torch.tensor([False]),
            ...     "visits": torch.tensor([1]), "prev_action": torch.tensor([0])}, batch_size=[1])
            >>> for _ in range(3):
            ...     _ = m(td)
            >>> m.frames
            3
        """
        out = super().forward(td)
        if exploration_type() not in (ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN):
            self._frames.add_(1)
        return out

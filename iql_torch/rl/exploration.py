"""Exploration as policy modules over action values (like TorchRL's ``EGreedyModule``).

Both modules call :class:`iql_torch.learn.agent.Explorer`, the one implementation of action
selection that the fused trainer uses too. They read the per-env random-stream key
``"rng"`` written by :class:`~iql_torch.rl.GridWorldEnv`, and the episode state
(``"episode"``, ``"converged"``, ``"visits"``, ``"prev_action"``) written by the
:class:`~iql_torch.rl.transforms.EpisodeTracking` transform. Under
``ExplorationType.DETERMINISTIC`` (or MODE / MEAN) they act greedily.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from iql_torch.learn import ALGOS, AlgoConfig, Explorer, resolve_algos
from iql_torch.core.explore import HeuristicRules, Schedule, masked_argmax

__all__ = ["Exploration", "EpsilonGreedy", "StagedExploration"]


class Exploration(TensorDictModuleBase):
    """Epsilon-greedy / staged action selection for a batch of tabular learners.

    Args:
        algos: one name or :class:`~iql_torch.learn.agent.AlgoConfig`, or one per env.
        batch: the number of envs (needed when ``algos`` is a single one).
        width: the grid's width (to turn ``"goal"`` (x, y) into a cell).
        n_actions: 4 or 8.
        rules: the heuristic rule set for configs with ``heuristic=True``.

    In keys: ``action_value``, ``action_mask``, ``observation``, ``goal``, ``rng``,
    ``episode``, ``converged``, ``visits``, ``prev_action``. Out key: ``action``.

    Example:
        >>> ex = Exploration(["cql", "iql"], width=5)
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"episode": torch.tensor([1, 4]), "converged": torch.tensor([False, False])}, [2])
        >>> ex.epsilon(td).tolist()            # CQL: 0.995 ** 0; IQL: stage 2, 1 / 4
        [1.0, 0.25]
    """

    def __init__(
        self,
        algos: "str | AlgoConfig | Sequence[str | AlgoConfig]",
        *,
        batch: int | None = None,
        width: int,
        n_actions: int = 8,
        rules: HeuristicRules | None = None,
        action_key: str = "action",
        device=None,
    ):
        super().__init__()
        if batch is None:
            if isinstance(algos, (str, AlgoConfig)):
                raise ValueError("give batch= when one algorithm is shared by all envs")
            batch = len(algos)
        self.configs = resolve_algos(algos, batch)
        self.explorer = Explorer(self.configs, n_actions, rules, device)
        self.width = width
        self.in_keys = [
            "action_value", "action_mask", "observation", "goal", "rng", "episode", "converged", "visits", "prev_action",
        ]
        self.out_keys = [action_key]
        self.action_key = action_key

    def epsilon(self, td: TensorDictBase) -> torch.Tensor:
        """Each env's current epsilon, read off the episode state in ``td``."""
        return self.explorer.epsilon(td.get("episode"), td.get("converged"))

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        q = td.get("action_value")
        legal = td.get("action_mask")
        if exploration_type() in (ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN):
            td.set(self.action_key, masked_argmax(q, legal))
            return td
        goal = td.get("goal")
        rng = td.get("rng")
        action = self.explorer.select(
            q, legal, td.get("observation"), goal[..., 1] * self.width + goal[..., 0], self.width,
            td.get("prev_action"), td.get("visits"), self.epsilon(td), rng[..., 0], rng[..., 1],
        )
        td.set(self.action_key, action)
        return td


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

    def __init__(self, schedule: Schedule | None = None, *, batch: int, width: int, n_actions: int = 8, device=None):
        cfg = ALGOS["cql"] if schedule is None else ALGOS["cql"].replace(schedule=schedule)
        super().__init__(cfg, batch=batch, width=width, n_actions=n_actions, device=device)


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
                 rules: HeuristicRules | None = None, device=None):
        cfg = ALGOS["iql"] if config is None else config
        if not cfg.staged:
            cfg = cfg.replace(staged=True)
        super().__init__(cfg, batch=batch, width=width, n_actions=n_actions, rules=rules, device=device)

"""The named choices of the settings, the epsilon schedule's and the rewards' declarations (stdlib only).

The settings' dataclasses (:class:`~iql_torch.learn.AlgoConfig` and the rest) name their
choices from here, so the command line can build its options and check a value without
importing torch. The tensor code reads the same tables: each name maps to the int code a
batch carries, so one batch can mix them.

Example:
    >>> sorted(UPDATE_RULES), sorted(PLANNERS)
    (['expected_sarsa', 'q_learning', 'sarsa'], ['prioritized', 'random'])
    >>> Schedule("inverse").as_row()
    [3.0, 1.0, 0.01, 0.995]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["UPDATE_RULES", "PLANNERS", "SCHEDULES", "Schedule", "RewardConfig", "REWARD_PRESETS"]

#: update rule codes (``AlgoConfig.update``)
UPDATE_RULES = {"q_learning": 0, "sarsa": 1, "expected_sarsa": 2}

#: planner codes (``AlgoConfig.planning``)
PLANNERS = {"prioritized": 0, "random": 1}

#: epsilon schedule kind codes (``Schedule.kind``)
SCHEDULES = {"constant": 0, "linear": 1, "multiplicative": 2, "inverse": 3}


@dataclass(frozen=True)
class Schedule:
    """An epsilon schedule over episodes i = 1, 2, ...

    * ``constant``: eps0
    * ``linear``: eps0 -> eps_min linearly over ``decay`` episodes
    * ``multiplicative``: max(eps_min, eps0 * decay ** (i - 1))
    * ``inverse``: max(eps_min, eps0 / i) -- the paper's Alg. 1 ("eps = eps / i")

    :func:`~iql_torch.core.explore.schedule_value` evaluates it and
    :func:`~iql_torch.core.explore.schedule_tensor` packs it for a batch.

    Example:
        >>> Schedule("linear", eps0=1.0, eps_min=0.1, decay=10).kind
        'linear'
        >>> Schedule("sideways")
        Traceback (most recent call last):
        ...
        ValueError: unknown epsilon schedule 'sideways'; choose from ['constant', 'inverse', 'linear', 'multiplicative']
    """

    kind: str = "multiplicative"
    eps0: float = 1.0
    eps_min: float = 0.01
    decay: float = 0.995

    def __post_init__(self):
        if self.kind not in SCHEDULES:
            raise ValueError(f"unknown epsilon schedule {self.kind!r}; choose from {sorted(SCHEDULES)}")
        if not (0.0 <= self.eps_min <= 1.0 and 0.0 <= self.eps0 <= 1.0):
            raise ValueError(f"eps0 and eps_min must lie in [0, 1], got {self.eps0}, {self.eps_min}")
        if self.kind == "linear" and self.decay < 1:
            raise ValueError("a linear schedule's decay is its length in episodes (>= 1)")
        if self.kind == "multiplicative" and not 0.0 < self.decay <= 1.0:
            raise ValueError(f"a multiplicative schedule's decay must lie in (0, 1], got {self.decay}")

    def as_row(self) -> list[float]:
        """(kind code, eps0, eps_min, decay) as floats: one env's row of a batch's schedule parameters.

        Example:
            >>> Schedule("constant", eps0=0.5).as_row()
            [0.0, 0.5, 0.01, 0.995]
        """
        return [float(SCHEDULES[self.kind]), self.eps0, self.eps_min, self.decay]


@dataclass(frozen=True)
class RewardConfig:
    """Per-transition rewards: ``straight`` or ``diagonal`` for the attempted move, plus
    ``bump`` when the move is blocked, plus ``goal`` on reaching the goal.

    Presets (see :data:`REWARD_PRESETS`):

    * ``octile``: -1 straight, -sqrt(2) diagonal, -5 extra on a bump, 0 at the goal.
      Every return is minus the octile length travelled (plus bump penalties), so the
      return-maximising path is the octile-shortest path (for gamma -> 1; with
      gamma = 0.99 the optimum is the same on all shipped maps, see docs).
    * ``paper``: +1 at the goal, -0.01 per move (straight or diagonal alike), -1 on a bump:
      the goal reward, bump penalty and small step cost the paper describes. With gamma < 1
      it prefers the path with fewest moves.

    Example:
        >>> RewardConfig.preset("octile").diagonal
        -1.4142135623730951
    """

    goal: float = 0.0
    straight: float = -1.0
    diagonal: float = -math.sqrt(2.0)
    bump: float = -5.0

    @staticmethod
    def preset(name: "str | RewardConfig") -> "RewardConfig":
        """Look a preset up by name (``"octile"`` or ``"paper"``); a config passes through."""
        if isinstance(name, RewardConfig):
            return name
        try:
            return REWARD_PRESETS[name]
        except KeyError:
            raise ValueError(f"unknown reward preset {name!r}; choose from {sorted(REWARD_PRESETS)}") from None

    def as_row(self) -> list[float]:
        """(goal, straight, diagonal, bump): one env's row of a batch's reward parameters
        (:func:`~iql_torch.core.grid.reward_params`).

        Example:
            >>> RewardConfig.preset("paper").as_row()
            [1.0, -0.01, -0.01, -1.0]
        """
        return [self.goal, self.straight, self.diagonal, self.bump]


REWARD_PRESETS = {
    "octile": RewardConfig(goal=0.0, straight=-1.0, diagonal=-math.sqrt(2.0), bump=-5.0),
    "paper": RewardConfig(goal=1.0, straight=-0.01, diagonal=-0.01, bump=-1.0),
}

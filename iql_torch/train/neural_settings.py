"""The settings of a neural run (:func:`iql_torch.rl.train_neural`): :class:`NeuralSettings`.

Torch-free on purpose: the command line reads its ``train-neural`` defaults from here
without importing TorchRL. The driver itself lives in :mod:`iql_torch.rl.driver`
(``from iql_torch.rl import NeuralSettings`` is this class too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from iql_torch.core.numeric import float32_problem

__all__ = ["NeuralSettings"]


@dataclass
class NeuralSettings:
    """Every setting of a :func:`train_neural` run; the field defaults are the neural defaults.

    Attributes:
        map: a shipped map name (``"empty-8-8"``) or a ``.map`` file path.
        scen: a ``.scen`` file (path or shipped name): its (start, goal) pairs are the pool
            (``n_eval`` of them held out); None: every valid pair of the map
            (:func:`iql_torch.world.split_pairs`).
        n_eval, n_train, pairs_seed: the held-out pairs' (or, on a pool, maps') count, the
            training pairs' count (None: all the others) and the split's seed.
        pool: None (train on ``map``'s pairs) or a map pool spec for
            :func:`iql_torch.world.parse_pool` (``"random:16x16:0.2"``, a folder or a
            comma-separated list of ``.map`` files): every env draws its map, start and goal at
            each reset (:class:`MapPoolEnv`, env b seeded ``seed + b``); the evaluation runs
            ``n_eval`` held-out draws (env i seeded ``seed + EVAL_SEED_OFFSET + i``, counter 0:
            never a training draw). ``map``, ``scen``, ``n_train`` and ``pairs_seed`` are then unused.
        net: ``"mlp"`` (:class:`GoalMLP` over position and goal) or ``"onehot"``
            (:class:`OneHotQ` over (cell, goal)) on a fixed map; ``"conv"`` (:class:`ConvQ`)
            or ``"vin"`` (:class:`VINQ`) on a pool. ``hidden``: the MLP's layer sizes;
            ``conv_channels``: ConvQ's 3x3 layers; ``vin_k``, ``vin_hidden``: VINQ's
            iterations and reward-layer channels; ``vin_init``: ``"default"`` or
            ``"shifts"`` (the transition kernel starts as value iteration's moves, the
            reward net learned from scratch: :meth:`VINQNet.init_shifts`);
            ``vin_boundary`` (``"pad"`` / ``"frame"``) and ``vin_terminal``
            (``"learned"`` / ``"goal"``): :class:`VINQNet`'s ``boundary`` and ``terminal``
            (``"frame"`` + ``"goal"``: no floor under V, what larger maps need);
            ``vin_kernel`` (``"learned"`` / ``"fixed"``) and ``vin_discount`` (in (0, 1]):
            its ``kernel`` and ``discount`` (``"fixed"`` with ``vin_discount = gamma``: each
            pass a discounted Bellman backup over the learned reward image).
        algo: ``"dqn"``, ``"ebu"`` (the Episodic Backward Update) or ``"iql"`` (EBU with
            staged exploration: neural IQL).
        exploration: ``"egreedy"`` or ``"staged"``; None: staged for iql, and for dqn on a fixed
            map (the mlp and onehot nets: with egreedy alone few early episodes reach their goal,
            and DQN stays below the random policy for long, docs/neural.md); egreedy otherwise
            (ebu, and dqn on a pool).
        frames: env steps in all (rounded up to whole batches); ``num_envs`` B;
            ``frames_per_batch`` (a multiple of B: B envs x T steps per batch).
        lr, optimizer, gamma, beta: learning rate, ``"adam"`` / ``"sgd"``, discount,
            EBU's diffusion factor.
        batch_size: transitions (dqn) or whole episodes (ebu, iql) per update; None: 64 / 4.
        updates_per_batch: gradient steps per collected batch (once the buffer holds a batch).
        target_update: an int n: copy the online net to the target every n updates; a
            float in (0, 1): a soft update with that tau after every update.
        capacity: replay capacity (transitions for dqn, episodes for ebu); None: the learner's
            (100 000 transitions, 1000 episodes). On a pool every stored transition holds
            ``6 * H * W`` bytes of map channels: lower it for large maps.
        double_dqn: DQN's double-Q target (dqn only).
        eps_start, eps_end, eps_decay: epsilon falls linearly from eps_start to eps_end over
            the first ``eps_decay`` fraction of the frames (:class:`FrameEpsilon`: a schedule
            over each env's steps, not the paper's ``1 / episode``: see docs/neural.md).
        heuristic_episodes: staged exploration's stage 1 (epsilon 1) in episodes per env.
        max_steps: the step cap of an episode; None: ``4 * (H + W)``.
        eval_every: frames between evaluations (None: frames // 10); ``eval_max_steps``
            the evaluation episodes' cap (None: max_steps).
        n_actions, corner_cutting: the move rules.
        seed: seeds the net's initialisation, env b's stream (``seed + b``) and the replay sampler.
        device: where the env, nets and buffers live.
        checkpoint_every: frames between checkpoints (None: at the end only; needs an out dir).
        init_from: None (fresh weights) or a file whose net weights start this run: a
            ``train-neural`` checkpoint or a ``save_policy`` file of the same net and layer
            sizes. The maps may be larger and VIN's ``vin_k`` other (the passes share their
            weights): a curriculum, e.g. 8x8 maps first, then 16x16 (docs/neural.md).
        goal, start: the fixed-goal task on ``map``: ``goal=(x, y)`` makes every episode
            run to that goal, from a random start (uniform over the cells that reach it)
            or, with ``start=(x, y)`` too, from that start; the evaluation plays ``n_eval``
            of the starts that reach the goal (drawn with ``pairs_seed``; all of them when
            fewer; just ``start`` when given). None (default): the goal-conditioned pairs task.
        prioritized: prioritized replay (TorchRL's ``PrioritizedSampler``, dqn only): a
            transition is drawn with probability ``p ** priority_alpha``, ``p`` its last TD
            error (``DQNLoss``'s ``td_error``, updated after every update), and its loss weighted
            by the importance weight with exponent ``priority_beta``.

    Example:
        >>> s = NeuralSettings(algo="iql", frames=640)
        >>> s.resolved_exploration(), s.resolved_batch_size()
        ('staged', 4)
        >>> NeuralSettings(algo="sarsa")
        Traceback (most recent call last):
        ...
        ValueError: NeuralSettings.algo must be one of ['dqn', 'ebu', 'iql'], got 'sarsa'
    """

    map: str = "empty-8-8"
    scen: str | None = None
    n_eval: int = 64
    n_train: int | None = None
    pairs_seed: int = 0
    pool: str | None = None
    net: str = "mlp"
    hidden: tuple = (128, 128)
    conv_channels: tuple = (32, 32, 32)
    vin_k: int = 20
    vin_hidden: int = 16
    vin_init: str = "default"
    vin_boundary: str = "pad"
    vin_terminal: str = "learned"
    vin_kernel: str = "learned"
    vin_discount: float = 1.0
    algo: str = "dqn"
    exploration: str | None = None
    frames: int = 40_000
    num_envs: int = 16
    frames_per_batch: int = 64
    lr: float = 1e-3
    optimizer: str = "adam"
    gamma: float = 0.99
    beta: float = 0.5
    batch_size: int | None = None
    updates_per_batch: int = 4
    target_update: float = 100
    capacity: int | None = None
    double_dqn: bool = False
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_decay: float = 0.5
    heuristic_episodes: int = 1
    max_steps: int | None = None
    eval_every: int | None = None
    eval_max_steps: int | None = None
    n_actions: int = 8
    corner_cutting: bool = False
    seed: int = 0
    device: str = "cpu"
    checkpoint_every: int | None = None
    init_from: str | None = None
    goal: tuple | None = None
    start: tuple | None = None
    prioritized: bool = False
    priority_alpha: float = 0.6
    priority_beta: float = 0.4

    def __post_init__(self):
        self.hidden = tuple(self.hidden)
        self.conv_channels = tuple(self.conv_channels)
        choices = {"net": ("mlp", "onehot", "conv", "vin"), "algo": ("dqn", "ebu", "iql"), "optimizer": ("adam", "sgd"),
                   "exploration": (None, "egreedy", "staged"),
                   "vin_init": ("default", "shifts"), "vin_boundary": ("pad", "frame"),
                   "vin_terminal": ("learned", "goal"), "vin_kernel": ("learned", "fixed")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                shown = [a for a in allowed if a is not None]
                raise ValueError(f"NeuralSettings.{name} must be one of {shown}, got {getattr(self, name)!r}")
        ints = {"n_eval": 1, "pairs_seed": None, "frames": 1, "num_envs": 1, "frames_per_batch": 1,
                "updates_per_batch": 1, "heuristic_episodes": 0, "seed": None, "n_actions": 4, "vin_k": 1,
                "vin_hidden": 1}
        opt_ints = {"n_train": 1, "batch_size": 1, "capacity": 1, "max_steps": 1, "eval_every": 1,
                    "eval_max_steps": 1, "checkpoint_every": 1}
        for name, lo in [*ints.items(), *opt_ints.items()]:
            v = getattr(self, name)
            if v is None and name in opt_ints:
                continue
            if isinstance(v, bool) or not isinstance(v, int) or (lo is not None and v < lo):
                what = f"an int >= {lo}" if lo is not None else "an int"
                raise ValueError(f"NeuralSettings.{name} must be {what}{' or None' if name in opt_ints else ''}, "
                                 f"got {v!r}")
        if self.n_actions not in (4, 8):
            raise ValueError(f"NeuralSettings.n_actions must be 4 or 8, got {self.n_actions}")
        if not self.hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in self.hidden):
            raise ValueError(f"NeuralSettings.hidden must be one or more layer sizes >= 1, got {self.hidden!r}")
        if not self.conv_channels or any(isinstance(c, bool) or not isinstance(c, int) or c < 1
                                         for c in self.conv_channels):
            raise ValueError(f"NeuralSettings.conv_channels must be one or more channel counts >= 1, "
                             f"got {self.conv_channels!r}")
        if self.pool is not None and (not isinstance(self.pool, str) or not self.pool.strip()):
            raise ValueError(f"NeuralSettings.pool must be None or a pool spec string (random:HxW:DENSITY, a folder "
                             f"or comma-separated .map files), got {self.pool!r}")
        if self.pool is not None and self.net in ("mlp", "onehot"):
            raise ValueError(f"NeuralSettings: net={self.net!r} does not fit pool={self.pool!r} (its maps change "
                             f"every episode): use net='conv' or net='vin' with a pool")
        if self.pool is None and self.net in ("conv", "vin"):
            raise ValueError(f"NeuralSettings: net={self.net!r} reads the map channels of a pool: give pool "
                             f"(e.g. pool='random:16x16:0.2'), or use net='mlp' / 'onehot' on a fixed map")
        if self.frames_per_batch % self.num_envs:
            raise ValueError(f"NeuralSettings.frames_per_batch ({self.frames_per_batch}) must be a multiple of "
                             f"num_envs ({self.num_envs}): each batch is num_envs envs x T steps")
        for name, lo, hi, lo_open in (("lr", 0.0, None, True), ("gamma", 0.0, 1.0, False), ("beta", 0.0, 1.0, False),
                                      ("eps_start", 0.0, 1.0, False), ("eps_end", 0.0, 1.0, False),
                                      ("eps_decay", 0.0, 1.0, True), ("vin_discount", 0.0, 1.0, True)):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and \
                (v > lo if lo_open else v >= lo) and (hi is None or v <= hi)
            if not ok:
                span = f"({lo}, {hi}]" if lo_open else f"[{lo}, {hi}]"
                raise ValueError(f"NeuralSettings.{name} must lie in {span if hi is not None else '> 0'}, got {v!r}")
            if float32_problem(v):  # the optimizer and the targets compute in float32
                raise ValueError(f"NeuralSettings.{name} = {v!r} is {float32_problem(v)}")
        tu = self.target_update
        if isinstance(tu, bool) or not isinstance(tu, (int, float)) or tu <= 0 or \
                (isinstance(tu, float) and tu >= 1 and not tu.is_integer()):
            raise ValueError(f"NeuralSettings.target_update must be an int >= 1 (hard update every n) or a float "
                             f"in (0, 1) (soft update tau), got {tu!r}")
        if isinstance(tu, float) and tu >= 1:
            self.target_update = int(tu)
        if self.init_from is not None and (not isinstance(self.init_from, str) or not self.init_from.strip()):
            raise ValueError(f"NeuralSettings.init_from must be None or a file path, got {self.init_from!r}")
        if self.double_dqn and self.algo != "dqn":
            raise ValueError("NeuralSettings.double_dqn applies to algo='dqn' only")
        self._check_task()
        self._check_replay()

    def _check_task(self) -> None:
        for name in ("goal", "start"):
            v = getattr(self, name)
            if v is None:
                continue
            v = tuple(v) if isinstance(v, (list, tuple)) else v
            if not isinstance(v, tuple) or len(v) != 2 or \
                    any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in v):
                raise ValueError(f"NeuralSettings.{name} must be None or a cell (x, y) of two ints >= 0, got {v!r}")
            setattr(self, name, v)
        if self.start is not None and self.goal is None:
            raise ValueError("NeuralSettings.start needs a goal (the fixed-goal task): give goal=(x, y) too")
        if self.goal is not None and (self.pool is not None or self.scen is not None):
            raise ValueError("NeuralSettings.goal is a fixed-goal task on map: it does not go with pool or scen")

    def _check_replay(self) -> None:
        if not isinstance(self.prioritized, bool):
            raise ValueError(f"NeuralSettings.prioritized must be True or False, got {self.prioritized!r}")
        if self.prioritized and self.algo != "dqn":
            raise ValueError("NeuralSettings.prioritized applies to algo='dqn' only (its replay of single transitions)")
        for name, hi in (("priority_alpha", None), ("priority_beta", 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or \
                    (hi is not None and v > hi):
                raise ValueError(f"NeuralSettings.{name} must lie in [0, {hi if hi is not None else 'inf)'}"
                                 f"{']' if hi is not None else ''}, got {v!r}")

    def resolved_exploration(self) -> str:
        """``exploration``, or its default: ``"staged"`` for iql and for dqn on a fixed map, else ``"egreedy"``.

        Example:
            >>> [NeuralSettings(algo=a).resolved_exploration() for a in ("dqn", "ebu", "iql")]
            ['staged', 'egreedy', 'staged']
            >>> NeuralSettings(algo="dqn", pool="random:8x8:0.2", net="conv").resolved_exploration()
            'egreedy'
        """
        if self.exploration:
            return self.exploration
        return "staged" if self.algo == "iql" or (self.algo == "dqn" and self.pool is None) else "egreedy"

    def resolved_batch_size(self) -> int:
        """``batch_size``, or its default: 64 transitions (dqn), 4 episodes (ebu, iql)."""
        return self.batch_size or (64 if self.algo == "dqn" else 4)

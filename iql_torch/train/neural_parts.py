"""The parts of a neural run's settings: a task, a net, an algorithm, exploration, collection,
evaluation and I/O, each a small frozen dataclass checked on construction.

Every field is one :func:`~iql_torch.core.schema.setting` (help, bounds, choices):
:class:`~iql_torch.train.NeuralSettings` composes the parts and ``train-neural``'s options
are derived from their fields. Torch-free on purpose (the command line reads them without
importing TorchRL).

Example:
    >>> MapTask("empty-16-16").map, VINNet(k=8).discount, EBU(beta=0.25).kind
    ('empty-16-16', 1.0, 'ebu')
    >>> DQN(gamma=1.5)
    Traceback (most recent call last):
    ...
    iql_torch.core.schema.SettingError: DQN.gamma must be a number in [0, 1], got 1.5
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from iql_torch.core.schema import SettingError, check_fields, setting

__all__ = ["MapTask", "PoolTask", "MLPNet", "OneHotNet", "ConvNet", "VINNet", "GPPNNet", "DilatedConvNet", "DQN", "EBU",
           "NeuralIQL", "Exploration", "Collection", "Evaluation", "RunIO", "TASKS", "NETS", "ALGOS"]


def _cell(name: str, v):
    """None or an (x, y) cell of two ints >= 0, as a tuple."""
    if v is None:
        return None
    t = tuple(v) if isinstance(v, (list, tuple)) else v
    if not isinstance(t, tuple) or len(t) != 2 or any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in t):
        raise SettingError(f"{name} must be None or a cell (x, y) of two ints >= 0, got {v!r}")
    return t


def _sizes(name: str, v, what: str) -> tuple:
    t = tuple(v) if isinstance(v, (list, tuple)) else v
    if not isinstance(t, tuple) or not t or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in t):
        raise SettingError(f"{name} must be one or more {what} >= 1, got {v!r}")
    return t


def _text(name: str, v, what: str) -> None:
    if not isinstance(v, str) or not v.strip():
        raise SettingError(f"{name} must be {what}, got {v!r}")


class _Part:
    """A part's check on construction: its declared fields, then its own rules; a refusal names the
    class and the field (``VINNet.k must be an integer >= 1, got 0``)."""

    def __post_init__(self):
        try:
            check_fields(self)
            self._check()
        except SettingError as e:
            raise SettingError(f"{type(self).__name__}.{e}") from None

    def _check(self) -> None:
        pass


# ---------------------------------------------------------------------- tasks

@dataclass(frozen=True)
class MapTask(_Part):
    """One map: goal-conditioned (start, goal) pairs, or the fixed-goal task.

    ``scen``: a ``.scen`` file (path or shipped name) whose (start, goal) pairs are the pool
    (``Evaluation.n_eval`` held out); None: every valid pair of the map
    (:func:`iql_torch.world.split_pairs`). ``goal=(x, y)`` makes every episode run to that
    goal, from a random start (uniform over the cells that reach it) or from ``start``; the
    evaluation then plays ``n_eval`` of the starts (drawn with ``pairs_seed``, all when fewer).

    Example:
        >>> MapTask(goal=[7, 7]).goal
        (7, 7)
        >>> MapTask(start=(0, 0))
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: MapTask.start needs a goal (the fixed-goal task): give goal=(x, y) too
    """

    kind: ClassVar[str] = "map"
    map: str = setting("empty-8-8", help="a shipped map name or a .map path", metavar="MAP")
    scen: str | None = setting(None, kind="str", help="take the (start, goal) pairs from this .scen (default: every "
                               "valid pair)", metavar="FILE")
    n_train: int | None = setting(None, kind="int", bounds="[1, inf)", help="training pairs (default: all the others)",
                                  metavar="N")
    pairs_seed: int = setting(0, help="seed of the train / held-out split")
    goal: tuple | None = setting(None, help="the fixed-goal task on --map: every episode runs to this cell (random "
                                 "starts, or --start); the evaluation plays --n-eval starts (default: the "
                                 "goal-conditioned pairs task)", metavar="X,Y")
    start: tuple | None = setting(None, help="with --goal: every episode starts at this cell", metavar="X,Y")

    def _check(self) -> None:
        object.__setattr__(self, "goal", _cell("goal", self.goal))
        object.__setattr__(self, "start", _cell("start", self.start))
        if self.start is not None and self.goal is None:
            raise SettingError("start needs a goal (the fixed-goal task): give goal=(x, y) too")
        if self.goal is not None and self.scen is not None:
            raise SettingError("goal is a fixed-goal task on map: it does not go with scen")


@dataclass(frozen=True)
class PoolTask(_Part):
    """A map pool (:func:`iql_torch.world.parse_pool`): every env draws its map, start and goal at
    each reset; the evaluation plays ``n_eval`` held-out draws. Needs a conv or VIN net.

    Example:
        >>> PoolTask("random:16x16:0.2").spec
        'random:16x16:0.2'
    """

    kind: ClassVar[str] = "pool"
    spec: str = setting("random:8x8:0.2", help="train on a map pool (random:HxW:DENSITY, a folder or comma-separated "
                        ".map files; needs --net conv|vin); held-out: fresh draws", flag="--pool", metavar="SPEC")

    def _check(self) -> None:
        _text("spec", self.spec, "a pool spec string (random:HxW:DENSITY, a folder or comma-separated .map files)")


# ---------------------------------------------------------------------- nets

@dataclass(frozen=True)
class MLPNet(_Part):
    """:class:`~iql_torch.rl.GoalMLP` over position and goal (one map).

    Example:
        >>> MLPNet(hidden=[16]).hidden
        (16,)
    """

    kind: ClassVar[str] = "mlp"
    on_pool: ClassVar[bool] = False
    hidden: tuple = setting((128, 128), help="the MLP's hidden layer sizes", metavar="H,H")

    def _check(self) -> None:
        object.__setattr__(self, "hidden", _sizes("hidden", self.hidden, "layer sizes"))


@dataclass(frozen=True)
class OneHotNet(_Part):
    """:class:`~iql_torch.rl.OneHotQ` over (cell, goal) (one map): a table as a net.

    Example:
        >>> OneHotNet().kind
        'onehot'
    """

    kind: ClassVar[str] = "onehot"
    on_pool: ClassVar[bool] = False


@dataclass(frozen=True)
class ConvNet(_Part):
    """:class:`~iql_torch.rl.ConvQ` over the map channels (a pool).

    Example:
        >>> ConvNet(channels=(8,)).channels
        (8,)
    """

    kind: ClassVar[str] = "conv"
    on_pool: ClassVar[bool] = True
    channels: tuple = setting((32, 32, 32), help="the conv net's 3x3 layer channels", flag="--conv-channels",
                              metavar="C,C")

    def _check(self) -> None:
        object.__setattr__(self, "channels", _sizes("channels", self.channels, "channel counts"))


@dataclass(frozen=True)
class VINNet(_Part):
    """:class:`~iql_torch.rl.VINQ`, a value-iteration network over the map channels (a pool).

    ``k`` passes, ``hidden`` reward-layer channels; ``init="shifts"`` starts the transition
    kernel as value iteration's moves; ``boundary`` / ``terminal`` / ``kernel`` / ``discount``
    are :class:`~iql_torch.rl.VINQNet`'s (``"frame"`` + ``"goal"``: no floor under V, what larger
    maps need; ``kernel="fixed"`` with ``discount = gamma``: each pass a discounted Bellman backup).

    Example:
        >>> VINNet(k=5, init="shifts").init
        'shifts'
    """

    kind: ClassVar[str] = "vin"
    on_pool: ClassVar[bool] = True
    k: int = setting(20, help="the VIN's value-iteration steps", bounds="[1, inf)", flag="--vin-k", metavar="K")
    hidden: int = setting(16, help="the VIN's reward-layer channels", bounds="[1, inf)", flag="--vin-hidden",
                          metavar="N")
    init: str = setting("default", help="the VIN's initial weights: default (PyTorch's) or shifts (the transition "
                        "kernel starts as value iteration's moves; the reward net is learned)",
                        choices=("default", "shifts"), flag="--vin-init")
    boundary: str = setting("pad", help="what the VIN's V reads past the map: pad (a constant) or frame (a ring of "
                            "blocked cells, then the ring's own values)", choices=("pad", "frame"),
                            flag="--vin-boundary")
    terminal: str = setting("learned", help="the VIN's stay channel enters V everywhere (learned) or at the goal only "
                            "(goal)", choices=("learned", "goal"), flag="--vin-terminal")
    kernel: str = setting("learned", help="the VIN's weights on V: learned, or fixed to value iteration's moves times "
                          "--vin-discount", choices=("learned", "fixed"), flag="--vin-kernel")
    discount: float = setting(1.0, help="the VIN's weight on V in each pass (the shifts init, the fixed kernel); e.g. "
                              "--gamma", bounds="(0, 1]", flag="--vin-discount")


@dataclass(frozen=True)
class GPPNNet(_Part):
    """:class:`~iql_torch.rl.GPPNQ`, a gated path-planning network over the map channels (a pool).

    ``k`` passes of a convolutional LSTM cell whose gates are a ``kernel x kernel`` convolution
    (a pass reaches ``kernel // 2`` cells), ``hidden`` channels of its state.

    Example:
        >>> GPPNNet(k=6, kernel=3).kernel
        3
        >>> GPPNNet(kernel=4)
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: GPPNNet.kernel must be odd (a centred kernel), got 4
    """

    kind: ClassVar[str] = "gppn"
    on_pool: ClassVar[bool] = True
    k: int = setting(12, help="the GPPN's passes of its gated cell", bounds="[1, inf)", flag="--gppn-k", metavar="K")
    hidden: int = setting(16, help="the GPPN's hidden-state channels", bounds="[1, inf)", flag="--gppn-hidden",
                          metavar="N")
    kernel: int = setting(5, help="the GPPN's gate kernel size (odd; a pass reaches kernel // 2 cells)",
                          bounds="[1, 15]", flag="--gppn-kernel", metavar="N")

    def _check(self) -> None:
        if self.kernel % 2 == 0:
            raise SettingError(f"kernel must be odd (a centred kernel), got {self.kernel}")


@dataclass(frozen=True)
class DilatedConvNet(_Part):
    """:class:`~iql_torch.rl.DilatedConvQ`, dilated 3x3 convolutions with a global max branch (a pool).

    ``dilations``: one per layer of ``channels`` (None: 1, 2, 4, ...); ``pool``: ``"max"`` (every
    layer adds a linear map of its maximum over the map) or ``"none"``.

    Example:
        >>> DilatedConvNet(channels=(8, 8), dilations=[1, 3]).dilations
        (1, 3)
        >>> DilatedConvNet(channels=(8, 8), dilations=(1,))
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: DilatedConvNet.dilations must hold one dilation per layer of channels (2), got (1,)
    """

    kind: ClassVar[str] = "dilated"
    on_pool: ClassVar[bool] = True
    channels: tuple = setting((32, 32, 32, 32, 32), help="the dilated net's 3x3 layer channels",
                              flag="--dilated-channels", metavar="C,C")
    dilations: tuple | None = setting(None, kind="any", help="each layer's dilation (default 1,2,4,...)",
                                      flag="--dilated-dilations", metavar="D,D")
    pool: str = setting("max", help="the dilated net's global branch: max (each layer adds a map of its maximum over "
                        "the map) or none", choices=("max", "none"), flag="--dilated-pool")

    def _check(self) -> None:
        object.__setattr__(self, "channels", _sizes("channels", self.channels, "channel counts"))
        if self.dilations is not None:
            object.__setattr__(self, "dilations", _sizes("dilations", self.dilations, "dilations"))
            if len(self.dilations) != len(self.channels):
                raise SettingError(f"dilations must hold one dilation per layer of channels ({len(self.channels)}), "
                                   f"got {self.dilations}")


# ---------------------------------------------------------------------- algorithms

@dataclass(frozen=True)
class _Learner(_Part):
    """The fields every algorithm has (the learner's optimisation and replay)."""

    kind: ClassVar[str] = ""
    default_batch: ClassVar[int] = 4
    lr: float = setting(1e-3, help="learning rate", bounds="(0, inf)")
    optimizer: str = setting("adam", help="optimizer", choices=("adam", "sgd"))
    gamma: float = setting(0.99, help="discount", bounds="[0, 1]")
    batch_size: int | None = setting(None, kind="int", bounds="[1, inf)", help="transitions (dqn) / episodes (ebu, "
                                     "iql) per update (default: 64 / 4)", metavar="N")
    updates_per_batch: int = setting(4, help="gradient steps per collected batch", bounds="[1, inf)", metavar="N")
    target_update: float = setting(100, kind="any", help="int n: hard target update every n; float in (0, 1): soft tau",
                                   metavar="N|TAU")
    capacity: int | None = setting(None, kind="int", bounds="[1, inf)", help="replay capacity (transitions / "
                                   "episodes)", metavar="N")

    def _check(self) -> None:
        tu = self.target_update
        if isinstance(tu, bool) or not isinstance(tu, (int, float)) or tu <= 0 or \
                (isinstance(tu, float) and tu >= 1 and not tu.is_integer()):
            raise SettingError(f"target_update must be an int >= 1 (hard update every n) or a float in (0, 1) (soft "
                               f"update tau), got {tu!r}")
        if isinstance(tu, float) and tu >= 1:
            object.__setattr__(self, "target_update", int(tu))

    def resolved_batch_size(self) -> int:
        """``batch_size``, or its default: 64 transitions (DQN), 4 episodes (EBU, neural IQL).

        Example:
            >>> DQN().resolved_batch_size(), EBU().resolved_batch_size(), EBU(batch_size=2).resolved_batch_size()
            (64, 4, 2)
        """
        return self.batch_size or self.default_batch

    def learner_kwargs(self) -> dict:
        """The keywords of :class:`~iql_torch.rl.NeuralLearner` this algorithm sets (defaults resolved).

        Example:
            >>> sorted(EBU().learner_kwargs())
            ['algo', 'batch_size', 'beta', 'capacity', 'gamma', 'lr', 'optimizer', 'target_update']
        """
        return dict(algo="dqn" if self.kind == "dqn" else "ebu", gamma=self.gamma, lr=self.lr,
                    optimizer=self.optimizer, batch_size=self.resolved_batch_size(), capacity=self.capacity,
                    target_update=self.target_update)


@dataclass(frozen=True)
class DQN(_Learner):
    """DQN over single transitions; ``double``: the double-Q target; ``prioritized``: TorchRL's
    ``PrioritizedSampler`` (probability ``p ** priority_alpha``, ``p`` the last TD error; losses
    weighted with exponent ``priority_beta``).

    Example:
        >>> DQN(double=True, target_update=100.0).target_update
        100
    """

    kind: ClassVar[str] = "dqn"
    default_batch: ClassVar[int] = 64
    double: bool = setting(False, help="double-DQN targets (dqn)", flag="--double-dqn")
    prioritized: bool = setting(False, help="prioritized replay (dqn): transitions drawn by their last TD error "
                                "(TorchRL's PrioritizedSampler)")
    priority_alpha: float = setting(0.6, help="prioritized replay: how much the TD error counts (0: uniform)",
                                    bounds="[0, inf)")
    priority_beta: float = setting(0.4, help="prioritized replay: importance-weight exponent", bounds="[0, 1]")

    def learner_kwargs(self) -> dict:
        """:meth:`_Learner.learner_kwargs` with the double-Q target and the prioritized replay.

        Example:
            >>> DQN(prioritized=True).learner_kwargs()["prioritized"]
            (0.6, 0.4)
        """
        return {**super().learner_kwargs(), "double_dqn": self.double,
                "prioritized": (self.priority_alpha, self.priority_beta) if self.prioritized else None}


@dataclass(frozen=True)
class EBU(_Learner):
    """The Episodic Backward Update over whole episodes, ``beta`` its diffusion factor.

    Example:
        >>> EBU().beta
        0.5
    """

    kind: ClassVar[str] = "ebu"
    beta: float = setting(0.5, help="EBU's diffusion factor (0: one-step DQN targets)", bounds="[0, 1]")

    def learner_kwargs(self) -> dict:
        """:meth:`_Learner.learner_kwargs` with the diffusion factor."""
        return {**super().learner_kwargs(), "beta": self.beta}


@dataclass(frozen=True)
class NeuralIQL(EBU):
    """Neural IQL: EBU with staged exploration (its default).

    Example:
        >>> NeuralIQL(beta=0.25).kind
        'iql'
    """

    kind: ClassVar[str] = "iql"


# ---------------------------------------------------------------------- exploration, collection, evaluation, I/O

@dataclass(frozen=True)
class Exploration(_Part):
    """Epsilon falls linearly from ``eps_start`` to ``eps_end`` over the first ``eps_decay`` fraction
    of the frames (:class:`~iql_torch.rl.FrameEpsilon`); ``mode`` ``"staged"`` adds stage 1
    (``heuristic_episodes`` per env at epsilon 1) and the heuristic; None: the algorithm's default
    (:meth:`NeuralSettings.resolved_exploration`).

    Example:
        >>> Exploration(eps_decay=0.0)
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: Exploration.eps_decay must be a number in (0, 1], got 0.0
    """

    mode: str | None = setting(None, kind="str", choices=("egreedy", "staged"), help="the exploration schedule (default: "
                               "staged for iql and for dqn on a --map, egreedy for ebu and on a --pool)",
                               flag="--exploration")
    eps_start: float = setting(1.0, help="epsilon at the start", bounds="[0, 1]")
    eps_end: float = setting(0.05, help="epsilon after the decay", bounds="[0, 1]")
    eps_decay: float = setting(0.5, help="fraction of the frames over which epsilon falls", bounds="(0, 1]")
    heuristic_episodes: int = setting(1, help="staged: episodes of stage 1 (epsilon 1)", bounds="[0, inf)",
                                      metavar="N")


@dataclass(frozen=True)
class Collection(_Part):
    """What is collected: ``frames`` env steps in all (whole batches of ``frames_per_batch``,
    ``num_envs`` envs x T steps), each episode capped at ``max_steps`` (None: ``4 * (H + W)``),
    under the move rules ``n_actions`` (4 or 8) and ``corner_cutting``.

    Example:
        >>> Collection(num_envs=3, frames_per_batch=32)
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: Collection.frames_per_batch (32) must be a multiple of num_envs (3): each batch is num_envs envs x T steps
    """

    frames: int = setting(40_000, help="env steps in all", bounds="[1, inf)", metavar="N")
    num_envs: int = setting(16, help="envs B stepped in lockstep", bounds="[1, inf)", flag="--envs", metavar="B")
    frames_per_batch: int = setting(64, help="frames per collected batch (a multiple of B)", bounds="[1, inf)",
                                    metavar="N")
    max_steps: int | None = setting(None, kind="int", bounds="[1, inf)", help="step cap per episode (default "
                                    "4*(H+W))", metavar="N")
    n_actions: int = setting(8, help="moves: 8 headings or 4")
    corner_cutting: bool = setting(False, help="allow diagonal moves past a blocked neighbour")
    collector: str = setting("fused", help="fused: plain tensor code for the built-in envs and modules (others "
                             "fall back to torchrl); torchrl: TorchRL's Collector (the same transitions)",
                             choices=("fused", "torchrl"))

    def _check(self) -> None:
        if self.n_actions not in (4, 8):
            raise SettingError(f"n_actions must be 4 or 8, got {self.n_actions}")
        if self.frames_per_batch % self.num_envs:
            raise SettingError(f"frames_per_batch ({self.frames_per_batch}) must be a multiple of num_envs "
                               f"({self.num_envs}): each batch is num_envs envs x T steps")


@dataclass(frozen=True)
class Evaluation(_Part):
    """The greedy policy on ``n_eval`` held-out pairs (or pool draws) every ``every`` frames
    (None: frames // 10), episodes capped at ``max_steps`` (None: the collection's cap).

    Example:
        >>> Evaluation(n_eval=8, every=128).every
        128
    """

    n_eval: int = setting(64, help="held-out (start, goal) pairs for the evaluation", bounds="[1, inf)", metavar="N")
    every: int | None = setting(None, kind="int", bounds="[1, inf)", help="frames between evaluations (default "
                                "frames/10)", flag="--eval-every", metavar="N")
    max_steps: int | None = setting(None, kind="int", bounds="[1, inf)", help="step cap of an evaluation episode "
                                    "(default --max-steps)", flag="--eval-max-steps", metavar="N")


@dataclass(frozen=True)
class RunIO(_Part):
    """Where the run lives and what it reads and writes: ``device``, a checkpoint every
    ``checkpoint_every`` frames (None: at the end only; needs an out dir), and ``init_from``
    (None, or a ``train-neural`` checkpoint / ``save_policy`` file whose net weights start the run:
    larger maps and another VIN ``k`` allowed, a curriculum).

    Example:
        >>> RunIO(init_from="")
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: RunIO.init_from must be None or a file path, got ''
    """

    device: str = setting("cpu", help="torch device")
    checkpoint_every: int | None = setting(None, kind="int", bounds="[1, inf)", help="frames between checkpoints (one "
                                           "at the end and on Ctrl-C anyway)", metavar="N")
    init_from: str | None = setting(None, kind="any", help="start from the net weights of this train-neural checkpoint "
                                    "or policy file (same net and layer sizes; larger maps and another --vin-k "
                                    "allowed: a curriculum)", metavar="FILE")

    def _check(self) -> None:
        if self.init_from is not None:
            _text("init_from", self.init_from, "None or a file path")


#: the part classes by kind (what a record's ``"kind"`` names)
TASKS = {c.kind: c for c in (MapTask, PoolTask)}
NETS = {c.kind: c for c in (MLPNet, OneHotNet, ConvNet, VINNet, GPPNNet, DilatedConvNet)}
ALGOS = {c.kind: c for c in (DQN, EBU, NeuralIQL)}

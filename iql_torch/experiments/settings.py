"""The settings of a reproduction, the paper's Table I, and where every default comes from.

Every setting is declared ONCE, with its default, help, choices and bounds
(:func:`~iql_torch.core.schema.setting`): the learner's in :class:`~iql_torch.learn.AlgoConfig`
(whose defaults are :data:`~iql_torch.learn.ALGOS`' ``cql`` entry), the episode budget and
the stop rule in :class:`~iql_torch.train.TrainSettings`, the run options here.
:class:`ReproduceSettings` takes the command-line settings of the first two as its own
fields, declarations and all, so a field added there is a reproduction's setting too.

Example:
    >>> from iql_torch.train import TrainSettings
    >>> ReproduceSettings().episodes == TrainSettings().max_episodes
    True
    >>> ReproduceSettings().alpha == DEFAULT_ALPHA == ALGOS["cql"].alpha
    True
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any, Sequence

from iql_torch.core.choices import REWARD_PRESETS
from iql_torch.core.schema import check_fields, key_of, setting, specs
from iql_torch.learn import ABLATIONS, ALGOS, AlgoConfig
from iql_torch.train import BACKENDS, CAPTURES, TrainSettings, capture_kwargs

__all__ = ["PAPER_TABLE1", "DEFAULT_ALPHA", "MAIN_ALGOS", "LEARNER_OPTIONS", "RESULT_KEYS", "ReproduceSettings",
           "dataclass_defaults", "settings_record", "BENCH_DEFAULTS"]

#: bench-maps' own defaults: :func:`~iql_torch.experiments.run_bench`'s ``rows``, ``algo``, ``seed`` and ``strict``
BENCH_DEFAULTS = {"rows": 10, "algo": "iql", "seed": 0, "strict": False}

#: the paper's Table I (its own 25x25 map, Python 3.6, one run after another)
PAPER_TABLE1 = {
    "cql": {"final_path": 21.5, "episodes": 1654, "time_s": 545.2},
    "sarsa": {"final_path": 23.2, "episodes": None, "time_s": 1532.0},  # "failed"
    "iql": {"final_path": 21.4, "episodes": 650, "time_s": 205.3},
}

#: the learning rate the shipped configs use; ``--alpha`` rescales every config by alpha / this
DEFAULT_ALPHA = ALGOS["cql"].alpha
#: the paper's three algorithms, the default of ``--algos``
MAIN_ALGOS = ("cql", "sarsa", "iql")
#: the AlgoConfig fields the commands set for every algorithm beside alpha, gamma and q_init (its command-line ones)
LEARNER_OPTIONS = tuple(n for n, (s, _) in specs(AlgoConfig).items() if s.cli and n not in ("alpha", "gamma", "q_init"))
#: the learner's and the budgets' command-line settings, by key: a reproduction's fields, as they are declared
_BORROWED = {key_of(cls, n): (s, d) for cls in (TrainSettings, AlgoConfig) for n, (s, d) in specs(cls).items() if s.cli}


def _borrowing(cls):
    """Give the settings class ``cls`` the fields of :data:`_BORROWED` (their declarations, by key:
    ``episodes`` for ``max_episodes``) before its ``reward`` field; their flags stay the source
    classes' (a reproduction offers no second copy of them).
    """
    ann = {}
    for k, v in cls.__annotations__.items():
        if k == "reward":
            for key, (spec, default) in _BORROWED.items():
                ann[key] = "Any"
                setattr(cls, key, dataclasses.field(default=default, metadata={
                    "schema": dataclasses.replace(spec, flag=None, cli=False, sweep=False)}))
        ann[k] = v
    cls.__annotations__ = ann
    return cls


def dataclass_defaults(cls) -> dict[str, Any]:
    """The default of every field of a dataclass (``default_factory`` called), by field name.

    Fields without a default are left out. This is how defaults are read from the one
    place they are written (the config dataclasses) instead of being written again.

    Example:
        >>> from iql_torch.train import TrainSettings
        >>> d = dataclass_defaults(TrainSettings)
        >>> d["max_episodes"] == TrainSettings().max_episodes, d["repeat"] == TrainSettings().repeat
        (True, True)
    """
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def settings_record(obj) -> dict:
    """The command-line settings of a declared settings object, by key: what a saved run records.

    Example:
        >>> settings_record(TrainSettings(max_episodes=50))
        {'episodes': 50, 'repeat': 10, 'max_env_steps': None, 'time_limit': None}
    """
    return {key_of(type(obj), n): getattr(obj, n) for n, (s, _) in specs(obj).items() if s.cli}




@dataclass
@_borrowing
class ReproduceSettings:
    """Every setting of one reproduction run (the CLI's options, less output and verbosity).

    The run options (``reward``, ``max_steps``, ``device``, ``backend``, ``capture``) are
    declared here with :func:`~iql_torch.core.schema.setting`, as the learner's are in
    :class:`~iql_torch.learn.AlgoConfig` and the budgets in :class:`~iql_torch.train.TrainSettings`.

    Attributes:
        map: a shipped map name (``"paper-25-25"``), a path to a ``.map`` / ASCII file,
            or a :class:`~iql_torch.world.GridMap`.
        start, goal: ``(x, y)``; default: the first row of the map's ``.scen`` file.
        seeds: runs per algorithm; run i of every algorithm uses seed ``seed + i``.
        seed: the base seed.
        algos: algorithm names (``cql``, ``sarsa``, ``iql`` or an ablation name).
        ablations: also run the four :data:`~iql_torch.learn.ABLATIONS` in the same batch.
        episodes, repeat, max_env_steps, time_limit, alpha, gamma, q_init, shaping, ...: every
            command-line setting of :class:`~iql_torch.train.TrainSettings` and
            :class:`~iql_torch.learn.AlgoConfig`, given to every algorithm (configs whose own
            alpha differs from :data:`DEFAULT_ALPHA`, ``cql-2x-alpha``, keep their ratio to it).
        reward, max_steps, device, backend, capture: the run options (their help is declared below).
        chunks: native backend: train the batch as this many sub-batches, one after
            another (1, the default: the whole batch as one native run, in chunks of episodes). A multiple of
            the number of algorithms splits each algorithm's runs evenly, which also
            measures each algorithm's own wall time; other values cut the batch into
            contiguous parts. The numbers do not depend on it; the torch backend ignores it.

    Example:
        >>> ReproduceSettings(seeds=3, ablations=True).algo_names()
        ['cql', 'sarsa', 'iql', 'iql-no-backtracking', 'iql-no-heuristic', 'iql-cql-epsilon', 'cql-2x-alpha']
    """

    map: object = "paper-25-25"
    start: tuple[int, int] | None = None
    goal: tuple[int, int] | None = None
    seeds: int = 30
    seed: int = 0
    algos: Sequence[str] = MAIN_ALGOS
    ablations: bool = False
    # here: episodes, repeat, max_env_steps, time_limit, alpha, gamma, q_init, shaping, trace_lambda,
    # planning_steps, planning, ...: every command-line setting of TrainSettings and AlgoConfig (_borrowing)
    reward: str = setting("octile", help="reward preset: octile (-1 / -sqrt2 per move, -5 bump) or paper (+1 goal, "
                          "-0.01 move, -1 bump)", choices=REWARD_PRESETS)
    max_steps: int | None = setting(None, kind="int", help="step cap per episode (default 4*H*W)", bounds="[1, inf)",
                                    metavar="N")
    device: str = setting("cpu", help="torch device of the batch (the native backend is CPU only)", sweep=False,
                          result=False)
    backend: str = setting("auto", help="auto: the compiled native trainer when it builds (CPU), else torch; numbers "
                           "are identical", choices=BACKENDS, sweep=False, result=False)
    chunks: int = 1
    capture: str = setting("none", help="torch backend: run sync-free blocks of 8 steps as a CUDA graph (CUDA only) "
                           "or torch.compile'd (minutes to compile); selects the torch backend; numbers are identical",
                           choices=CAPTURES, sweep=False, result=False)

    def __post_init__(self):
        self.algos = tuple(self.algos)
        check_fields(self)  # the run options, and the learner's and the budgets' settings as their classes declare them
        for name in ("seeds", "seed", "chunks"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not -(2**63) <= v < 2**63):
                raise ValueError(f"{name} must be an integer in the int64 range, got {v!r}")
        if self.seed + self.seeds - 1 >= 2**63:
            raise ValueError(f"seed {self.seed} + seeds {self.seeds} - 1 is past the int64 range of seeds")
        if self.seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {self.seeds}")
        if not self.algos:
            raise ValueError("give at least one algorithm")
        if self.chunks < 1:
            raise ValueError(f"chunks must be >= 1, got {self.chunks}")
        capture_kwargs(None if self.capture == "none" else self.capture, self.backend)  # validates ("none": None)
        known = {**ALGOS, **ABLATIONS}
        for a in self.algo_names():
            if a not in known:
                raise ValueError(f"unknown algorithm {a!r}; choose from {', '.join(known)}")
        if len(set(self.algo_names())) != len(self.algo_names()):
            raise ValueError(f"an algorithm is listed twice: {', '.join(self.algo_names())}")

    def learner_options(self) -> dict:
        """The :class:`~iql_torch.learn.AlgoConfig` fields these settings give every algorithm
        beside alpha, gamma and q_init (what :func:`~iql_torch.experiments.algo_configs` takes).

        Example:
            >>> ReproduceSettings(planning_steps=5).learner_options()["planning_steps"]
            5
        """
        return {k: getattr(self, k) for k in LEARNER_OPTIONS}

    def algo_names(self) -> list[str]:
        """The batch's algorithms in order (``algos`` then, with ``ablations``, the ablations).

        Example:
            >>> ReproduceSettings(algos=("iql", "cql")).algo_names()
            ['iql', 'cql']
        """
        names = list(self.algos)
        if self.ablations:
            names += [a for a in ABLATIONS if a not in names]
        return names

    def as_dict(self) -> dict:
        """Plain, JSON/TOML-friendly values (the map by name or path).

        Example:
            >>> d = ReproduceSettings(map="empty-8-8", start=(0, 0), goal=(3, 2)).as_dict()
            >>> d["map"], d["start"], d["algos"]
            ('empty-8-8', [0, 0], ['cql', 'sarsa', 'iql'])
        """
        d = dataclasses.asdict(self)
        d["map"] = getattr(self.map, "name", None) if not isinstance(self.map, (str, os.PathLike)) else os.fspath(self.map)
        d["algos"] = list(self.algos)
        for k in ("start", "goal"):
            d[k] = None if d[k] is None else list(d[k])
        return d


#: the :class:`ReproduceSettings` fields that determine a run's numbers: what ``render`` reads back from a
#: saved run to train it again (the declared settings that change results, and the run's inputs)
RESULT_KEYS = ("start", "goal", "seeds", "seed", "algos", "ablations",
               *(k for k, (s, _) in specs(ReproduceSettings).items() if s.result))

"""The settings of a neural run (:func:`iql_torch.rl.train_neural`): :class:`NeuralSettings`,
the composition of its parts (:mod:`iql_torch.train.neural_parts`).

Torch-free on purpose: the command line derives its ``train-neural`` options from the parts'
fields (:data:`OPTION_FIELDS`, :meth:`NeuralSettings.option_specs`, :meth:`NeuralSettings.from_options`) without importing TorchRL.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from iql_torch.core.schema import SettingError, Spec, check_fields, setting, specs

from .neural_parts import (ALGOS, DQN, EBU, NETS, TASKS, Collection, ConvNet, DilatedConvNet, Evaluation, Exploration,
                           GPPNNet, MapTask, MLPNet, PoolTask, RunIO, VINNet, _Learner)

__all__ = ["NeuralSettings", "OPTION_FIELDS", "CHOOSERS"]

#: the options that pick a part's class: ``--pool`` (a pool task), ``--net``, ``--algo``
CHOOSERS = {
    "pool": Spec("train on a map pool (random:HxW:DENSITY, a folder or comma-separated .map files; needs --net "
                 "conv|vin); held-out: fresh draws", "str", none=True, metavar="SPEC"),
    "net": Spec("Q-network: mlp (position, goal) or onehot (cell, goal) on one map; conv or vin (map channels) on a "
                "pool", "str", choices=tuple(NETS)),
    "algo": Spec("dqn, ebu (Episodic Backward Update), iql (EBU + staged)", "str", choices=tuple(ALGOS)),
}
_CHOOSER_DEFAULTS = {"pool": None, "net": "mlp", "algo": "dqn"}

#: ``train-neural``'s options in ``--help`` order: (part, its class, field) or (chooser, None, None)
OPTION_FIELDS = (
    ("task", MapTask, "map"), ("task", MapTask, "scen"), ("evaluation", Evaluation, "n_eval"),
    ("task", MapTask, "n_train"), ("task", MapTask, "pairs_seed"), ("pool", None, None), ("net", None, None),
    ("net", MLPNet, "hidden"), ("net", ConvNet, "channels"), *(("net", VINNet, f) for f in specs(VINNet)),
    *(("net", GPPNNet, f) for f in specs(GPPNNet)), *(("net", DilatedConvNet, f) for f in specs(DilatedConvNet)),
    ("algo", None, None), ("exploration", Exploration, "mode"), ("collection", Collection, "frames"),
    ("collection", Collection, "num_envs"), ("collection", Collection, "frames_per_batch"),
    *(("algo", EBU if f == "beta" else _Learner, f) for f in ("lr", "optimizer", "gamma", "beta", "batch_size",
                                                              "updates_per_batch", "target_update", "capacity")),
    ("algo", DQN, "double"), *(("exploration", Exploration, f) for f in ("eps_start", "eps_end", "eps_decay",
                                                                         "heuristic_episodes")),
    ("collection", Collection, "max_steps"), ("evaluation", Evaluation, "every"),
    ("evaluation", Evaluation, "max_steps"), ("collection", Collection, "n_actions"),
    ("collection", Collection, "corner_cutting"), ("seed", None, None), ("io", RunIO, "device"),
    ("io", RunIO, "checkpoint_every"), ("io", RunIO, "init_from"), ("task", MapTask, "goal"),
    ("task", MapTask, "start"), *(("algo", DQN, f) for f in ("prioritized", "priority_alpha", "priority_beta")),
)


def _dest(spec: Spec, name: str) -> str:
    return (spec.flag or "--" + name.replace("_", "-"))[2:].replace("-", "_")


def _part_fields(cls) -> set:
    return {f.name for f in dataclasses.fields(cls)}


@dataclass(frozen=True)
class NeuralSettings:
    """A :func:`train_neural` run: a task, a net, an algorithm, exploration, collection, evaluation,
    I/O and a seed; each part checks its own fields, this class how they fit together.

    Attributes:
        task: :class:`MapTask` (one map's pairs or a fixed goal) or :class:`PoolTask` (a map pool).
        net: :class:`MLPNet` / :class:`OneHotNet` on a map, :class:`ConvNet` / :class:`VINNet` on a pool.
        algo: :class:`DQN`, :class:`EBU` or :class:`NeuralIQL` with their learning parameters.
        exploration, collection, evaluation, io: :class:`Exploration`, :class:`Collection`,
            :class:`Evaluation`, :class:`RunIO`.
        seed: seeds the net's initialisation, env b's stream (``seed + b``) and the replay sampler.

    Example:
        >>> from iql_torch.train.neural_parts import NeuralIQL
        >>> s = NeuralSettings(algo=NeuralIQL(), collection=Collection(frames=640))
        >>> s.resolved_exploration(), s.algo.resolved_batch_size()
        ('staged', 4)
        >>> NeuralSettings(task=PoolTask("random:8x8:0.2"))
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: NeuralSettings: net 'mlp' does not fit pool 'random:8x8:0.2' (its maps change every episode): use net conv or vin (ConvNet, VINNet) with a pool
    """

    task: MapTask | PoolTask = MapTask()
    net: Any = MLPNet()
    algo: DQN | EBU = DQN()
    exploration: Exploration = Exploration()
    collection: Collection = Collection()
    evaluation: Evaluation = Evaluation()
    io: RunIO = RunIO()
    seed: int = setting(0, help="seed (net init, env streams, replay sampling)")

    def __post_init__(self):
        for name in (*_CHOSEN_PARTS, *_PLAIN):
            want = tuple(_CHOSEN_PARTS[name].values()) if name in _CHOSEN_PARTS else (_PLAIN[name],)
            if type(getattr(self, name)) not in want:
                raise SettingError(f"NeuralSettings.{name} must be a {' or '.join(c.__name__ for c in want)}, "
                                   f"got {getattr(self, name)!r}")
        check_fields(self)
        pool = self.task.kind == "pool"
        if pool and not self.net.on_pool:
            raise SettingError(f"NeuralSettings: net {self.net.kind!r} does not fit pool {self.task.spec!r} (its maps "
                               "change every episode): use net conv or vin (ConvNet, VINNet) with a pool")
        if not pool and self.net.on_pool:
            raise SettingError(f"NeuralSettings: net {self.net.kind!r} reads the map channels of a pool: give a pool "
                               "(PoolTask('random:16x16:0.2')), or use net mlp / onehot (MLPNet, OneHotNet) on a map")

    def resolved_exploration(self) -> str:
        """``exploration.mode``, or its default: ``"staged"`` for neural IQL and for DQN on a fixed map
        (with epsilon-greedy alone few early episodes reach their goal there, docs/neural.md), else
        ``"egreedy"`` (EBU, and DQN on a pool).

        Example:
            >>> [NeuralSettings(algo=ALGOS[a]()).resolved_exploration() for a in ("dqn", "ebu", "iql")]
            ['staged', 'egreedy', 'staged']
        """
        if self.exploration.mode:
            return self.exploration.mode
        return "staged" if self.algo.kind == "iql" or (self.algo.kind == "dqn" and self.task.kind == "map") \
            else "egreedy"

    # ------------------------------------------------------------------ records and options

    def to_record(self) -> dict:
        """The settings as plain data (what checkpoints and ``results.json`` hold): each part a dict
        of its fields, with ``"kind"`` for the task, the net and the algorithm.

        Example:
            >>> r = NeuralSettings().to_record()
            >>> r["net"], r["algo"]["kind"], r["seed"]
            ({'kind': 'mlp', 'hidden': (128, 128)}, 'dqn', 0)
        """
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if dataclasses.is_dataclass(v):
                kind = {"kind": v.kind} if f.name in _CHOSEN_PARTS else {}
                v = {**kind, **{g.name: getattr(v, g.name) for g in dataclasses.fields(v)}}
            out[f.name] = v
        return out

    @classmethod
    def from_record(cls, record: dict) -> "NeuralSettings":
        """Rebuild settings from :meth:`to_record`'s dict, checked as on construction (:class:`SettingError`
        naming the part and the entry; a field missing from a part: its default).

        Example:
            >>> r = NeuralSettings(net=MLPNet(hidden=(16,))).to_record()
            >>> NeuralSettings.from_record(r).net
            MLPNet(hidden=(16,))
            >>> NeuralSettings.from_record({**r, "algo": {"kind": "dqn", "gamma": 5.0}})
            Traceback (most recent call last):
            ...
            iql_torch.core.schema.SettingError: DQN.gamma must be a number in [0, 1], got 5.0
        """
        if not isinstance(record, dict):
            raise SettingError(f"the settings are a {type(record).__name__}, not a dict")
        unknown = sorted(set(map(str, record)) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise SettingError(f"unknown settings part(s) {unknown}")
        parts = {}
        for name, v in record.items():
            if name == "seed":
                parts[name] = v
                continue
            if not isinstance(v, dict):
                raise SettingError(f"{name}: a {type(v).__name__}, not a dict")
            fields = dict(v)
            kinds = _CHOSEN_PARTS.get(name)
            part_cls = _PLAIN.get(name)
            if kinds is not None:
                kind = fields.pop("kind", None)
                if kind not in kinds:
                    raise SettingError(f"{name}: kind must be one of {', '.join(kinds)}, got {kind!r}")
                part_cls = kinds[kind]
            extra = sorted(set(map(str, fields)) - _part_fields(part_cls))
            if extra:
                raise SettingError(f"{name}: unknown field(s) {extra} of {part_cls.__name__}")
            try:
                parts[name] = part_cls(**fields)
            except TypeError as e:
                raise SettingError(f"{name}: {e}") from None
        return cls(**parts)

    @staticmethod
    def option_specs() -> dict[str, tuple[Spec, Any, str, type | None, str | None]]:
        """``train-neural``'s options: dest -> (spec, default, part, class, field), in ``--help`` order.

        Example:
            >>> o = NeuralSettings.option_specs()
            >>> [(d, part, cls.__name__, name) for _, d, part, cls, name in (o["vin_k"], o["envs"])]
            [(20, 'net', 'VINNet', 'k'), (16, 'collection', 'Collection', 'num_envs')]
        """
        out = {}
        for part, cls, name in OPTION_FIELDS:
            if cls is None:
                if part == "seed":
                    spec, default = specs(NeuralSettings)["seed"]
                    out["seed"] = (spec, default, "seed", None, None)
                else:
                    out[part] = (CHOOSERS[part], _CHOOSER_DEFAULTS[part], part if part != "pool" else "task", None, None)
                continue
            spec, default = specs(cls)[name]
            out[_dest(spec, name)] = (spec, default, part, cls, name)
        return out

    @classmethod
    def from_options(cls, opts: dict) -> "NeuralSettings":
        """Settings from ``train-neural``'s options (their dests as keys: ``vin_k``, ``envs``...; missing
        ones: their defaults). ``--pool`` picks a :class:`PoolTask`, ``--net`` and ``--algo`` their
        classes; an option of another class is not used, but ``--double-dqn`` / ``--prioritized``
        without dqn and ``--goal`` / ``--start`` with a pool are refused.

        Example:
            >>> s = NeuralSettings.from_options({"pool": "random:8x8:0.2", "net": "vin", "vin_k": 5, "algo": "iql"})
            >>> type(s.task).__name__, s.net.k, s.algo.kind
            ('PoolTask', 5, 'iql')
            >>> NeuralSettings.from_options({"algo": "sarsa"})
            Traceback (most recent call last):
            ...
            iql_torch.core.schema.SettingError: algo must be one of dqn, ebu, iql, got 'sarsa'
        """
        table = cls.option_specs()
        unknown = sorted(set(opts) - set(table))
        if unknown:
            raise SettingError(f"unknown train-neural option(s) {unknown}")
        get = lambda d: opts.get(d, table[d][1])  # noqa: E731
        for d in ("net", "algo"):
            if get(d) not in CHOOSERS[d].choices:
                raise SettingError(f"{d} must be one of {', '.join(CHOOSERS[d].choices)}, got {get(d)!r}")
        chosen = {"task": PoolTask if get("pool") is not None else MapTask, "net": NETS[get("net")],
                  "algo": ALGOS[get("algo")]}
        if chosen["task"] is PoolTask:
            for d in ("goal", "start"):
                if get(d) is not None:
                    raise SettingError(f"{d} is a fixed-goal task on map: it does not go with pool")
        if chosen["algo"] is not DQN:
            for d, why in (("double_dqn", ""), ("prioritized", " (its replay of single transitions)")):
                if get(d):
                    raise SettingError(f"{d} applies to algo='dqn' only{why}")
        fields: dict[str, dict] = {}
        for d, (_, _, part, owner, name) in table.items():
            if owner is None or d not in opts:
                continue
            if issubclass(chosen.get(part, owner), owner):
                fields.setdefault(part, {})[name] = opts[d]
        if chosen["task"] is PoolTask:
            fields["task"] = {"spec": opts["pool"]}
        parts = {p: chosen.get(p, _PLAIN.get(p))(**fields.get(p, {})) for p in (*_CHOSEN_PARTS, *_PLAIN)}
        return cls(**parts, **({"seed": opts["seed"]} if "seed" in opts else {}))


_CHOSEN_PARTS = {"task": TASKS, "net": NETS, "algo": ALGOS}
_PLAIN = {"exploration": Exploration, "collection": Collection, "evaluation": Evaluation, "io": RunIO}

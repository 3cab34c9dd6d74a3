"""The command line's options: one table of :class:`Opt` per command, the parser, and the
merge of defaults < config file < explicit flags.

Every default is read from where it is defined, never written again here: the
hyperparameters' from :class:`~iql_torch.experiments.ReproduceSettings` (which reads
them from :data:`~iql_torch.learn.ALGOS` and :class:`~iql_torch.train.TrainSettings`),
bench-maps' own from :data:`~iql_torch.experiments.BENCH_DEFAULTS` (:func:`~iql_torch.experiments.run_bench`'s);
``--help`` shows them. Nothing here imports torch: the commands import what they run.

Example:
    >>> from iql_torch.train import TrainSettings
    >>> opts, _ = resolve_options("train", {})
    >>> opts["episodes"] == TrainSettings().max_episodes, opts["algo"]
    (True, 'iql')
"""

from __future__ import annotations

import argparse
import re
import sys

from iql_torch.core.schema import cli_options
from iql_torch.experiments import BENCH_DEFAULTS, ReproduceSettings, dataclass_defaults
from iql_torch.learn import AlgoConfig
from iql_torch.train import TrainSettings
from iql_torch.viz import SNAPSHOT_EVERY

from .conflicts import CONFLICTS, NEEDS, check_conflicts
from .endpoints import robot_options
from .recipe import RECIPES
from .report import QUIET_HELP
from .values import (
    Opt, bool_value, choice_value, device_value, float_value, indices_value, int_value,
    names_value, neural_value, path_value, pool_value, spec_value, str_value, xy_value,
)

__all__ = ["PROG", "COMMANDS", "OWN_CONFIG_COMMANDS", "UsageError", "Opt", "OPTIONS", "CONFLICTS", "NEEDS", "build_parser",
           "resolve_options", "check_conflicts", "command_options", "declared_options"]

#: the program's name in messages and ``--help``
PROG = "iql-torch"
#: the commands, in ``--help`` order
COMMANDS = ("reproduce", "train", "train-neural", "bench-maps", "demo", "render", "evaluate", "sweep")


class UsageError(Exception):
    """A bad command line (reported as one line, exit status 2).

    Example:
        >>> build_parser().parse_args(["reproduce", "--seeds", "x"])
        Traceback (most recent call last):
        ...
        iql_torch.cli.options.UsageError: argument --seeds: expected an integer, got 'x' (see 'iql-torch reproduce --help')
    """


# a value that starts with a minus sign: a number, -inf / -nan, or a cell such as -1,0
_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(f"{message} (see '{self.prog} --help')")

    def parse_known_args(self, args=None, namespace=None):
        # argparse takes "-1,0", "-1e3" or "-inf" for an option: glue such a value to its flag
        args = list(sys.argv[1:] if args is None else args)
        takes_value = {o.flag for opts in OPTIONS.values() for o in opts if not o.flag_only}
        out = []
        for a in args:
            if out and out[-1] in takes_value and _NEGATIVE_VALUE.match(a):
                out[-1] = f"{out[-1]}={a}"
            else:
                out.append(a)
        return super().parse_known_args(out, namespace)


# Defaults are read, not written: the hyperparameters' from the config dataclasses (via
# ReproduceSettings, which reads ALGOS["cql"] and TrainSettings), bench-maps' own from BENCH_DEFAULTS
# (run_bench's), render's from the viz room's defaults.
_REP = dataclass_defaults(ReproduceSettings)
_BENCH = BENCH_DEFAULTS


def declared_options(cls, **convs) -> list[Opt]:
    """The options of a settings dataclass's declared fields (:func:`~iql_torch.core.schema.cli_options`):
    flag, default, help and checks all read from the fields (``convs``: a stricter command-line
    converter for some, e.g. a device that must exist here).

    Example:
        >>> [(o.flag, o.default) for o in declared_options(TrainSettings)]
        [('--episodes', 3000), ('--repeat', 10), ('--max-env-steps', None), ('--time-limit', None)]
    """
    return [Opt(o.flag, convs.get(o.name) or spec_value(o.spec, o.flag[2:].replace("-", "_")), o.default, o.spec.help,
                flag_only=o.spec.kind == "bool", metavar=o.metavar) for o in cli_options(cls)]


def _hyper(algo_cls=AlgoConfig) -> list[Opt]:
    return [
        *declared_options(TrainSettings), *declared_options(algo_cls),
        *declared_options(ReproduceSettings, device=device_value),
        Opt("--threads", int_value(1), None, "torch / native threads, at most the CPUs usable (default: every usable "
            "CPU on the native backend, 1 on torch, as measured by benchmarks/threads.py)", metavar="N"),
        Opt("--quiet", bool_value, False, QUIET_HELP, flag_only=True),
    ]


def _where() -> list[Opt]:
    return [
        Opt("--map", path_value, None, "a shipped map name (see envs/) or a path to a .map / ASCII map file (default: "
            f"the map --scen names, else {_REP['map']})", metavar="MAP"),
        Opt("--start", xy_value, None, "start cell X,Y (default: the first row of the map's .scen)", metavar="X,Y"),
        Opt("--goal", xy_value, None, "goal cell X,Y", metavar="X,Y"),
    ]


def command_options(algo_cls=AlgoConfig) -> dict[str, list[Opt]]:
    """Every command's options, the learner's read from ``algo_cls`` (:class:`~iql_torch.learn.AlgoConfig`
    or a subclass with more fields).

    Example:
        >>> "--planning-steps" in [o.flag for o in command_options()["train"]]
        True
    """
    rep = [Opt("--map", path_value, _REP["map"], "a shipped map name (see envs/) or a path to a .map / ASCII map file",
               metavar="MAP")] + _where()[1:] + [
        Opt("--seeds", int_value(1), _REP["seeds"], "how many runs per algorithm (a count, not a seed: --seed S "
            "is the first seed); run i of every algorithm uses seed S+i", metavar="N"),
        Opt("--seed", int_value(), _REP["seed"], "the first seed S (not a count: --seeds N is how many runs)",
            metavar="S"),
        Opt("--algos", names_value, tuple(_REP["algos"]), "comma-separated algorithms", metavar="A,B"),
        Opt("--ablations", bool_value, _REP["ablations"], "also run IQL without backtracking / without the heuristic / "
            "with CQL's epsilon, and CQL with twice the learning rate, in the same batch", flag_only=True),
        Opt("--out", path_value, "results/reproduce", "output folder", metavar="DIR"),
        Opt("--chunks", int_value(1), _REP["chunks"], "native backend: train the batch as K sub-batches one after "
            "another (1: the whole batch as one native run); a multiple of the number of algorithms also times each "
            "algorithm; the numbers do not depend on it", metavar="K"),
        Opt("--no-figures", bool_value, False, "skip the PNG figures", flag_only=True),
    ] + _hyper(algo_cls)
    train = _where() + robot_options() + [
        Opt("--algo", str_value, "iql", "algorithm: cql, sarsa, iql or an ablation name"),
        Opt("--scen", path_value, None, "take start and goal from this .scen file (with --row)", metavar="FILE"),
        Opt("--row", int_value(0), 0, "0-based row of --scen", metavar="N"),
        Opt("--seeds", int_value(1), 5, "how many runs (a count, not a seed: --seed S is the first seed), seeds "
            "S..S+N-1, trained as one batch", metavar="N"),
        Opt("--seed", int_value(), _REP["seed"], "the first seed S (not a count: --seeds N is how many runs)",
            metavar="S"),
        Opt("--out", path_value, "results/train", "output folder", metavar="DIR"),
        Opt("--checkpoint", path_value, None, "write a checkpoint here, on either backend (default with --checkpoint-every "
            "or --resume: OUT/checkpoint.pt); Ctrl-C writes a last one", metavar="FILE"),
        Opt("--checkpoint-every", int_value(1), None, "steps between checkpoints (default 20000; native: at the first "
            "chunk of episodes past it)", metavar="STEPS"),
        Opt("--resume", bool_value, False, "continue from --checkpoint (its config and backend must match)", flag_only=True),
        Opt("--tensorboard", bool_value, False, "also write the learning curves to TensorBoard (OUT/tb; needs "
            "tensorboard: pip install -e '.[tensorboard]'); OUT/curves.csv is written anyway", flag_only=True),
        Opt("--stop-after", int_value(1), None, "stop after this many steps (simulates an interruption)", hidden=True,
            config=False),
    ] + _hyper(algo_cls)
    bench = [
        Opt("--map", path_value, None, "a shipped map name or a .map path (default: the map named in --scen)", metavar="MAP"),
        Opt("--scen", path_value, None, "scenario file (default: the shipped map's)", metavar="FILE"),
        Opt("--maps", path_value, None, "several maps, one batch each, on their own .scen files: comma-separated files, "
            "glob patterns ('envs/*.map') or shipped names; a per-map table and totals", metavar="GLOBS"),
        Opt("--rows", int_value(1), _BENCH["rows"], "use the first N scenario rows (one batch element each)", metavar="N"),
        Opt("--algo", str_value, _BENCH["algo"], "algorithm"),
        Opt("--seed", int_value(), _BENCH["seed"], "base seed (row i uses SEED+i)"),
        Opt("--json", path_value, None, "also write the results as JSON here", metavar="FILE"),
        Opt("--strict", bool_value, _BENCH["strict"], "a scenario file naming another map, or an optimal_length the map's "
            "shortest path disagrees with, is an error (default: a warning)", flag_only=True),
    ] + _hyper(algo_cls)
    demo = [
        Opt("--map", path_value, _REP["map"], "a shipped map name or a map path", metavar="MAP"),
        Opt("--start", xy_value, None, "start cell X,Y", metavar="X,Y"),
        Opt("--goal", xy_value, None, "goal cell X,Y", metavar="X,Y"),
        *robot_options(),
        Opt("--seed", int_value(), _REP["seed"], "seed"),
        Opt("--print-map", bool_value, False, "print the map with the path even when it is wider than 80 columns",
            flag_only=True),
    ] + _hyper(algo_cls)
    figures = Opt("--figures", path_value, None, "draw each row's learned path against the optimum, one PNG per row in "
                  "this folder", metavar="DIR")
    bench.insert(1 + next(i for i, o in enumerate(bench) if o.flag == "--json"), figures)
    render = [
        Opt("--run", path_value, None, "a folder written by reproduce or train (its results.json): the run is trained "
            "again from it, exactly (the saved runs keep no Q-tables)", metavar="DIR"),
        Opt("--checkpoint", path_value, None, "a train checkpoint: its Q-tables as they are", metavar="FILE"),
        Opt("--what", choice_value("heatmap", "arrows", "paths", "episode", "learning"), "heatmap",
            "heatmap: state values; arrows: greedy actions; paths: learned path vs optimum (PNG or SVG); "
            "episode: the greedy episode; learning: values and greedy path every --every episodes (GIF)"),
        Opt("--out", path_value, None, "the picture to write (.png / .svg, or .gif for episode and learning)",
            metavar="FILE"),
        Opt("--envs", indices_value, (0,), "envs of the batch to draw, one panel each, at most 64 (episode and learning: one env; "
            "reproduce runs are algorithm-major: env a*seeds+i is run i of algorithm a)", metavar="I,J"),
        Opt("--every", int_value(1), SNAPSHOT_EVERY, "learning: episodes between two frames", metavar="N"),
        Opt("--map", path_value, None, "the run's map, where the name or path it was given is not found from here",
            metavar="MAP"),
        Opt("--quiet", bool_value, False, QUIET_HELP, flag_only=True),
    ]
    return {"reproduce": rep, "train": train, "train-neural": _neural_options(), "bench-maps": bench, "demo": demo,
            "render": render, "evaluate": _evaluate_options(), **_sweep_options()}


# --- evaluate (map-conditioned policies on map pools; additive block) ---
def _evaluate_options() -> list[Opt]:
    return [
        Opt("--checkpoint", path_value, None,
            "the policy to judge: a save_policy file or a train-neural checkpoint (a conv / vin net plays any map, an "
            "mlp / onehot net maps of its training map's size)", metavar="FILE"),
        Opt("--map", path_value, None, "a shipped map name or a .map path (its scenario rows, or --scen's)", metavar="MAP"),
        Opt("--scen", path_value, None, "scenario file (default: the map's own)", metavar="FILE"),
        Opt("--rows", int_value(1), None, "the first N scenario rows (default: all)", metavar="N"),
        Opt("--pool", pool_value, None, "instead of --map: random:HxW:DENSITY (fresh random maps), a folder or a "
            "comma-separated list of .map files (their .scen rows drawn at random)", metavar="SPEC"),
        Opt("--pad", bool_value, False, "--pool of map files: pad smaller maps to the largest with blocked cells",
            flag_only=True),
        Opt("--episodes", int_value(1), 100, "--pool: episodes, one per env (env i seeded SEED+i)", metavar="N"),
        Opt("--seed", int_value(0), 0, "--pool: base seed"),
        Opt("--max-steps", int_value(1), None, "step cap per episode (default 4*H*W)", metavar="N"),
        Opt("--vin-k", int_value(1), None, "a VIN policy: plan with a fixed K value-iteration passes (default: as "
            "many as the values need, see --vin-tol; a fixed K should be at least the longest path in moves); a GPPN "
            "policy: K passes of its gated cell (default: as trained)",
            metavar="K"),
        Opt("--vin-tol", float_value(0.0), None, "a VIN policy without --vin-k: iterate until one pass changes the "
            "values by at most TOL on every map's free cells (default 0.001), at most --vin-max-k passes",
            metavar="TOL"),
        Opt("--vin-max-k", int_value(1), None, "a VIN policy without --vin-k: the cap on its passes (default 4 x "
            "(H + W) of the map)", metavar="N"),
        Opt("--vin-legal", bool_value, False, "a VIN policy with a fixed kernel: its value iterations take V's max "
            "over the legal moves only (no move into a blocked cell or through a blocked corner)", flag_only=True),
        Opt("--device", device_value, "cpu", "torch device"),
        Opt("--tabular-episodes", int_value(1), None, "also train tabular IQL on each row's own map for up to E episodes "
            "and report it beside the policy (a yardstick; default: skip)", metavar="E"),
        Opt("--json", path_value, None, "also write the results as JSON here", metavar="FILE"),
        Opt("--quiet", bool_value, False, QUIET_HELP, flag_only=True),
    ]


# ----------------------------------------------------------------------------- sweep (additive block)
#: commands whose --config is their own input file, not a file of options (sweep: the sweep file)
OWN_CONFIG_COMMANDS = ("sweep",)


def _ray_target(v):
    """``none``, ``local``, ``auto`` or a Ray cluster address (``HOST:PORT``, ``ray://HOST:PORT``)."""
    if not isinstance(v, str) or not v.strip():
        raise argparse.ArgumentTypeError(f"expected none, local, auto or a Ray address, got {v!r}")
    return v.strip()


def _sweep_options() -> dict[str, list[Opt]]:
    return {"sweep": [
        Opt("--ray", _ray_target, None, "where the shards run: local (a Ray started here), auto (the running "
            "cluster), a cluster ADDRESS, or none (in-process, no Ray needed) (default: local where Ray is "
            "installed, else none, with a note)", metavar="WHERE"),
        Opt("--out", path_value, "results/sweep", "output folder (shards/, results.csv or .parquet, summary.csv)",
            metavar="DIR"),
        Opt("--resume", bool_value, False, "finish the sweep in --out: only the shards missing there run", flag_only=True),
        Opt("--workers", int_value(1), None, "--ray local: the CPUs the local Ray starts with (default: all)",
            metavar="N"),
        Opt("--quiet", bool_value, False, QUIET_HELP, flag_only=True),
    ]}


# ----------------------------------------------------------------------------- train-neural
# Its options, defaults and help are the fields of NeuralSettings' parts (iql_torch.train: torch-free,
# so no TorchRL import here).

def _neural_options() -> list[Opt]:
    from iql_torch.train import NeuralSettings

    none_or = lambda conv: (lambda v: None if v in (None, "none", "None") else conv(v))  # noqa: E731
    special = {  # dest -> converter, where a value is more than its declared kind
        "map": path_value, "scen": none_or(path_value), "pool": none_or(pool_value), "hidden": neural_value("sizes"),
        "conv_channels": neural_value("sizes"), "dilated_channels": neural_value("sizes"),
        "dilated_dilations": none_or(neural_value("sizes")), "target_update": neural_value("target"),
        "n_actions": neural_value("moves"), "device": device_value, "init_from": none_or(path_value),
        "goal": none_or(xy_value), "start": none_or(xy_value),
    }
    opts = []
    for dest, (spec, default, *_) in NeuralSettings.option_specs().items():
        conv = bool_value if spec.kind == "bool" else special.get(dest) or spec_value(spec, dest)
        opts.append(Opt("--" + dest.replace("_", "-"), conv, default, spec.help, flag_only=spec.kind == "bool",
                        metavar=spec.metavar))
    return opts + [
        Opt("--out", path_value, "results/train-neural", "output folder (results.json, log/, checkpoint.pt)", metavar="DIR"),
        Opt("--resume", bool_value, False, "continue from OUT/checkpoint.pt (same settings; --frames may grow)",
            flag_only=True),
        Opt("--tensorboard", bool_value, False, "also log to TensorBoard (OUT/tb; needs tensorboard: pip install -e '.[tensorboard]')", flag_only=True),
        Opt("--threads", int_value(1), 1, "torch threads", metavar="N"),
        Opt("--recipe", choice_value(*RECIPES), None, "a named preset of these flags, in stages: planner = the "
            "VIN-Bellman curriculum of docs/neural.md (neural IQL on random:8x8:0.2 into OUT/stage-8x8, then on "
            "random:16x16:0.2 from that net into OUT); a flag given beside it applies to every stage (--init-from: "
            "the first)", metavar="NAME"),
        Opt("--quiet", bool_value, False, QUIET_HELP, flag_only=True),
    ]


#: every command's options, in --help order
OPTIONS = command_options()

_HELP = {
    "reproduce": "the paper's Table I and Figs. 2-5 in one batched run",
    "train": "train one configuration (checkpoints, resume)",
    "train-neural": "train a Q-network (DQN, EBU, neural IQL) on start/goal pairs; greedy success on held-out ones",
    "bench-maps": "learned path vs optimum on the rows of a .scen file",
    "demo": "a few seconds of IQL on a shipped map, printed as ASCII",
    "render": "pictures of a saved run: value heatmap, policy arrows, paths, episode and learning GIFs",
    "evaluate": "a trained net's greedy paths vs the planner on scenario rows or fresh random maps",
    "sweep": "a grid of algorithms x hyperparameters x maps x seeds from a sweep file, on Ray or in-process",
}


def option_help(o: Opt) -> str:
    """An option's ``--help`` text: its help, then its converter's choices and its default, where it has them.

    Example:
        >>> option_help(Opt("--backend", choice_value("auto", "torch"), "auto", "which trainer"))
        'which trainer (choices: auto, torch; default: auto)'
        >>> option_help(Opt("--seeds", int_value(1), 5, "runs")), option_help(Opt("--x", str_value, None, "x"))
        ('runs (default: 5)', 'x')
    """
    d = ",".join(map(str, o.default)) if isinstance(o.default, tuple) else o.default
    extra = [f"choices: {', '.join(map(str, o.conv.choices))}"] if getattr(o.conv, "choices", None) else []
    extra += [] if d is None or d is False else [f"default: {d}"]
    return f"{o.help} ({'; '.join(extra)})" if extra else o.help


def package_version() -> str:
    """The installed package's version (what ``iql-torch --version`` prints).

    Example:
        >>> package_version()
        '0.1.0'
    """
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("iql_torch")
    except PackageNotFoundError:  # a checkout on PYTHONPATH, not installed
        return "unknown (not installed: pip install -e .)"


def build_parser(options: "dict[str, list[Opt]] | None" = None) -> argparse.ArgumentParser:
    """The argument parser of ``options`` (default :data:`OPTIONS`; every option's default is left
    out, so explicit flags can be told apart).

    Example:
        >>> vars(build_parser().parse_args(["reproduce", "--seeds", "3"]))
        {'command': 'reproduce', 'seeds': 3}
    """
    top = _Parser(prog=PROG, description="Batched tabular Q-learning path planning: CQL, SARSA and the paper's IQL.")
    top.add_argument("--version", action="version", version=f"{PROG} {package_version()}")
    sub = top.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        p = sub.add_parser(name, help=_HELP[name], description=_HELP[name])
        p.add_argument("--config", type=path_value, default=argparse.SUPPRESS, metavar="FILE",
                       help="TOML (or YAML) config file: defaults < config < flags")
        for o in (options or OPTIONS)[name]:
            h = argparse.SUPPRESS if o.hidden else option_help(o)
            if o.flag_only:
                p.add_argument(o.flag, action="store_true", default=argparse.SUPPRESS, help=h)
            else:
                p.add_argument(o.flag, type=o.conv, default=argparse.SUPPRESS, help=h, metavar=o.metavar)
    return top


def resolve_options(command: str, explicit: dict, config_path: str | None = None,
                    options: "dict[str, list[Opt]] | None" = None) -> tuple[dict, list[str]]:
    """Merge defaults < config file < explicit flags for one command (``options``: default :data:`OPTIONS`).

    Returns the options dict and which keys came from the config file. Flat keys that
    only another command knows are ignored (one file may serve several commands); keys
    no command knows, any unknown key in a ``[command]`` table, and bad values are
    :class:`~iql_torch.experiments.ConfigError`.

    Example:
        >>> opts, _ = resolve_options("reproduce", {"seeds": 3})
        >>> opts["seeds"], opts["episodes"] == ReproduceSettings().episodes, opts["algos"]
        (3, True, ('cql', 'sarsa', 'iql'))
    """
    from iql_torch.experiments import ConfigError, load_config_file, normalise_keys, section_for

    options = options or OPTIONS
    specs = {o.dest: o for o in options[command]}
    opts = {k: o.default for k, o in specs.items()}
    from_file = []
    if config_path is not None:
        raw = load_config_file(config_path)
        data = section_for(raw, command, set(COMMANDS))
        elsewhere = {o.dest for c in COMMANDS if c != command for o in options[c]}
        own_table = raw.get(command)
        own = normalise_keys(own_table) if isinstance(own_table, dict) else {}
        for k, v in data.items():
            if k not in specs and k in elsewhere and k not in own:
                continue  # a flat key meant for another command
            if k not in specs or not specs[k].config or specs[k].hidden:
                known = ", ".join(sorted(s for s in specs if specs[s].config and not specs[s].hidden))
                raise ConfigError(f"{config_path}: unknown option {k!r} for '{command}' (known: {known})")
            kind = None if hasattr(specs[k].conv, "from_config") else getattr(specs[k].conv, "kind", None)
            if kind in ("int", "float") and (isinstance(v, bool) or not isinstance(v, (int, float))):
                want = "an integer" if kind == "int" else "a number"
                got = f"the string {v!r}" if isinstance(v, str) else f"{type(v).__name__} {v!r}"
                raise ConfigError(f"{config_path}: option {k}: expected {want}, got {got}")
            try:
                opts[k] = getattr(specs[k].conv, "from_config", specs[k].conv)(v)
            except argparse.ArgumentTypeError as e:
                raise ConfigError(f"{config_path}: option {k}: {e}") from None
            from_file.append(k)
    opts.update(explicit)
    check_conflicts(command, {*explicit, *from_file}, from_file, config_path)
    if "recipe" in specs:  # the options given keep their value in every stage of a recipe
        opts["given"] = sorted({*explicit, *from_file})
    return opts, from_file

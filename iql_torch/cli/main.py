"""The ``iql-torch`` command line.

Commands:

* ``iql-torch reproduce`` -- the paper's Table I and Figs. 2-5: 30 paired seeds each of
  CQL, SARSA and IQL (and, with ``--ablations``, four ablations) in ONE batched run on the
  reconstructed 25x25 map; writes tables, ``results.json``, ``config.toml`` and figures.
* ``iql-torch train`` -- one algorithm on one start/goal, optionally with checkpoints
  (``--checkpoint FILE --checkpoint-every STEPS``) and ``--resume``.
* ``iql-torch bench-maps`` -- the first N rows of a Moving AI scenario file as one batch;
  learned path vs the exact optimum per row.
* ``iql-torch demo`` -- a few seconds of IQL on a shipped map, the learned path as ASCII.

Every option can also come from ``--config FILE`` (TOML; YAML if PyYAML is installed):
built-in defaults < config file < explicit flags; ``reproduce`` and ``train`` save the
effective options as ``config.toml`` and the given file verbatim as ``config_used.<suffix>``.
Bad arguments or files (a ValueError, e.g. :class:`~iql_torch.experiments.ConfigError`,
:class:`~iql_torch.world.maps.MapFormatError`, :class:`~iql_torch.world.maps.EndpointError`, or an
OSError) print one line, ``iql-torch: error: ...``, and exit with status 2; anything else
is a bug and raises with its traceback.

Example:
    >>> main(["reproduce", "--seeds", "0"])
    2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

__all__ = ["main", "build_parser", "resolve_options"]

PROG = "iql-torch"
COMMANDS = ("reproduce", "train", "bench-maps", "demo")


class UsageError(Exception):
    """A bad command line (reported as one line, exit status 2).

    Example:
        >>> build_parser().parse_args(["reproduce", "--seeds", "x"])
        Traceback (most recent call last):
        ...
        iql_torch.cli.main.UsageError: argument --seeds: expected an integer, got 'x' (see 'iql-torch reproduce --help')
    """


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(f"{message} (see '{self.prog} --help')")


# ----------------------------------------------------------------------------- value converters
# Each accepts a command-line string or a value from a config file.
def _int(lo: int | None = None):
    def conv(v):
        if isinstance(v, bool) or isinstance(v, float):
            raise argparse.ArgumentTypeError(f"expected an integer, got {v!r}")
        try:
            x = int(v)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected an integer, got {v!r}") from None
        if lo is not None and x < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {x}")
        return x

    conv.__name__ = "int"
    return conv


def _float(lo: float | None = None, hi: float | None = None, lo_open: bool = False):
    def conv(v):
        if isinstance(v, bool):
            raise argparse.ArgumentTypeError(f"expected a number, got {v!r}")
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected a number, got {v!r}") from None
        if x != x or (lo is not None and (x < lo or (lo_open and x == lo))) or (hi is not None and x > hi):
            rng = f"{'(' if lo_open else '['}{lo}, {hi}]"
            raise argparse.ArgumentTypeError(f"must lie in {rng}, got {v!r}")
        return x

    conv.__name__ = "float"
    return conv


def _choice(*choices: str):
    def conv(v):
        if not isinstance(v, str) or v not in choices:
            raise argparse.ArgumentTypeError(f"choose from {', '.join(choices)}; got {v!r}")
        return v

    conv.__name__ = "choice"
    return conv


def _xy(v):
    """``"X,Y"`` or ``[x, y]`` -> (x, y)."""
    parts = v.replace(" ", "").split(",") if isinstance(v, str) else v
    try:
        if not isinstance(parts, (list, tuple)) or len(parts) != 2 or any(isinstance(p, (bool, float)) for p in parts):
            raise ValueError
        return int(parts[0]), int(parts[1])
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected a cell X,Y (two integers), got {v!r}") from None


def _names(v):
    """``"a,b"`` or ``["a", "b"]`` -> ("a", "b")."""
    items = [s.strip() for s in v.split(",")] if isinstance(v, str) else v
    if not isinstance(items, (list, tuple)) or not items or not all(isinstance(s, str) and s for s in items):
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {v!r}")
    return tuple(items)


def _str(v):
    if not isinstance(v, (str, os.PathLike)):
        raise argparse.ArgumentTypeError(f"expected a string, got {v!r}")
    return os.fspath(v)


def _device(v):
    """A torch device string that exists here (``cpu``, ``cuda``, ``cuda:1``, ``mps``)."""
    import torch

    if not isinstance(v, str):
        raise argparse.ArgumentTypeError(f"expected a device name, got {v!r}")
    try:
        d = torch.device(v)
    except (RuntimeError, ValueError):
        raise argparse.ArgumentTypeError(f"unknown device {v!r} (e.g. cpu, cuda, cuda:1)") from None
    if d.type == "cuda":
        if not torch.cuda.is_available():
            raise argparse.ArgumentTypeError(f"{v!r}: CUDA is not available in this torch build or machine")
        if d.index is not None and d.index >= torch.cuda.device_count():
            raise argparse.ArgumentTypeError(f"{v!r}: only {torch.cuda.device_count()} CUDA device(s) here")
    elif d.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise argparse.ArgumentTypeError(f"{v!r}: MPS is not available here")
    elif d.type not in ("cpu", "cuda", "mps"):
        raise argparse.ArgumentTypeError(f"unsupported device {v!r} (use cpu, cuda or mps)")
    return v


def _bool(v):
    if isinstance(v, bool):
        return v
    raise argparse.ArgumentTypeError(f"expected true or false, got {v!r}")


# ----------------------------------------------------------------------------- options
@dataclass
class Opt:
    """One option: its flag, converter, default and help (``flag_only``: a store_true switch).

    Example:
        >>> o = Opt("--q-init", float, 0.0, "initial Q value")
        >>> o.dest, o.conv("-1")
        ('q_init', -1.0)
    """

    flag: str
    conv: Callable[[Any], Any]
    default: Any
    help: str
    flag_only: bool = False  # a store_true switch
    hidden: bool = False
    metavar: str | None = None
    config: bool = True  # may come from a config file

    @property
    def dest(self) -> str:
        """The option's key in the options dict and in config files (``--q-init`` -> ``q_init``).

        Example:
            >>> Opt("--max-steps", int, None, "step cap").dest
            'max_steps'
        """
        return self.flag.lstrip("-").replace("-", "_")


def _hyper(episodes_default: int = 3000) -> list[Opt]:
    return [
        Opt("--episodes", _int(1), episodes_default, "episode budget per run", metavar="E"),
        Opt("--repeat", _int(1), 10, "stop rule: this many identical successful paths in a row", metavar="N"),
        Opt("--alpha", _float(0.0, 1.0, lo_open=True), 0.1, "learning rate (the cql-2x-alpha ablation uses twice it)"),
        Opt("--gamma", _float(0.0, 1.0), 0.99, "discount (gamma = 1 breaks the stop rule on open grids: see docs)"),
        Opt("--q-init", _float(), 0.0, "initial Q value (0 is optimistic under negative rewards)", metavar="Q0"),
        Opt("--reward", _choice("octile", "paper"), "octile", "reward preset: octile (-1 / -sqrt2 per move, -5 bump) "
            "or paper (+1 goal, -0.01 move, -1 bump)"),
        Opt("--max-steps", _int(1), None, "step cap per episode (default 4*H*W)", metavar="N"),
        Opt("--device", _device, "cpu", "torch device of the batch (the native backend is CPU only)"),
        Opt("--backend", _choice("auto", "torch", "native"), "auto",
            "auto: the compiled native trainer when it builds (CPU), else torch; numbers are identical"),
        Opt("--capture", _choice("none", "cuda-graph", "compile"), "none",
            "torch backend: run sync-free blocks of 8 steps as a CUDA graph (CUDA only) or torch.compile'd "
            "(minutes to compile); selects the torch backend; numbers are identical"),
        Opt("--threads", _int(1), None, "torch / native threads (default: torch's)", metavar="N"),
        Opt("--quiet", _bool, False, "no progress bar", flag_only=True),
    ]


def _where() -> list[Opt]:
    return [
        Opt("--map", _str, None, "a shipped map name (see envs/) or a path to a .map / ASCII map file", metavar="MAP"),
        Opt("--start", _xy, None, "start cell X,Y (default: the first row of the map's .scen)", metavar="X,Y"),
        Opt("--goal", _xy, None, "goal cell X,Y", metavar="X,Y"),
    ]


def _options() -> dict[str, list[Opt]]:
    rep = [Opt("--map", _str, "paper-25-25", "a shipped map name (see envs/) or a path to a .map / ASCII map file",
               metavar="MAP")] + _where()[1:] + [
        Opt("--seeds", _int(1), 30, "runs per algorithm; run i of every algorithm uses seed SEED+i", metavar="N"),
        Opt("--seed", _int(), 0, "base seed"),
        Opt("--algos", _names, ("cql", "sarsa", "iql"), "comma-separated algorithms", metavar="A,B"),
        Opt("--ablations", _bool, False, "also run IQL without backtracking / without the heuristic / with CQL's "
            "epsilon, and CQL with twice the learning rate, in the same batch", flag_only=True),
        Opt("--out", _str, "results/reproduce", "output folder", metavar="DIR"),
        Opt("--chunks", _int(1), 1, "native backend: train the batch as K sub-batches one after another, for "
            "progress (1: one native call); a multiple of the number of algorithms also times each algorithm; "
            "the numbers do not depend on it", metavar="K"),
        Opt("--no-figures", _bool, False, "skip the PNG figures", flag_only=True),
    ] + _hyper()
    train = _where() + [
        Opt("--algo", _str, "iql", "algorithm: cql, sarsa, iql or an ablation name"),
        Opt("--scen", _str, None, "take start and goal from this .scen file (with --row)", metavar="FILE"),
        Opt("--row", _int(0), 0, "0-based row of --scen", metavar="N"),
        Opt("--seeds", _int(1), 5, "runs (seeds SEED..SEED+N-1), trained as one batch", metavar="N"),
        Opt("--seed", _int(), 0, "base seed"),
        Opt("--out", _str, "results/train", "output folder", metavar="DIR"),
        Opt("--checkpoint", _str, None, "write a checkpoint here (forces the torch backend)", metavar="FILE"),
        Opt("--checkpoint-every", _int(1), 20000, "lockstep steps between checkpoints", metavar="STEPS"),
        Opt("--resume", _bool, False, "continue from --checkpoint (its config must match)", flag_only=True),
        Opt("--stop-after", _int(1), None, "stop after this many steps (simulates an interruption)", hidden=True),
    ] + _hyper()
    bench = [
        Opt("--map", _str, None, "a shipped map name or a .map path (default: the map named in --scen)", metavar="MAP"),
        Opt("--scen", _str, None, "scenario file (default: the shipped map's)", metavar="FILE"),
        Opt("--rows", _int(1), 10, "use the first N scenario rows (one batch element each)", metavar="N"),
        Opt("--algo", _str, "iql", "algorithm"),
        Opt("--seed", _int(), 0, "base seed (row i uses SEED+i)"),
        Opt("--json", _str, None, "also write the results as JSON here", metavar="FILE"),
    ] + _hyper()
    demo = [
        Opt("--map", _str, "paper-25-25", "a shipped map name or a map path", metavar="MAP"),
        Opt("--start", _xy, None, "start cell X,Y", metavar="X,Y"),
        Opt("--goal", _xy, None, "goal cell X,Y", metavar="X,Y"),
        Opt("--seed", _int(), 0, "seed"),
    ] + _hyper()
    return {"reproduce": rep, "train": train, "bench-maps": bench, "demo": demo}


#: every command's options, in --help order
OPTIONS = _options()

_HELP = {
    "reproduce": "the paper's Table I and Figs. 2-5 in one batched run",
    "train": "train one configuration (checkpoints, resume)",
    "bench-maps": "learned path vs optimum on the rows of a .scen file",
    "demo": "a few seconds of IQL on a shipped map, printed as ASCII",
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (every option's default is left out, so explicit flags can be told apart).

    Example:
        >>> vars(build_parser().parse_args(["reproduce", "--seeds", "3"]))
        {'command': 'reproduce', 'seeds': 3}
    """
    top = _Parser(prog=PROG, description="Batched tabular Q-learning path planning: CQL, SARSA and the paper's IQL.")
    sub = top.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        p = sub.add_parser(name, help=_HELP[name], description=_HELP[name])
        p.add_argument("--config", type=_str, default=argparse.SUPPRESS, metavar="FILE",
                       help="TOML (or YAML) config file: defaults < config < flags")
        for o in OPTIONS[name]:
            d = ",".join(o.default) if isinstance(o.default, tuple) else o.default
            shown = o.help if d is None or d is False else f"{o.help} (default: {d})"
            h = argparse.SUPPRESS if o.hidden else shown
            if o.flag_only:
                p.add_argument(o.flag, action="store_true", default=argparse.SUPPRESS, help=h)
            else:
                p.add_argument(o.flag, type=o.conv, default=argparse.SUPPRESS, help=h, metavar=o.metavar)
    return top


def resolve_options(command: str, explicit: dict, config_path: str | None = None) -> tuple[dict, list[str]]:
    """Merge defaults < config file < explicit flags for one command.

    Returns the options dict and which keys came from the config file. Flat keys that
    only another command knows are ignored (one file may serve several commands); keys
    no command knows, any unknown key in a ``[command]`` table, and bad values are
    :class:`~iql_torch.experiments.ConfigError`.

    Example:
        >>> opts, _ = resolve_options("reproduce", {"seeds": 3})
        >>> opts["seeds"], opts["episodes"], opts["algos"]
        (3, 3000, ('cql', 'sarsa', 'iql'))
    """
    from iql_torch.experiments import ConfigError, load_config_file, normalise_keys, section_for

    specs = {o.dest: o for o in OPTIONS[command]}
    opts = {k: o.default for k, o in specs.items()}
    from_file = []
    if config_path is not None:
        raw = load_config_file(config_path)
        data = section_for(raw, command, set(COMMANDS))
        elsewhere = {o.dest for c in COMMANDS if c != command for o in OPTIONS[c]}
        own_table = raw.get(command)
        own = normalise_keys(own_table) if isinstance(own_table, dict) else {}
        for k, v in data.items():
            if k not in specs and k in elsewhere and k not in own:
                continue  # a flat key meant for another command
            if k not in specs or not specs[k].config:
                known = ", ".join(sorted(s for s in specs if specs[s].config and not specs[s].hidden))
                raise ConfigError(f"{config_path}: unknown option {k!r} for '{command}' (known: {known})")
            try:
                opts[k] = specs[k].conv(v)
            except argparse.ArgumentTypeError as e:
                raise ConfigError(f"{config_path}: option {k}: {e}") from None
            from_file.append(k)
    opts.update(explicit)
    return opts, from_file


# ----------------------------------------------------------------------------- helpers
def _err(msg: str) -> int:
    sys.stderr.write(f"{PROG}: error: {msg}\n")
    return 2


def _note(msg: str, quiet: bool = False) -> None:
    if not quiet:
        sys.stderr.write(f"{PROG}: {msg}\n")


def _threads(opts: dict) -> None:
    if opts.get("threads"):
        import torch

        torch.set_num_threads(int(opts["threads"]))


def _settings(opts: dict, **over):
    from iql_torch.experiments import ReproduceSettings

    keys = ("map", "start", "goal", "seeds", "seed", "algos", "ablations", "episodes", "repeat", "alpha", "gamma",
            "q_init", "reward", "max_steps", "device", "backend", "chunks", "capture")
    kw = {k: opts[k] for k in keys if k in opts}
    kw.update(over)
    return ReproduceSettings(**kw)


def _saved_config(opts: dict) -> dict:
    """The effective options as TOML-able values (tuples -> lists), without run-only switches."""
    out = {}
    for k, v in opts.items():
        if k in ("quiet", "stop_after", "resume"):
            continue
        out[k.replace("_", "-")] = list(v) if isinstance(v, tuple) else v
    return out


def _print_path(rep, index: int) -> None:
    from iql_torch.world import render_ascii

    g = rep.batch.result.greedy
    path = g.path(index, rep.grid_map.width)
    print(render_ascii(rep.grid_map, start=rep.start, goal=rep.goal, paths=[path]))


# ----------------------------------------------------------------------------- commands
def _cmd_reproduce(opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    from iql_torch.experiments import ProgressBar, format_table, run_reproduction, write_outputs
    from iql_torch.experiments.reproduce import _plural

    _threads(opts)
    settings = _settings(opts)
    bar = ProgressBar("reproduce", quiet=opts["quiet"])
    rep = run_reproduction(settings, progress=bar)
    bar.close()
    cfg = _saved_config({**opts, "map": settings.as_dict()["map"]})
    files = write_outputs(rep, opts["out"], config=cfg, figures=not opts["no_figures"], config_file=config_file)
    t = rep.timing
    k = t["sub_batches"]
    how = "in one batched run" if k == 1 else f"in {k} sub-batches, one after another,"
    print(f"{rep.grid_map.name}: start {tuple(rep.start)}, goal {tuple(rep.goal)}, optimum {rep.optimum['octile']:.3f} "
          f"({_plural(rep.optimum['moves'], 'move')}); {_plural(settings.seeds, 'seed')} x "
          f"{_plural(len(settings.algo_names()), 'algorithm')} {how} on {rep.batch.backend} ({settings.device})")
    print(format_table(rep, rep.summary, markdown=False))
    if rep.ablation_summary:
        print()
        print(format_table(rep, rep.ablation_summary, markdown=False))
    print(f"batch training wall time {t['batch_wall_s']:.2f} s ({t['per_run_amortized_s'] * 1000:.1f} ms per run, "
          f"amortized); total {t['total_s']:.1f} s")
    print(f"wrote {_plural(len(files), 'file')} to {opts['out']}/: {', '.join(p.name for p in files)}")
    return 0


def _train_endpoints(opts: dict):
    """Map, start and goal for train: --start/--goal, or --scen row --row, or the map's own .scen."""
    from iql_torch.world import load_scenarios
    from iql_torch.experiments import map_spec_for_scen, resolve_map, resolve_scen
    from iql_torch.experiments.reproduce import _plural

    map_spec = opts["map"]
    scen = None
    if opts["scen"] is not None:
        scen_path = resolve_scen(opts["scen"])
        if map_spec is None:
            map_spec = map_spec_for_scen(scen_path)
    if map_spec is None:
        map_spec = "paper-25-25"
    grid_map, own_scen, source = resolve_map(map_spec)
    if opts["scen"] is not None:
        if opts["start"] is not None or opts["goal"] is not None:
            raise ValueError("give --scen/--row or --start/--goal, not both")
        scen = load_scenarios(scen_path, grid_map)
        if opts["row"] >= len(scen):
            raise ValueError(f"--row {opts['row']} is past the end of {opts['scen']} ({_plural(len(scen), 'row')})")
        sc = scen[opts["row"]]
        return grid_map, source, sc.start, sc.goal
    if opts["start"] is None and opts["goal"] is None and own_scen:
        if opts["row"] >= len(own_scen):
            raise ValueError(f"--row {opts['row']} is past the end of the map's scenarios "
                             f"({_plural(len(own_scen), 'row')})")
        return grid_map, source, own_scen[opts["row"]].start, own_scen[opts["row"]].goal
    return grid_map, source, opts["start"], opts["goal"]


def _cmd_train(opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    from iql_torch.experiments import ProgressBar, finish, format_table, prepare, results_dict
    from iql_torch.train import load_checkpoint, train_batch, train_checkpointed
    from iql_torch.experiments.reproduce import _clean, _copy_config_file, _plural, _write_atomic
    from iql_torch.experiments import write_toml

    if opts["resume"] and opts["checkpoint"] is None:
        raise ValueError("--resume needs --checkpoint FILE")
    _threads(opts)
    grid_map, source, start, goal = _train_endpoints(opts)
    backend = opts["backend"]
    if opts["checkpoint"] is not None and backend != "torch":
        _note(f"checkpointing needs the torch backend; using it (not {backend})", opts["quiet"])
        backend = "torch"
    settings = _settings(opts, map=grid_map, start=start, goal=goal, algos=(opts["algo"],), ablations=False,
                         backend=backend)
    prep = prepare(settings)
    prep.map_source = source
    bar = ProgressBar("train", quiet=opts["quiet"])
    if opts["checkpoint"] is not None:
        ck = Path(opts["checkpoint"])
        if ck.exists() and not opts["resume"]:
            raise ValueError(f"checkpoint {ck} exists: pass --resume to continue it, or remove it")
        run_config = {**prep.run_config(), "map": grid_map.name, "command": "train"}
        if opts["resume"]:
            load_checkpoint(ck)  # a clear error for a missing or foreign file before any work
        result, trainer = train_checkpointed(
            prep.problem, prep.configs, prep.train_settings, prep.seeds, checkpoint=ck,
            every=opts["checkpoint_every"], run_config=run_config, resume=opts["resume"],
            stop_after=opts["stop_after"], progress=bar, capture=opts["capture"],
        )
        bar.close()
        if result is None:
            print(f"stopped after {trainer.steps_done} steps; checkpoint {ck} written "
                  f"(continue with the same options and --resume)")
            return 0
        from iql_torch.train import BatchRun

        batch = BatchRun(result, "torch", result.wall_time, [(list(range(prep.problem.batch)), result.wall_time)])
    else:
        batch = train_batch(prep.problem, prep.configs, prep.train_settings, prep.seeds, backend=backend,
                            progress=bar, capture=opts["capture"])  # one batched run
        bar.close()
    rep = finish(prep, batch)
    out = Path(opts["out"])
    out.mkdir(parents=True, exist_ok=True)
    data = results_dict(rep)
    data["format"] = "iql_torch.train/1"
    _write_atomic(out / "results.json", json.dumps(_clean(data), indent=1) + "\n")
    header = "effective configuration of 'iql-torch train' (defaults < config file < flags)"
    if config_file is not None:
        header += f"\nthe config file given, {config_file[0]}, is copied verbatim as " \
                  f"{_copy_config_file(out, *config_file).name}"
    write_toml(out / "config.toml", _saved_config({**opts, "map": source.removeprefix("shipped:")}), header=header)
    print(f"{grid_map.name}: {opts['algo']}, start {tuple(start)}, goal {tuple(goal)}, optimum "
          f"{rep.optimum['octile']:.3f} ({_plural(rep.optimum['moves'], 'move')}); "
          f"{_plural(settings.seeds, 'seed')} in one batch on {batch.backend}")
    print(format_table(rep, rep.summary, markdown=False))
    print(f"greedy path of seed {settings.seed}:")
    _print_path(rep, 0)
    print(f"wrote {out / 'results.json'}")
    return 0


def _cmd_bench_maps(opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    from iql_torch.experiments import format_bench, run_bench

    from iql_torch.experiments import ProgressBar

    _threads(opts)
    bar = ProgressBar("bench-maps", quiet=opts["quiet"])
    res = run_bench(
        map_spec=opts["map"], scen=opts["scen"], rows=opts["rows"], algo=opts["algo"], episodes=opts["episodes"],
        seed=opts["seed"], repeat=opts["repeat"], alpha=opts["alpha"], gamma=opts["gamma"], q_init=opts["q_init"],
        reward=opts["reward"], max_steps=opts["max_steps"], device=opts["device"], backend=opts["backend"],
        progress=bar, capture=opts["capture"],
    )
    bar.close()
    print(format_bench(res))
    if opts["json"]:
        p = Path(opts["json"])
        if p.parent and not p.parent.exists():
            p.parent.mkdir(parents=True, exist_ok=True)
        from iql_torch.experiments.reproduce import _clean

        p.write_text(json.dumps(_clean(res), indent=1) + "\n", encoding="utf-8")
        print(f"wrote {p}")
    return 0


def _cmd_demo(opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    from iql_torch.experiments import ProgressBar, finish, prepare
    from iql_torch.train import train_batch
    from iql_torch.experiments.reproduce import _plural

    _threads(opts)
    settings = _settings(opts, seeds=1, algos=("iql",), ablations=False)
    prep = prepare(settings)
    bar = ProgressBar("demo", quiet=opts["quiet"])
    batch = train_batch(prep.problem, prep.configs, prep.train_settings, prep.seeds, backend=opts["backend"],
                        progress=bar, capture=opts["capture"])
    bar.close()
    rep = finish(prep, batch)
    r = rep.runs[0]
    conv = (f"converged at episode {r['converged_episode']}" if r["converged"]
            else f"not converged in {_plural(r['episodes'], 'episode')}")
    got = (f"{_plural(r['greedy_moves'], 'move')}, length {r['greedy_octile']:.3f}" if r["greedy_reached"]
           else "the greedy path does not reach the goal")
    print(f"IQL on {rep.grid_map.name} ({rep.grid_map.width}x{rep.grid_map.height}), seed {settings.seed}: {conv} "
          f"in {batch.wall_time:.2f} s on {batch.backend}; learned path: {got} "
          f"(optimum {rep.optimum['octile']:.3f}, {_plural(rep.optimum['moves'], 'move')})")
    _print_path(rep, 0)
    return 0


_COMMANDS = {"reproduce": _cmd_reproduce, "train": _cmd_train, "bench-maps": _cmd_bench_maps, "demo": _cmd_demo}


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 2 bad arguments or files).

    User errors (bad flags, config files, maps, endpoints; unreadable files) print one
    line and return 2; any other exception is a bug and propagates with its traceback.

    Example:
        >>> main(["train", "--alpha", "2"])
        2
    """
    parser = build_parser()
    try:
        ns = parser.parse_args(argv)
    except UsageError as e:
        return _err(str(e))
    except SystemExit as e:  # --help
        return int(e.code or 0)
    if ns.command is None:
        parser.print_help(sys.stderr)
        return 2
    explicit = {k: v for k, v in vars(ns).items() if k not in ("command", "config")}
    config_path = getattr(ns, "config", None)
    try:
        opts, _ = resolve_options(ns.command, explicit, config_path)
        # the file as used, saved verbatim beside the results
        config_file = None if config_path is None else (config_path, Path(config_path).read_bytes())
        return _COMMANDS[ns.command](opts, config_file)
    except FileNotFoundError as e:
        return _err(str(e) if not e.filename else f"{e.filename}: {e.strerror or e}")
    except OSError as e:
        return _err(f"{e.filename + ': ' if e.filename else ''}{e.strerror or e}")
    except ValueError as e:  # ConfigError, MapFormatError, EndpointError and the library's other checks
        return _err(str(e).splitlines()[0] if str(e) else type(e).__name__)
    except KeyboardInterrupt:
        sys.stderr.write(f"\n{PROG}: interrupted\n")
        return 130


if __name__ == "__main__":
    sys.exit(main())

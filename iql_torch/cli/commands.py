"""The commands behind ``iql-torch``: each takes the resolved options and prints its report.

:func:`run_command` runs one by name. The library calls are looked up when a command runs
(imports inside the functions), so that tests can patch them on :mod:`iql_torch.experiments`.

Example:
    >>> from iql_torch.cli import resolve_options
    >>> opts, _ = resolve_options("demo", {"map": "empty-8-8", "episodes": 30, "quiet": True})
    >>> run_command("demo", opts)  # doctest: +ELLIPSIS
    IQL on empty-8-8 ...
    0
"""

from __future__ import annotations

import errno
import json
import os
import sys
from pathlib import Path

from iql_torch.core.schema import from_keys
from iql_torch.experiments import ReproduceSettings, dataclass_defaults
from iql_torch.learn import AlgoConfig, resolve_algos
from iql_torch.train import TrainSettings

from .options import COMMANDS, OPTIONS, PROG
from .render import cmd_render
from .endpoints import check_inputs, demo_map, train_endpoints, world_paths
from .neural import cmd_train_neural, evaluation_notes, vin_passes
from .report import algo_lines, command_line, quiet_bench, write_train_curves

__all__ = ["run_command"]

_REP = dataclass_defaults(ReproduceSettings)


def _note(msg: str, quiet: bool = False) -> None:
    if not quiet:
        sys.stderr.write(f"{PROG}: {msg}\n")


def _write_json(path, data: dict) -> None:
    """Write ``data`` as JSON to ``path`` (``--json``), atomically, making its folder; say so."""
    from iql_torch.experiments import json_clean, write_atomic

    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise type(e)(e.errno, f"--json {p}: cannot make its folder: {e.strerror or e}") from None
    write_atomic(p, json.dumps(json_clean(data), indent=1) + "\n")
    print(f"wrote {p}")


def _threads(opts: dict) -> None:
    """Set torch's (and the native trainer's) threads: --threads, or the backend's DEFAULT_THREADS; at most
    the usable CPUs."""
    import torch

    from iql_torch.train import bounded_threads, native_available

    backend = opts.get("backend", "auto")
    if opts.get("capture", "none") != "none" or str(opts.get("device", "cpu")) != "cpu":
        backend = "torch"
    elif backend == "auto" and opts.get("threads") is None:
        backend = "native" if native_available() else "torch"
    n, note = bounded_threads(opts.get("threads"), "native" if backend == "native" else "torch")
    if note:
        _note(note)
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)


def _settings(opts: dict, **over):
    kw = {k: opts[k] for k in _REP if k in opts}  # the options that are ReproduceSettings fields
    kw.update(over)
    return ReproduceSettings(**kw)


def _bench_settings(opts: dict) -> dict:
    """run_bench's settings from ``opts``: the learner's and the budgets' as their config objects,
    and the run options."""
    return {"learner": from_keys(AlgoConfig, opts), "train": from_keys(TrainSettings, opts),
            **{k: opts[k] for k in ("reward", "max_steps", "device", "backend", "capture")}}


def _saved_config(opts: dict) -> dict:
    """The effective options as TOML-able values (tuples -> lists), without run-only switches."""
    out = {}
    for k, v in opts.items():
        if k in ("quiet", "stop_after", "resume"):
            continue
        out[k.replace("_", "-")] = list(v) if isinstance(v, tuple) else v
    return out


#: maps wider than this are printed only on request (--print-map)
PRINT_MAP_COLUMNS = 80


def _print_path(rep, index: int, print_map: bool = False) -> None:
    from iql_torch.world import render_ascii

    m = rep.grid_map
    if m.width > PRINT_MAP_COLUMNS and not print_map:
        print(f"(the {m.width}x{m.height} map is wider than {PRINT_MAP_COLUMNS} columns: not printed; "
              f"--print-map prints it)")
        return
    g = rep.result.greedy
    path = g.path(index, m.width)
    print(render_ascii(m, start=rep.start, goal=rep.goal, paths=[path]))


# ----------------------------------------------------------------------------- commands
def _cmd_reproduce(opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    settings = _settings(opts)  # bad settings, outputs and maps are one error line before torch loads
    from iql_torch.experiments import check_out_dir

    check_out_dir(opts["out"], "--out")  # before any training
    check_inputs(opts)
    from iql_torch.experiments import ProgressBar, format_table, plural, run_reproduction, write_outputs

    _threads(opts)
    bar = ProgressBar("reproduce", quiet=opts["quiet"])
    rep = run_reproduction(settings, progress=bar)
    bar.close()
    cfg = _saved_config({**opts, "map": settings.as_dict()["map"]})
    files = write_outputs(rep, opts["out"], config=cfg, figures=not opts["no_figures"], config_file=config_file)
    t = rep.timing
    k = t["sub_batches"]
    how = "in one batched run" if k == 1 else f"in {k} sub-batches, one after another,"
    print(f"{rep.grid_map.name}: start {tuple(rep.start)}, goal {tuple(rep.goal)}, optimum {rep.optimum['octile']:.3f} "
          f"({plural(rep.optimum['moves'], 'move')}); {plural(settings.seeds, 'seed')} x "
          f"{plural(len(settings.algo_names()), 'algorithm')} {how} on {rep.result.backend} ({settings.device})")
    tables = [t for t in (rep.summary, rep.ablation_summary) if t]  # --quiet: one line per algorithm instead
    print("\n".join(algo_lines(t) for t in tables) if opts["quiet"]
          else "\n\n".join(format_table(rep, t, markdown=False) for t in tables))
    print(f"batch training wall time {t['batch_wall_s']:.2f} s ({t['per_run_amortized_s'] * 1000:.1f} ms per run, "
          f"amortized); total {t['total_s']:.1f} s")
    print(f"wrote {plural(len(files), 'file')} to {opts['out']}/: {', '.join(p.name for p in files)}")
    return 0


DEFAULT_CHECKPOINT_EVERY = 20000
"""``train --checkpoint-every``'s default: steps between two checkpoints."""


def _capture(opts: dict) -> str | None:
    """``--capture``'s choice as the library spells it (``none`` is None)."""
    return None if opts["capture"] == "none" else opts["capture"]


def _checkpoint_path(opts: dict) -> "Path | None":
    """--checkpoint, or OUT/checkpoint.pt with --checkpoint-every or --resume alone; None: no checkpoints."""
    if opts["checkpoint"] is not None:
        return Path(opts["checkpoint"])
    if opts["resume"] or opts["checkpoint_every"] is not None:
        return Path(opts["out"]) / "checkpoint.pt"
    return None


def _resume_command(opts: dict, ck: Path) -> str:
    """The command line that continues this train run: its non-default options, --checkpoint and --resume."""
    return command_line("train", OPTIONS["train"], opts, ("checkpoint", "resume"),
                        ["--checkpoint", str(ck), "--resume"])


def _cmd_train(opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    _settings(opts, algos=(opts["algo"],), ablations=False)  # a bad algorithm is one error line before torch loads
    from iql_torch.experiments import check_out_dir

    check_out_dir(opts["out"], "--out")  # before any training, not after it
    check_inputs(opts)
    from iql_torch.experiments import (
        ProgressBar, copy_config_file, finish, format_table, json_clean, plural, prepare, results_dict,
        tensorboard_writer_class, write_atomic, write_toml,
    )
    from iql_torch.train import Checkpoint, TrainingInterrupted, load_checkpoint, train_tabular

    _threads(opts)
    if opts["tensorboard"]:
        tensorboard_writer_class()  # missing: one error line now, not after the training
    ck_path = _checkpoint_path(opts)
    grid_map, source, start, goal, loaded = train_endpoints(opts)
    backend = opts["backend"]
    settings = _settings(opts, map=grid_map, start=start, goal=goal, algos=(opts["algo"],), ablations=False,
                         backend=backend)
    prep = prepare(settings)
    prep.map_source = source
    bar = ProgressBar("train", quiet=opts["quiet"])
    checkpoint = None
    if ck_path is not None:
        ck = ck_path
        if ck.is_dir():
            raise ValueError(f"--checkpoint {ck} is a directory; give a file name (e.g. {ck / 'checkpoint.pt'})")
        if ck.exists() and not opts["resume"]:
            raise ValueError(f"checkpoint {ck} exists: pass --resume to continue it, or remove it")
        from iql_torch.experiments import check_out_file

        check_out_file(ck, "--checkpoint")  # a file under a file, or in a folder not writable: now, not after training
        run_config = {**prep.run_config(), "map": grid_map.name, "command": "train"}
        if opts["resume"]:
            if not ck.exists():
                raise ValueError(f"no checkpoint at {ck} to resume (--resume continues --checkpoint FILE, "
                                 "default OUT/checkpoint.pt)")
            load_checkpoint(ck)  # a clear error for a damaged or foreign file before any work
        checkpoint = Checkpoint(ck, every=opts["checkpoint_every"] or DEFAULT_CHECKPOINT_EVERY, resume=opts["resume"],
                                config=run_config, stop_after=opts["stop_after"])
    try:
        result = train_tabular(prep.problem, prep.configs, prep.train_settings, seed=prep.seeds, backend=backend,
                               progress=bar, capture=_capture(opts), checkpoint=checkpoint)  # one batched run
    except TrainingInterrupted as e:
        bar.close()
        sys.stderr.write(f"\n{PROG}: interrupted after {e.steps_done} steps; checkpoint {e.checkpoint} written; "
                         f"continue with:\n  {_resume_command(opts, ck_path)}\n")
        return 130
    bar.close()
    if result.stopped:
        # the torch loop's lockstep steps, or the native loop's busiest env's steps
        steps = load_checkpoint(ck_path)["state"].get("steps_done", int(result.metrics["total_steps"].max()))
        print(f"stopped after {steps} steps; checkpoint {ck_path} written; continue with:\n"
              f"  {_resume_command(opts, ck_path)}")
        return 0
    rep = finish(prep, result)
    out = Path(opts["out"])
    out.mkdir(parents=True, exist_ok=True)
    data = results_dict(rep)
    data["format"] = "iql_torch.train/1"
    write_atomic(out / "results.json", json.dumps(json_clean(data), indent=1) + "\n")
    header = "effective configuration of 'iql-torch train' (defaults < config file < flags)"
    if config_file is not None:
        header += f"\nthe config file given, {config_file[0]}, is copied verbatim as " \
                  f"{copy_config_file(out, *config_file).name}"
    write_toml(out / "config.toml", _saved_config({**opts, "map": source.removeprefix("shipped:")}), header=header)
    print(f"{grid_map.name}: {opts['algo']}, start {tuple(start)}, goal {tuple(goal)}, optimum "
          f"{rep.optimum['octile']:.3f} ({plural(rep.optimum['moves'], 'move')}); "
          f"{plural(settings.seeds, 'seed')} in one batch on {result.backend}")
    curves = write_train_curves(rep, out, opts["tensorboard"])
    if grid_map.resolution is not None:
        curves += world_paths(rep, opts, out, loaded)
    print(algo_lines(rep.summary) if opts["quiet"] else format_table(rep, rep.summary, markdown=False))
    if not opts["quiet"]:
        print(f"greedy path of seed {settings.seed}:")
        _print_path(rep, 0)
    print(f"wrote {', '.join(str(p) for p in [out / 'results.json', *curves])}")
    return 0


def _cmd_bench_maps(opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    from iql_torch.experiments import check_out_dir, check_out_file

    if opts["json"]:
        check_out_file(opts["json"], "--json")  # before any training
    if opts["figures"]:
        check_out_dir(opts["figures"], "--figures")
    check_inputs(opts, need_one=True)
    resolve_algos(opts["algo"], 1)  # an unknown algorithm: one error line before torch loads
    from iql_torch.experiments import ProgressBar, format_bench, run_bench

    _threads(opts)
    if opts["maps"] is not None:
        return _bench_many(opts)
    bar = ProgressBar("bench-maps", quiet=opts["quiet"])
    res = run_bench(
        map_spec=opts["map"], scen=opts["scen"], rows=opts["rows"], algo=opts["algo"], seed=opts["seed"],
        progress=bar, strict=opts["strict"], keep_paths=opts["figures"] is not None, **_bench_settings(opts),
    )
    bar.close()
    for w in res["warnings"]:
        _note(f"warning: {w}")
    print(quiet_bench(format_bench(res), len(res["rows"])) if opts["quiet"] else format_bench(res))
    if opts["json"]:
        _write_json(opts["json"], {k: v for k, v in res.items() if k != "paths"})
    if opts["figures"]:
        from iql_torch.experiments import plot_bench_paths, resolve_bench_inputs

        files = plot_bench_paths(res, resolve_bench_inputs(opts["map"], opts["scen"])[0], opts["figures"])
        print(f"wrote {len(files)} figures to {opts['figures']}/ (learned path vs optimum per row)")
    return 0


def _bench_many(opts: dict) -> int:
    """``bench-maps --maps``: one batch per map, a per-map table and totals."""
    from iql_torch.experiments import ProgressBar, format_bench_maps, run_bench_maps

    bars = []

    def progress_for(name):
        bars.append(ProgressBar(f"bench-maps {Path(name).stem}", quiet=opts["quiet"]))
        return bars[-1]

    res = run_bench_maps(
        opts["maps"], rows=opts["rows"], algo=opts["algo"], progress_for=progress_for, map_spec=opts["map"],
        scen=opts["scen"], seed=opts["seed"], strict=opts["strict"], **_bench_settings(opts),
    )
    for b in bars:
        b.close()
    for m in res["maps"]:
        for w in m["warnings"]:
            _note(f"warning: {w}")
    text = format_bench_maps(res)
    print("\n".join(text.splitlines()[::len(text.splitlines()) - 1]) if opts["quiet"] else text)  # title, totals
    if opts["json"]:
        _write_json(opts["json"], res)
    return 0


def _cmd_demo(opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    check_inputs(opts)
    from iql_torch.experiments import ProgressBar, finish, plural, prepare
    from iql_torch.train import train_tabular

    _threads(opts)
    settings = _settings(opts, seeds=1, algos=("iql",), ablations=False, **demo_map(opts))
    prep = prepare(settings)
    bar = ProgressBar("demo", quiet=opts["quiet"])
    batch = train_tabular(prep.problem, prep.configs, prep.train_settings, seed=prep.seeds, backend=opts["backend"],
                          progress=bar, capture=_capture(opts))
    bar.close()
    rep = finish(prep, batch)
    r = rep.runs[0]
    conv = (f"converged at episode {r['converged_episode']}" if r["converged"]
            else f"not converged in {plural(r['episodes'], 'episode')}")
    got = (f"{plural(r['greedy_moves'], 'move')}, length {r['greedy_octile']:.3f}" if r["greedy_reached"]
           else "the greedy path does not reach the goal")
    print(f"IQL on {rep.grid_map.name} ({rep.grid_map.width}x{rep.grid_map.height}), seed {settings.seed}: {conv} "
          f"in {batch.wall_time:.2f} s on {batch.backend}; learned path: {got} "
          f"(optimum {rep.optimum['octile']:.3f}, {plural(rep.optimum['moves'], 'move')})")
    if not opts["quiet"]:
        _print_path(rep, 0, opts["print_map"])
    return 0


# --- evaluate (additive block) ---
def _cmd_evaluate(opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    if opts["checkpoint"] is None:
        raise ValueError("evaluate needs --checkpoint FILE")
    if opts["pool"] is not None and (opts["map"] is not None or opts["scen"] is not None or opts["rows"] is not None):
        raise ValueError("give either --pool SPEC or --map/--scen [--rows], not both")
    if opts["pool"] is None and opts["map"] is None and opts["scen"] is None:
        raise ValueError("give --pool SPEC, or --map MAP and/or --scen FILE")
    if not Path(opts["checkpoint"]).exists():
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(opts["checkpoint"]))
    check_inputs(opts)
    from iql_torch.experiments import (
        check_out_file, evaluate_policy, format_evaluation, load_policy, scenario_pool,
    )
    from iql_torch.world import parse_pool

    if opts["json"]:
        check_out_file(opts["json"], "--json")
    policy = load_policy(opts["checkpoint"], device=opts["device"])
    passes = vin_passes(policy, opts)
    n_actions = policy.config["n_actions"]
    if opts["pool"] is not None:
        pool = parse_pool(opts["pool"], n_actions=n_actions, pad=opts["pad"])
        res = evaluate_policy(policy, pool, opts["episodes"], opts["seed"], max_steps=opts["max_steps"],
                              device=opts["device"], tabular_episodes=opts["tabular_episodes"])
    else:
        pool = scenario_pool(opts["map"], opts["scen"], opts["rows"], n_actions=n_actions)
        res = evaluate_policy(policy, pool, seed=0, max_steps=opts["max_steps"], device=opts["device"],
                              tabular_episodes=opts["tabular_episodes"])
    res["settings"]["checkpoint"] = str(opts["checkpoint"])
    print(format_evaluation(res))
    print("\n".join(evaluation_notes(res, passes, pool)))
    if opts["json"]:
        _write_json(opts["json"], res)
    return 0


# ----------------------------------------------------------------------------- sweep (additive block)
def _cmd_sweep(opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    """Run a sweep file's missing shards; the summary on stdout, failed shards on stderr (exit 1 if any)."""
    if opts.get("config") is None:
        raise ValueError("sweep needs its sweep file: iql-torch sweep --config SWEEP.toml (see docs/sweeps.md)")
    from iql_torch.experiments import ProgressBar, default_ray, format_sweep_summary, load_sweep, plural, run_sweep

    spec = load_sweep(opts["config"])  # a bad file fails here, naming the key
    if opts["ray"] is None:  # no --ray: a local Ray where it imports, else in-process (--workers asks for Ray)
        where, note = ("local", None) if opts["workers"] is not None else default_ray()
        opts = {**opts, "ray": where}
        if note:
            _note(note, opts["quiet"])
    if opts["ray"] == "none":  # in-process: this process's threads (Ray workers set their own)
        _threads({"backend": spec.backend, "device": spec.device})
    bar = ProgressBar("sweep", quiet=opts["quiet"])

    def failed(f):
        s = f["settings"]
        _note(f"shard {f['id']} failed: map {f['map_path']} ({s['algo']}, seed {s['seed']}, rows "
              f"{s['rows'][0]}..{s['rows'][1] - 1}, alpha {s['alpha']}, gamma {s['gamma']}, q_init {s['q_init']}, "
              f"episodes {s['episodes']}): {f['error']}")

    try:
        res = run_sweep(spec, opts["out"], ray=opts["ray"], resume=opts["resume"], workers=opts["workers"],
                        progress=bar, on_failure=failed)
    except KeyboardInterrupt:
        bar.close()
        sys.stderr.write(f"\n{PROG}: interrupted; the finished shards are kept: continue with\n  {PROG} sweep "
                         f"--config {opts['config']} --out {opts['out']} --resume\n")
        return 130
    bar.close()
    for n in res.notes:
        _note(n, opts["quiet"])
    if not opts["quiet"]:
        print(format_sweep_summary(res.summary))
    print(f"{plural(res.shards, 'shard')}: {res.ran} run now, {res.reused} finished before, {len(res.failed)} failed; "
          f"{plural(res.rows, 'row')} in {res.table} ({res.rows_per_s:.1f} rows/s); {res.wall_s:.1f} s")
    return 1 if res.failed else 0


_COMMANDS = {"reproduce": _cmd_reproduce, "train": _cmd_train, "bench-maps": _cmd_bench_maps, "demo": _cmd_demo,
             "render": cmd_render, "evaluate": _cmd_evaluate, "sweep": _cmd_sweep}


# ----------------------------------------------------------------------------- train-neural
_COMMANDS["train-neural"] = cmd_train_neural


def run_command(command: str, opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    """Run one command with its resolved options (:func:`~iql_torch.cli.resolve_options`); returns 0.

    ``config_file`` is ``(name, content)`` of the config file given, saved verbatim beside
    the results by ``reproduce`` and ``train``. User errors raise (ValueError, OSError);
    :func:`~iql_torch.cli.main` turns them into one line and exit status 2.

    Example:
        >>> from iql_torch.cli import resolve_options
        >>> opts, _ = resolve_options("demo", {"map": "empty-8-8", "episodes": 30, "backend": "torch", "quiet": True})
        >>> run_command("demo", opts)  # doctest: +ELLIPSIS
        IQL on empty-8-8 (8x8), seed 0: ... on torch; learned path: 1 move, length 1.000 (optimum 1.000, 1 move)
        0
    """
    if command not in _COMMANDS:
        raise ValueError(f"unknown command {command!r}; choose from {', '.join(COMMANDS)}")
    return _COMMANDS[command](opts, config_file)

"""What the commands print besides their tables: the ``--quiet`` rule, one-line results,
``train``'s learning-curve files and ``train-neural``'s summary.

``--quiet`` means the same for every command (:data:`QUIET_HELP`): no progress bar, no
notes and no tables or maps; what is left are the result lines (one per algorithm,
map or run, and the totals) and the files written. Warnings and errors always print.

Example:
    >>> bench = "title\\nrow  gap\\n---  ---\\n0  0%\\n1  0%\\nsuccess 2/2 ...\\nwarning: w"
    >>> print(quiet_bench(bench, rows=2))
    title
    success 2/2 ...
    warning: w
"""

from __future__ import annotations

import math
from pathlib import Path

__all__ = ["QUIET_HELP", "command_line", "algo_lines", "quiet_bench", "write_train_curves", "neural_summary", "worse_than_random"]

#: the help of every command's ``--quiet``
QUIET_HELP = ("no progress bar, notes, tables or maps: only the result lines (one per algorithm, map or run, and the "
              "totals) and the files written; warnings and errors still print")


def _pm(mean, std, digits: int = 3) -> str:
    if mean is None:
        return "–"
    return f"{mean:.{digits}f}" + ("" if std is None else f" ± {std:.{digits}f}")


def algo_lines(summary: list[dict]) -> str:
    """One result line per algorithm of a tabular summary (what ``--quiet`` prints for a table).

    Example:
        >>> print(algo_lines([{"algo": "iql", "runs": 2, "greedy_success": 2, "greedy_optimal": 1, "converged": 2,
        ...     "converged_episode_mean": 40.5, "converged_episode_std": 2.1, "final_octile_mean": 3.828,
        ...     "final_octile_std": None}]))
        iql: greedy success 2/2, optimal 1/2, converged 2/2 at episode 40.5 ± 2.1; final path 3.828 octile
    """
    out = []
    for s in summary:
        n = s["runs"]
        out.append(f"{s['algo']}: greedy success {s['greedy_success']}/{n}, optimal {s['greedy_optimal']}/{n}, "
                   f"converged {s['converged']}/{n} at episode {_pm(s['converged_episode_mean'], s['converged_episode_std'], 1)}; "
                   f"final path {_pm(s['final_octile_mean'], s['final_octile_std'])} octile")
    return "\n".join(out)


def quiet_bench(text: str, rows: int) -> str:
    """:func:`~iql_torch.experiments.format_bench`'s text without its table of ``rows`` rows
    (the title, the overall line and the warnings stay; see the module example)."""
    lines = text.splitlines()
    return "\n".join([lines[0]] + lines[3 + rows:])


def write_train_curves(rep, out, tensorboard: bool = False) -> list[Path]:
    """``train``'s per-episode learning curves: ``OUT/curves.csv`` and, with ``tensorboard``,
    ``OUT/tb`` (one run folder per seed); returns what was written (nothing without a history).

    Example:
        >>> import tempfile
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=1, episodes=5, algos=("iql",)))
        >>> [p.name for p in write_train_curves(rep, tempfile.mkdtemp())]
        ['curves.csv']
    """
    from iql_torch.experiments import write_curves_csv, write_curves_tensorboard

    result, out = rep.result, Path(out)
    if "steps_history" not in result.metrics:
        return []
    files = [write_curves_csv(result, rep.seeds, out / "curves.csv")]
    if tensorboard:
        files.append(write_curves_tensorboard(result, rep.seeds, out / "tb"))
    return files


def worse_than_random(final: float, random: float, exploration: str = "egreedy") -> str | None:
    """The summary's warning line when the net's held-out success is below the random policy's, else None.

    ``exploration``: the run's; ``--exploration staged`` is suggested only to a run that did not use it.

    Example:
        >>> print(worse_than_random(0.0625, 0.238))  # doctest: +ELLIPSIS
        worse than the random policy (0.062 < 0.238): the greedy net reaches fewer held-out goals than ...
        >>> worse_than_random(0.5, 0.238) is None
        True
        >>> "--exploration" in worse_than_random(0.0625, 0.238, "staged")
        False
    """
    if math.isnan(final) or math.isnan(random) or final >= random:
        return None
    tries = "more --frames, --algo iql (EBU with staged exploration) or --exploration staged" \
        if exploration != "staged" else "more --frames (staged exploration is on)"
    return (f"worse than the random policy ({final:.3f} < {random:.3f}): the greedy net reaches fewer held-out goals "
            f"than uniformly random moves; try {tries}, and read the success curve in OUT/log")


def neural_summary(settings, r, out) -> list[str]:
    """``train-neural``'s closing lines: the run, the held-out success against the random
    policy's (and a warning line when below it), the files written.

    Example:
        >>> from types import SimpleNamespace as NS
        >>> from iql_torch.train import Collection, Evaluation, Exploration, MapTask, NeuralSettings
        >>> s = NeuralSettings(task=MapTask("empty-16-16"), collection=Collection(num_envs=8),
        ...                    evaluation=Evaluation(n_eval=8), exploration=Exploration(mode="egreedy"))
        >>> r = NS(frames=40000, fps=900.0, wall=44.4, final_success=0.062, random_success=0.238, final_gap=float("nan"))
        >>> lines = neural_summary(s, r, "out")
        >>> print(lines[1]); print(lines[2][:47])
        greedy success on 8 held-out pairs: 0.062 (random policy: 0.238); mean optimality gap of the successes: n/a
        worse than the random policy (0.062 < 0.238): t
    """
    gap = "n/a" if r.final_gap != r.final_gap else f"{r.final_gap:.3f}"
    task = settings.task
    where, held = (task.map, "pairs") if task.kind == "map" else (f"pool {task.spec}", "maps")
    lines = [f"{where}: {settings.algo.kind} ({settings.resolved_exploration()}), {settings.net.kind} net, "
             f"{r.frames} frames on {settings.collection.num_envs} envs, {r.fps:.0f} frames/s ({r.wall:.1f} s)",
             f"greedy success on {settings.evaluation.n_eval} held-out {held}: {r.final_success:.3f} (random policy: "
             f"{r.random_success:.3f}); mean optimality gap of the successes: {gap}"]
    worse = worse_than_random(r.final_success, r.random_success, settings.resolved_exploration())
    if worse is not None:
        lines.append(worse)
    lines.append(f"wrote {Path(out) / 'results.json'}, {Path(out) / 'log'}, {Path(out) / 'checkpoint.pt'}")
    return lines


def command_line(command: str, options, opts: dict, skip: tuple[str, ...], tail: list[str]) -> str:
    """``python -m iql_torch.cli COMMAND`` with the options of ``opts`` that differ from their defaults in
    ``options`` (the command's :class:`~iql_torch.cli.Opt` list; not ``skip``), then ``tail``.

    Example:
        >>> from iql_torch.cli import OPTIONS
        >>> command_line("demo", OPTIONS["demo"], {"map": "empty-8-8", "quiet": True}, (), ["--x"]).split()[-4:]
        ['--map', 'empty-8-8', '--quiet', '--x']
    """
    import shlex
    import sys

    args = [sys.executable, "-m", "iql_torch.cli", command]
    for o in options:
        v = opts.get(o.dest)
        if o.hidden or o.dest in skip or v is None or v == o.default:
            continue
        if o.flag_only:
            args.append(o.flag)
        else:
            args += [o.flag, ",".join(map(str, v)) if isinstance(v, (tuple, list)) else str(v)]
    return shlex.join(args + tail)

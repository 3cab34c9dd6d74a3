"""The reproduction's figures, drawn with matplotlib's Agg canvas (no pyplot, no global state).

* :func:`plot_paths` -- Fig. 2: the map with each algorithm's greedy path and the optimum;
* :func:`plot_steps` -- Figs. 3-5: steps per episode over the runs of each algorithm;
* :func:`paths_figure`, :func:`steps_figure` -- the same as matplotlib ``Figure`` objects;
* :func:`plot_policies` -- the value heatmap and the greedy arrows of one seed of each
  algorithm (:mod:`iql_torch.viz`);
* :func:`plot_bench_paths` -- bench-maps: each row's learned path against the optimum.

Example:
    >>> import tempfile
    >>> from pathlib import Path
    >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
    >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("cql", "iql")))
    >>> [p.name for p in (plot_paths(rep, Path(tempfile.mkdtemp()) / "a.png"),
    ...                   plot_steps(rep, Path(tempfile.mkdtemp()) / "b.png", ["iql"]))]
    ['a.png', 'b.png']
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import torch

from iql_torch.learn import ABLATIONS, init_q
from iql_torch.viz import arrows_figure, heatmap_figure, new_figure, path_figure
from iql_torch.world import GOAL, PATH_COLOURS, START, GridProblem, render_rgb

from iql_torch.core.files import write_atomic
from .run import Reproduction, prepare
from .tables import plural

__all__ = ["paths_figure", "plot_paths", "plot_steps", "steps_figure", "plot_policies", "policy_figures", "updated_cells",
           "plot_bench_paths"]


def _save_png(fig, path, **kw) -> Path:
    """Save a figure as a small palette PNG (256 colours; Pillow ships with matplotlib)."""
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", **kw)
    try:
        from PIL import Image

        buf.seek(0)
        img = Image.open(buf).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
        buf = io.BytesIO()
        img.save(buf, format="PNG", optimize=True)
    except ImportError:  # pragma: no cover
        pass
    return write_atomic(path, buf.getvalue())


def _algo_colour(rep: Reproduction, algo: str):
    """An algorithm's colour, the same in every figure (by its place in the batch)."""
    k = rep.settings.algo_names().index(algo)
    return tuple(c / 255 for c in PATH_COLOURS[k % len(PATH_COLOURS)])


def _env_index(rep: Reproduction, algo: str, seed_index: int) -> int:
    return rep.settings.algo_names().index(algo) * rep.settings.seeds + seed_index


def plot_paths(rep: Reproduction, path, algos: Sequence[str] | None = None, seed_index: int = 0) -> Path:
    """Fig. 2: the map with each algorithm's greedy path of one seed, and the planner's optimum.

    Start red dot, goal yellow square (as in the paper); paths are drawn slightly offset
    from each other so that identical paths stay visible. Returns the PNG's path.

    Example:
        >>> import tempfile
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> png = plot_paths(rep, Path(tempfile.mkdtemp()) / "paths.png", algos=["iql"])
        >>> png.read_bytes()[:4]
        b'\\x89PNG'
    """
    return _save_png(paths_figure(rep, algos, seed_index), path, bbox_inches="tight")


def paths_figure(rep: Reproduction, algos: Sequence[str] | None = None, seed_index: int = 0):
    """The matplotlib ``Figure`` that :func:`plot_paths` saves (to inspect or save otherwise).

    Example:
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> ax, = paths_figure(rep).axes
        >>> ax.get_xlabel(), ax.get_ylabel(), len(ax.get_legend().get_texts())
        ('x (column)', 'y (row)', 4)
    """
    import numpy as np

    m = rep.grid_map
    algos = [a for a in rep.settings.algo_names() if a not in ABLATIONS] if algos is None else list(algos)
    seed_index = min(max(0, seed_index), rep.settings.seeds - 1)
    g = rep.result.greedy
    fig = new_figure(6.4, 6.4 * m.height / m.width + 0.9, layout=None)
    ax = fig.add_subplot()
    ax.imshow(render_rgb(m, scale=1), extent=(-0.5, m.width - 0.5, m.height - 0.5, -0.5), interpolation="nearest")
    ax.set_xticks(np.arange(-0.5, m.width, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, m.height, 1), minor=True)
    ax.grid(which="minor", color="#c8c8c8", lw=0.3)
    ax.tick_params(which="both", length=0, labelsize=7)
    opt = np.array(rep.optimum["path"])
    # the optimum as a wide pale band under the paths: a path that follows it stays visible on top
    ax.plot(opt[:, 0], opt[:, 1], color="0.5", lw=9, alpha=0.35, solid_capstyle="round", solid_joinstyle="round",
            zorder=2, label=f"optimum (planner): {plural(rep.optimum['moves'], 'move')}, {rep.optimum['octile']:.2f}")
    k_n = len(algos)
    for k, algo in enumerate(algos):
        i = _env_index(rep, algo, seed_index)
        cells = np.array(g.path(i, m.width), dtype=float)
        off = (k - (k_n - 1) / 2) * 0.14
        reached = bool(g.reached[i])
        label = (f"{algo}: {plural(int(g.moves[i]), 'move')}, {float(g.octile[i]):.2f}" if reached
                 else f"{algo}: greedy rollout does not reach the goal (x: where it ends)")
        colour = _algo_colour(rep, algo)
        ax.plot(cells[:, 0] + off, cells[:, 1] + off, color=colour, lw=1.8, alpha=0.95, zorder=3, label=label)
        if not reached:
            ax.plot([cells[-1, 0] + off], [cells[-1, 1] + off], "x", color=colour, ms=9, mew=2.2, zorder=4)
    (sx, sy), (gx, gy) = rep.start, rep.goal
    ax.plot([sx], [sy], "o", color=tuple(c / 255 for c in START), ms=10, mec="k", mew=0.8, zorder=5)
    ax.plot([gx], [gy], "s", color=tuple(c / 255 for c in GOAL), ms=11, mec="k", mew=0.8, zorder=5)
    ax.set_xlabel("x (column)", fontsize=8)
    ax.set_ylabel("y (row)", fontsize=8)
    ax.set_title(f"{m.name}: greedy paths of the final Q-tables, seed {rep.settings.seed + seed_index}\n"
                 "start: red dot, goal: yellow square", fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.07), ncol=1, fontsize=8, frameon=False)
    return fig


def _moving_average(v, w: int):
    """Centred moving average of a 1-D array (shorter windows at the ends)."""
    import numpy as np

    if w <= 1:
        return v
    c = np.concatenate([[0.0], np.cumsum(v)])
    i = np.arange(len(v))
    lo, hi = np.maximum(0, i - w // 2), np.minimum(len(v), i + (w - w // 2))
    return (c[hi] - c[lo]) / (hi - lo)


def plot_steps(rep: Reproduction, path, algos: Sequence[str], seed_index: int = 0,
               references: Sequence[str] = ()) -> Path:
    """Figs. 3-5: steps per episode for each algorithm: mean and 10-90 percentile band over
    runs, one run's raw curve, and how many runs are still learning.

    One panel per algorithm, ``references`` first (e.g. IQL and CQL above their ablations,
    titled "reference"), all on the same episode axis; the legend sits above the panels. A run
    that converged stops (the paper's stop rule), so it contributes only up to its last
    episode; late in training the mean and band are over the runs still learning. The mean
    and band are smoothed over 1/150 of the longest run; the
    one-run curve is raw, as in the paper's figures. Returns the PNG's path.

    Example:
        >>> import tempfile
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> png = plot_steps(rep, Path(tempfile.mkdtemp()) / "steps.png", ["cql", "iql"])
        >>> png.name, png.stat().st_size > 0
        ('steps.png', True)
    """
    fig = steps_figure(rep, algos, seed_index, references)
    return _save_png(fig, path)


def steps_figure(rep: Reproduction, algos: Sequence[str], seed_index: int = 0,
                 references: Sequence[str] = ()):
    """The matplotlib ``Figure`` that :func:`plot_steps` saves (to inspect or save otherwise).

    Example:
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> fig = steps_figure(rep, ["sarsa"], references=["cql", "iql"])
        >>> [ax.get_title().split(":")[0] for ax in fig.axes if ax.get_title()]
        ['cql (reference)', 'iql (reference)', 'sarsa']
    """
    import warnings

    import numpy as np
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    m = rep.result.metrics
    hist = m["steps_history"].numpy()
    eps = m["episodes"].numpy()
    n = rep.settings.seeds
    names = rep.settings.algo_names()
    panels = [(a, True) for a in references] + [(a, False) for a in algos]
    for a, _ in panels:
        if a not in names:
            raise ValueError(f"plot_steps: {a!r} is not an algorithm of this reproduction ({', '.join(names)})")
    seed_index = min(max(0, seed_index), n - 1)
    rows = [np.arange(names.index(a) * n, (names.index(a) + 1) * n) for a, _ in panels]
    e_all = max(1, max(int(eps[idx].max()) for idx in rows))  # one episode axis for every panel
    w = max(1, e_all // 150)
    per = 2.5 if len(panels) <= 3 else 2.0
    fig = new_figure(7.0, per * len(panels) + 1.2, layout=None)
    axes = []
    for k, ((algo, ref), idx) in enumerate(zip(panels, rows)):
        ax = fig.add_subplot(len(panels), 1, k + 1, sharex=axes[0] if axes else None)
        axes.append(ax)
        e_max = max(1, int(eps[idx].max()))
        h = hist[idx, :e_max].astype(float)
        alive = np.arange(e_max)[None, :] < eps[idx][:, None]
        h[~alive] = np.nan
        x = np.arange(1, e_max + 1)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(h, 0)
            lo, hi = np.nanpercentile(h, [10, 90], 0)
        c = _algo_colour(rep, algo)
        mean, lo, hi = (_moving_average(v, w) for v in (mean, lo, hi))
        ax.fill_between(x, np.maximum(lo, 1), np.maximum(hi, 1), color=c, alpha=0.3, lw=0)
        ax.plot(x, np.maximum(mean, 1), color=c, lw=1.2)
        i = names.index(algo) * n + seed_index
        ax.plot(np.arange(1, eps[i] + 1), np.maximum(hist[i, : eps[i]], 1), color="k", lw=0.3, alpha=0.35)
        ax.axhline(rep.optimum["moves"], color="0.3", lw=0.6, ls=":")
        ax.set_yscale("log")
        ax.set_ylabel("steps")
        ax.set_xlim(1, e_all)
        s = next((r for r in rep.summary + rep.ablation_summary if r["algo"] == algo), None)
        conv = f"{s['converged']}/{n} converged" if s else ""
        if s and s["converged_episode_mean"] is not None:
            conv += f", mean episode {s['converged_episode_mean']:.0f}"
        ax.set_title(f"{algo}{' (reference)' if ref else ''}: {conv}", fontsize=9)
        tw = ax.twinx()
        tw.plot(x, alive.sum(0), color="0.55", lw=0.8, drawstyle="steps-post")
        tw.set_ylim(0, n * 1.05)
        tw.set_ylabel("runs learning", color="0.45", fontsize=8)
        tw.tick_params(labelsize=7, colors="0.45")
        ax.tick_params(labelsize=7)
    sm = f" ({w}-episode moving average)" if w > 1 else ""
    handles = [Patch(color="0.5", alpha=0.3, lw=0, label=f"10-90 percentile over the runs{sm}"),
               Line2D([], [], color="0.3", lw=1.2, label=f"mean{sm}"),
               Line2D([], [], color="k", lw=0.5, alpha=0.5, label=f"seed {rep.settings.seed + seed_index} (raw)"),
               Line2D([], [], color="0.3", lw=0.6, ls=":", label=f"optimum, {plural(rep.optimum['moves'], 'move')}"),
               Line2D([], [], color="0.55", lw=0.8, label="runs still learning (right axis)")]
    top = 0.5 / (per * len(panels) + 1.2)  # room for the legend above the first panel
    fig.legend(handles=handles, loc="upper center", ncol=3, fontsize=7, frameon=False, bbox_to_anchor=(0.5, 1.0))
    axes[-1].set_xlabel("episode")
    fig.text(0.01, 0.005, "Runs stop at convergence (the paper's stop rule), so each contributes only up to its last "
             "episode;\nlate episodes are averaged over the runs still learning (grey line, right axis).",
             fontsize=7, va="bottom")
    fig.tight_layout(rect=(0, 0.45 / (per * len(panels) + 1.2), 1, 1 - top))
    return fig


def plot_policies(rep: Reproduction, out_dir, seed_index: int = 0) -> list[Path]:
    """``fig_values.png`` (state values, max over legal actions of Q, with the greedy path; one
    colour scale for every algorithm's panel) and ``fig_policy.png`` (the greedy action per
    cell the learner visited: cells whose Q-values never left their initial values get a grey
    dot, no arrow) of seed ``seed_index`` of every algorithm, one panel each, in ``out_dir``.
    Returns the two paths.

    Example:
        >>> import tempfile
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("cql", "iql")))
        >>> [p.name for p in plot_policies(rep, tempfile.mkdtemp())]
        ['fig_values.png', 'fig_policy.png']
    """
    values, policy = policy_figures(rep, seed_index)
    out = Path(out_dir)
    return [_save_png(values, out / "fig_values.png"), _save_png(policy, out / "fig_policy.png")]


def policy_figures(rep: Reproduction, seed_index: int = 0) -> tuple:
    """The figures of :func:`plot_policies` (values, policy), not saved.

    Example:
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=1, episodes=20, algos=("cql", "iql")))
        >>> values, policy = policy_figures(rep)
        >>> [ax.images[0].get_clim() == values.axes[0].images[0].get_clim() for ax in values.axes[:2]]
        [True, True]
    """
    names = rep.settings.algo_names()
    seed_index = min(max(0, seed_index), rep.settings.seeds - 1)
    envs = [_env_index(rep, a, seed_index) for a in names]
    labels = [f"{a}, seed {rep.settings.seed + seed_index}" for a in names]
    problem = GridProblem.build(rep.grid_map, starts=rep.start, goals=rep.goal, batch_size=len(rep.runs))
    q = rep.result.q
    return (heatmap_figure(q, problem, envs, labels=labels),
            arrows_figure(q, problem, envs, labels=labels, visited=updated_cells(rep)))


def updated_cells(rep: Reproduction) -> torch.Tensor:
    """bool [B, S]: the cells where env b's final Q-values differ from its initial table (the
    cells its learner visited and updated); the rest kept the initial values.

    Example:
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=1, episodes=1, algos=("cql",)))
        >>> seen = updated_cells(rep)
        >>> seen.shape, 0 < int(seen.sum()) < 64
        (torch.Size([1, 64]), True)
    """
    prep = prepare(rep.settings)
    q = rep.result.q.detach().cpu()
    q0 = init_q(prep.configs, q.shape[1], q.shape[2], problem=prep.problem).cpu()
    return (q != q0).any(-1)


def plot_bench_paths(res: dict, grid_map, out_dir) -> list[Path]:
    """One PNG per row of a :func:`~iql_torch.experiments.run_bench` result (run with
    ``keep_paths=True``): the row's learned greedy path against the planner's optimum,
    ``row000.png``, ``row001.png``, ... in ``out_dir``. Returns the paths.

    Example:
        >>> import tempfile
        >>> from iql_torch.experiments import resolve_bench_inputs, run_bench
        >>> from iql_torch.train import TrainSettings
        >>> res = run_bench(map_spec="empty-8-8", rows=2, train=TrainSettings(max_episodes=50), keep_paths=True)
        >>> [p.name for p in plot_bench_paths(res, resolve_bench_inputs("empty-8-8")[0], tempfile.mkdtemp())]
        ['row000.png', 'row001.png']
    """
    if "paths" not in res:
        raise ValueError("plot_bench_paths: the result has no paths (run run_bench with keep_paths=True)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for row, path in zip(res["rows"], res["paths"]):
        p = GridProblem.build(grid_map, starts=tuple(row["start"]), goals=tuple(row["goal"]))
        label = f"{res['map']['name']} row {row['row']} ({res['settings']['algo']}, seed {row['seed']})"
        files.append(_save_png(path_figure(p, learned=[path], labels=[label]), out / f"row{row['row']:03d}.png"))
    return files

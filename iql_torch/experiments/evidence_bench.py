"""The neural-evidence benchmark (``benchmarks/neural_evidence.py``): its settings, runs, table and figure.

* :data:`COMMON`, :data:`VARIANTS` -- goal-conditioned DQN, DQN + staged, EBU and EBU + staged
  (neural IQL) on ``random-32-32-10``;
* :func:`run_one` -- one ``train_neural`` run; :func:`summary`, :func:`print_table`,
  :func:`figure` -- the table and the figure of docs/neural-results.md from the run records.

Example:
    >>> list(VARIANTS)
    ['DQN', 'DQN + staged', 'EBU', 'EBU + staged (neural IQL)']
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

#: shared by every run (train-neural options: NeuralSettings.from_options)
COMMON = dict(map="random-32-32-10", n_eval=200, pairs_seed=0, net="mlp", hidden=(128, 128), frames=250_000,
              envs=32, frames_per_batch=64, updates_per_batch=2, target_update=10, lr=1e-3, gamma=0.99,
              beta=0.5, eps_start=1.0, eps_end=0.05, eps_decay=0.5, max_steps=128, eval_every=25_000)
#: the four variants: (label, train-neural option overrides)
VARIANTS = {
    "DQN": dict(algo="dqn", exploration="egreedy", batch_size=256),
    "DQN + staged": dict(algo="dqn", exploration="staged", batch_size=256),
    "EBU": dict(algo="ebu", exploration="egreedy", batch_size=4),
    "EBU + staged (neural IQL)": dict(algo="iql", exploration="staged", batch_size=4),
}


def run_one(job: tuple[str, int, dict]) -> dict:
    """One train_neural run in this process, ``job = (variant, seed, train-neural option overrides)``; its record.

    Example (250 000 frames by default: minutes, so not run here):
        >>> rec = run_one(("DQN", 0, {"frames": 64, "eval_every": 64}))  # doctest: +SKIP
        >>> rec["variant"], rec["frames"]  # doctest: +SKIP
        ('DQN', 64)
    """
    import torch

    from iql_torch.rl import NeuralSettings, train_neural

    variant, seed, overrides = job
    torch.set_num_threads(1)
    kw = {**COMMON, **VARIANTS[variant], **overrides, "seed": seed}
    c0, t0 = time.process_time(), time.perf_counter()
    r = train_neural(NeuralSettings.from_options(kw))
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    rec = r.to_json()
    print(f"  {variant:26} seed {seed}: final success {r.final_success:.3f} (random {r.random_success:.3f}), "
          f"{r.frames} frames, {wall:.0f} s wall, {cpu:.0f} s CPU", flush=True)
    return {"variant": variant, "seed": seed, "curve": rec["curve"], "random_success": r.random_success,
            "final_success": r.final_success, "final_gap": rec["final_gap"], "frames": r.frames,
            "wall_s": wall, "cpu_s": cpu, "fps": r.fps, "updates": r.updates, "settings": rec["settings"]}


def summary(records: list[dict]) -> list[dict]:
    """Per variant: final success mean / std over seeds, the random baseline, frames, wall and CPU per run.

    Example:
        >>> rec = dict(variant="DQN", random_success=0.1, frames=20, wall_s=10.0, cpu_s=5.0)
        >>> (row,) = summary([dict(rec, final_success=0.4), dict(rec, final_success=0.8)])
        >>> round(row["mean"], 3), row["seeds"], row["wall_s"]
        (0.6, 2, 10.0)
    """
    rows = []
    for v in VARIANTS:
        rs = [r for r in records if r["variant"] == v]
        if not rs:
            continue
        fs = [r["final_success"] for r in rs]
        rows.append({"variant": v, "seeds": len(rs), "mean": statistics.mean(fs),
                     "std": statistics.stdev(fs) if len(fs) > 1 else 0.0,
                     "random": statistics.mean(r["random_success"] for r in rs), "frames": rs[0]["frames"],
                     "wall_s": statistics.mean(r["wall_s"] for r in rs), "cpu_s": statistics.mean(r["cpu_s"] for r in rs)})
    return rows


def print_table(rows: list[dict]) -> None:
    """Print :func:`summary` rows as the Markdown table of docs/neural-results.md.

    Example:
        >>> print_table([dict(variant="DQN", mean=0.6, std=0.1, seeds=2, random=0.1, frames=20, wall_s=10.0,
        ...                   cpu_s=5.0)])  # doctest: +ELLIPSIS
        | variant | ...
        | --- | ...
        | DQN | 0.600 ± 0.100 | 2 | 0.100 | 20 | 10 s | 5 s |
    """
    print("| variant | final held-out success (mean ± std) | seeds | random policy | frames | wall / run | CPU / run |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['variant']} | {r['mean']:.3f} ± {r['std']:.3f} | {r['seeds']} | {r['random']:.3f} | "
              f"{r['frames']} | {r['wall_s']:.0f} s | {r['cpu_s']:.0f} s |")


def figure(records: list[dict], path: Path | None = None):
    """One panel per variant: per-seed curves (thin), their mean (thick), the random baseline (dashed).

    Returns the matplotlib ``Figure`` (saved to ``path`` if given).

    Example:
        >>> rec = dict(variant="EBU", seed=0, curve=[[0, 0.1, None], [10, 0.5, None]], random_success=0.2)
        >>> [ax.get_title() for ax in figure([rec]).axes]
        ['EBU']
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    variants = [v for v in VARIANTS if any(r["variant"] == v for r in records)]
    fig = Figure(figsize=(3.2 * len(variants), 3.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(variants), sharey=True, squeeze=False)[0]
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    for ax, v in zip(axes, variants):
        col = colors[list(VARIANTS).index(v) % len(colors)]  # one colour per variant, whatever the subset
        rs = [r for r in records if r["variant"] == v]
        for r in rs:
            f = [p[0] for p in r["curve"]]
            ax.plot(f, [p[1] for p in r["curve"]], color=col, lw=0.8, alpha=0.45)
        n = min(len(r["curve"]) for r in rs)
        frames = [rs[0]["curve"][i][0] for i in range(n)]
        mean = [statistics.mean(r["curve"][i][1] for r in rs) for i in range(n)]
        ax.plot(frames, mean, color=col, lw=2.2, label=f"mean of {len(rs)} seeds")
        ax.axhline(statistics.mean(r["random_success"] for r in rs), color="k", ls="--", lw=1, label="random policy")
        ax.set_title(v, fontsize=10)
        ax.set_xlabel("env frames")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:.0f}k" if x else "0"))
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    axes[0].set_ylabel("greedy success on held-out pairs")
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
    return fig

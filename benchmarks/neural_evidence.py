"""Held-out success of the greedy policy against env frames: DQN, DQN + staged, EBU, EBU + staged ("neural IQL").

Usage::

    .venv/bin/python benchmarks/neural_evidence.py [--seeds 0,1,2] [--jobs 2] [--frames N]
        [--json results/neural-evidence.json] [--figure docs/figures/neural_success.png]
    .venv/bin/python benchmarks/neural_evidence.py --plot-only benchmarks/results/neural-evidence.json

Every run is one :func:`iql_torch.rl.train_neural` call with :data:`COMMON` settings plus
its variant's (:data:`VARIANTS`) and a seed: goal-conditioned on ``random-32-32-10``, trained
on the training part of ``split_pairs(map, n_eval, seed=0)`` (a pair drawn per episode) and
evaluated, every ``eval_every`` frames, greedily on the ``n_eval`` held-out pairs (success =
reaching the goal within the step cap). The seed changes the network's initialisation, the
env's random streams (pairs drawn, exploration) and the replay sampling; the pairs split
stays the same. Runs go in ``--jobs`` processes at once (wall time per run is measured in
its own process, so it grows when runs share the cores).

Writes the JSON (``settings``, ``variants``, one record per run: ``variant``, ``seed``,
``curve`` [(frames, success, gap)], ``random_success``, ``final_success``, ``wall_s``,
``cpu_s``, ``fps``, ``updates``) and the figure (one panel per variant: every seed thin, the
mean thick, the random policy's success dashed), and prints the table of final success
(mean +- std over seeds).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: shared by every run (NeuralSettings fields)
COMMON = dict(map="random-32-32-10", n_eval=200, pairs_seed=0, net="mlp", hidden=(128, 128), frames=250_000,
              num_envs=32, frames_per_batch=64, updates_per_batch=2, target_update=10, lr=1e-3, gamma=0.99,
              beta=0.5, eps_start=1.0, eps_end=0.05, eps_decay=0.5, max_steps=128, eval_every=25_000)
#: the four variants: (label, NeuralSettings overrides)
VARIANTS = {
    "DQN": dict(algo="dqn", exploration="egreedy", batch_size=256),
    "DQN + staged": dict(algo="dqn", exploration="staged", batch_size=256),
    "EBU": dict(algo="ebu", exploration="egreedy", batch_size=4),
    "EBU + staged (neural IQL)": dict(algo="iql", exploration="staged", batch_size=4),
}


def run_one(job: tuple[str, int, dict]) -> dict:
    """One train_neural run in this process; its record."""
    import torch

    from iql_torch.rl import NeuralSettings, train_neural

    variant, seed, overrides = job
    torch.set_num_threads(1)
    kw = {**COMMON, **VARIANTS[variant], **overrides, "seed": seed}
    c0, t0 = time.process_time(), time.perf_counter()
    r = train_neural(NeuralSettings(**kw))
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    rec = r.to_json()
    print(f"  {variant:26} seed {seed}: final success {r.final_success:.3f} (random {r.random_success:.3f}), "
          f"{r.frames} frames, {wall:.0f} s wall, {cpu:.0f} s CPU", flush=True)
    return {"variant": variant, "seed": seed, "curve": rec["curve"], "random_success": r.random_success,
            "final_success": r.final_success, "final_gap": rec["final_gap"], "frames": r.frames,
            "wall_s": wall, "cpu_s": cpu, "fps": r.fps, "updates": r.updates, "settings": rec["settings"]}


def summary(records: list[dict]) -> list[dict]:
    """Per variant: final success mean / std over seeds, the random baseline, frames, wall and CPU per run."""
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
    print("| variant | final held-out success (mean ± std) | seeds | random policy | frames | wall / run | CPU / run |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['variant']} | {r['mean']:.3f} ± {r['std']:.3f} | {r['seeds']} | {r['random']:.3f} | "
              f"{r['frames']} | {r['wall_s']:.0f} s | {r['cpu_s']:.0f} s |")


def figure(records: list[dict], path: Path | None = None):
    """One panel per variant: per-seed curves (thin), their mean (thick), the random baseline (dashed).

    Returns the matplotlib ``Figure`` (saved to ``path`` if given)."""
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--variants", help="comma-separated subset of: " + ", ".join(VARIANTS))
    ap.add_argument("--jobs", type=int, default=2, help="runs at once (processes)")
    ap.add_argument("--frames", type=int, help=f"override frames (default {COMMON['frames']})")
    ap.add_argument("--eval-every", type=int, help=f"override eval_every (default {COMMON['eval_every']})")
    ap.add_argument("--json", default=str(ROOT / "results/neural-evidence.json"))
    ap.add_argument("--figure", default=str(ROOT / "docs/figures/neural_success.png"))
    ap.add_argument("--plot-only", metavar="JSON", help="redraw the figure and table from a JSON written before")
    args = ap.parse_args(argv)
    if args.plot_only:
        data = json.loads(Path(args.plot_only).read_text())
        print_table(summary(data["runs"]))
        figure(data["runs"], Path(args.figure))
        return 0
    variants = list(VARIANTS) if not args.variants else [v.strip() for v in args.variants.split(",")]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise SystemExit(f"--variants: unknown {bad}; choose from {list(VARIANTS)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    overrides = {k: v for k, v in (("frames", args.frames), ("eval_every", args.eval_every)) if v is not None}
    jobs = [(v, s, overrides) for s in seeds for v in variants]
    sys.path.insert(0, str(HERE))
    from throughput import machine

    info = machine()
    print(f"{len(jobs)} runs, {args.jobs} at a time; load average {info['load_average'][0]:.1f}", flush=True)
    t0 = time.perf_counter()
    records: list[dict] = []
    command = "benchmarks/neural_evidence.py " + " ".join(argv if argv is not None else sys.argv[1:])

    def write(done: bool) -> None:  # after every run, so a cut-short grid keeps what it finished
        order = {(v, s): i for i, (v, s, _) in enumerate(jobs)}
        recs = sorted(records, key=lambda r: order[(r["variant"], r["seed"])])
        out = {"machine": info, "settings": COMMON, "variants": VARIANTS, "seeds": seeds, "overrides": overrides,
               "complete": done, "total_wall_s": time.perf_counter() - t0, "summary": summary(recs), "runs": recs,
               "command": command}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")

    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as ex:
            for fut in as_completed([ex.submit(run_one, j) for j in jobs]):
                records.append(fut.result())
                write(False)
    else:
        for j in jobs:
            records.append(run_one(j))
            write(False)
    write(True)
    total = time.perf_counter() - t0
    rows = summary(records)
    print_table(rows)
    print(f"total wall {total:.0f} s, CPU {sum(r['cpu_s'] for r in records):.0f} s")
    figure(records, Path(args.figure))
    print(f"wrote {args.json} and {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The tabular learners on every shipped map from 32x32 up to Boston_2_256.

Usage::

    .venv/bin/python benchmarks/large_maps.py [--rows 32] [--learners all] [--maps all]
        [--max-env-steps 2000000] [--json benchmarks/results/large-maps.json] [--markdown FILE]
    .venv/bin/python benchmarks/large_maps.py --curves [--budgets 1e4,3e4,...] [--curve-maps Boston_2_256,random-64-64-10]
        [--json benchmarks/results/large-maps-curves.json] [--figure docs/figures/large_maps_success.png]
    .venv/bin/python benchmarks/large_maps.py --report benchmarks/results/large-maps.json[,MORE.json]
    .venv/bin/python benchmarks/large_maps.py --plot-only benchmarks/results/large-maps-curves.json --figure FILE

For each map, ``--rows`` scenario rows spread over its scenario file (rows ``0, k, 2k, ...``
with ``k = len(rows) // N``: every bucket of optimal lengths, not only the short first ones),
written as a ``.scen`` file in a temporary folder and trained as one batch per (map, learner)
by :func:`iql_torch.experiments.run_bench` (native backend, seed 0: row i uses seed i), every
learner at the same budget: up to 3000 episodes and ``--max-env-steps`` env steps per row.
Prints one line per (map, learner) and writes the JSON (``settings``, ``learners``, ``results``:
one record per (map, learner) with bench-maps' ``overall`` and the env steps).

``--curves``: the same learners stopped at each env-step budget of ``--budgets`` (the runs are
deterministic, so the run with budget N is the first N steps of any longer one): the success
rate against env steps per row, and the figure of it.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

MAPS = ["empty-32-32", "maze-32-32-2", "random-32-32-10", "room-32-32-4", "random-64-64-10", "Boston_2_256"]

#: the best combination found: a deterministic map wants alpha 1, and gamma 1 makes the
#: learned values the path costs themselves (no discount to flatten a long row's values)
BEST = "best: IQL + octile init + prioritized sweeping, gamma 1, alpha 1"
#: label -> run_bench keywords (on top of the common ones)
LEARNERS = {
    "CQL": dict(algo="cql"),
    "IQL": dict(algo="iql"),
    "IQL + octile init": dict(algo="iql", q_init="octile"),
    "IQL + prioritized sweeping": dict(algo="iql", planning_steps=10, planning="prioritized"),
    "Q(lambda)": dict(algo="cql", trace_lambda=0.9),
    "IQL + octile init + prioritized sweeping": dict(algo="iql", q_init="octile", planning_steps=10,
                                                    planning="prioritized"),
    "IQL + octile init + prioritized sweeping, gamma 1": dict(algo="iql", q_init="octile", planning_steps=10,
                                                              planning="prioritized", gamma=1.0),
    "IQL + octile shaping": dict(algo="iql", shaping="octile"),
    "IQL + octile init, gamma 1, alpha 1": dict(algo="iql", q_init="octile", gamma=1.0, alpha=1.0),
    BEST: dict(algo="iql", q_init="octile", planning_steps=10, planning="prioritized", gamma=1.0, alpha=1.0),
}


def spread_rows(stem: str, n: int, folder: Path) -> tuple[Path, int]:
    """A ``.scen`` file in ``folder`` with ``n`` rows of ``stem``'s shipped scenario file, spread
    evenly (all of them if it has no more than ``n``), and its number of rows."""
    from iql_torch.world import load_shipped, save_scenarios, spread_rows

    picked = spread_rows(load_shipped(stem)[1], n)
    path = folder / f"{stem}-spread-{n}.scen"
    save_scenarios(path, picked)
    return path, len(picked)


def run(stems, learners, rows: int, max_env_steps: int | None, folder: Path, quiet: bool = False) -> list[dict]:
    """One run_bench per (map, learner); their records."""
    from iql_torch.experiments import run_bench
    from iql_torch.learn import AlgoConfig
    from iql_torch.train import TrainSettings
    from iql_torch.world import shipped_path

    out = []
    for stem in stems:
        scen, n = spread_rows(stem, rows, folder)
        for label in learners:
            kw = dict(LEARNERS[label])
            t0 = time.perf_counter()
            res = run_bench(map_spec=str(shipped_path(stem)), scen=str(scen), rows=n, backend="native",
                            algo=kw.pop("algo"), learner=AlgoConfig(**kw), train=TrainSettings(max_env_steps=max_env_steps))
            o = res["overall"]
            rec = {"map": stem, "learner": label, "settings": res["settings"], "overall": o,
                   "env_steps": sum(r["env_steps"] for r in res["rows"]), "wall_s": time.perf_counter() - t0,
                   # the rows not solved within 1% of the optimum
                   "off_rows": [{k: r[k] for k in ("row", "start", "goal", "optimum", "reached", "gap", "episodes",
                                                   "env_steps")}
                                for r in res["rows"] if r["trained"] and not (r["reached"] and r["gap"] <= 0.01)]}
            out.append(rec)
            if not quiet:
                print(_line(rec), flush=True)
    return out


def _line(rec: dict) -> str:
    o = rec["overall"]
    gap = "-" if o["mean_gap"] is None else f"{100 * o['mean_gap']:.2f}%"
    n = o["trained_rows"]
    return (f"| {rec['map']} | {rec['learner']} | {o['successes']}/{n} | {o['within_1pct']} | {gap} | "
            f"{rec['env_steps']:,} | {rec['env_steps'] // max(1, n):,} | {o['batch_wall_s']:.2f} |")


HEAD = ("| map | learner | success | within 1% | mean gap | env steps | env steps / row | training s |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- |")


def report(records: list[dict]) -> str:
    """Markdown matrices (learners x maps) of rows within 1% of optimal, rows solved with their
    mean optimality gap, env steps per row and training seconds, from the records of :func:`run`."""
    stems = list(dict.fromkeys(r["map"] for r in records))
    labels = list(dict.fromkeys(r["learner"] for r in records))
    at = {(r["map"], r["learner"]): r for r in records}

    def matrix(title, cell):
        head = f"| {title} | " + " | ".join(stems) + " |\n| --- |" + " --- |" * len(stems)
        lines = [f"| {lab} | " + " | ".join(cell(at[(s, lab)]) if (s, lab) in at else "" for s in stems) + " |"
                 for lab in labels]
        return head + "\n" + "\n".join(lines)

    def within(r):
        o = r["overall"]
        return f"{o['within_1pct']}/{o['trained_rows']}"

    def solved(r):
        o = r["overall"]
        gap = "-" if o["mean_gap"] is None else f"{100 * o['mean_gap']:.2f}%"
        return f"{o['successes']}/{o['trained_rows']}, {gap}"

    def per_row(r):
        return f"{r['env_steps'] // max(1, r['overall']['trained_rows']):,}"

    def secs(r):
        return f"{r['overall']['batch_wall_s']:.2f}"

    return "\n\n".join([matrix("rows within 1% of optimal", within), matrix("rows solved, mean gap", solved),
                        matrix("env steps per row", per_row),
                        matrix("training s", secs)])


def plot(curves: list[dict], path: Path) -> None:
    """Success rate against the env-step budget per row, one panel per map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stems = list(dict.fromkeys(c["map"] for c in curves))
    fig, axes = plt.subplots(1, len(stems), figsize=(5.5 * len(stems), 4), squeeze=False)
    for ax, stem in zip(axes[0], stems):
        for label in dict.fromkeys(c["learner"] for c in curves if c["map"] == stem):
            pts = sorted((c["budget"], c["overall"]["within_1pct"] / c["overall"]["trained_rows"])
                         for c in curves if c["map"] == stem and c["learner"] == label)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=label)
        ax.set_xscale("log")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("env steps per row (budget)")
        ax.set_ylabel("rows solved within 1% of optimal")
        ax.set_title(stem)
        ax.grid(alpha=0.3)
    handles, names = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=2, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", type=int, default=32, help="rows per map, spread over its scenario file (at most all)")
    ap.add_argument("--maps", default="all", help="comma-separated shipped map names (default: all of MAPS)")
    ap.add_argument("--learners", default="all", help="labels of LEARNERS separated by ';' (default: all)")
    ap.add_argument("--max-env-steps", type=int, default=2_000_000, help="env-step budget per row (0: none)")
    ap.add_argument("--curves", action="store_true", help="success against env-step budgets instead")
    ap.add_argument("--budgets", default="1e4,3e4,1e5,3e5,1e6,3e6")
    ap.add_argument("--curve-maps", default="random-64-64-10,Boston_2_256")
    ap.add_argument("--curve-learners", default=";".join(["IQL", "IQL + octile init",
                                                           "IQL + octile init + prioritized sweeping", BEST]),
                    help="the learners of --curves, separated by ';'")
    ap.add_argument("--json", default=None)
    ap.add_argument("--markdown", default=None)
    ap.add_argument("--figure", default=None)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--plot-only", default=None, metavar="JSON", help="draw --figure from an earlier --curves JSON")
    ap.add_argument("--report", default=None, metavar="JSON",
                    help="print the markdown matrices of an earlier run's JSON (its 'results') and exit")
    args = ap.parse_args(argv)
    if args.plot_only:
        plot(json.loads(Path(args.plot_only).read_text())["curves"], Path(args.figure or "large_maps_success.png"))
        return 0
    if args.report:
        recs = [r for f in args.report.split(",") for r in json.loads(Path(f).read_text())["results"]]
        print(report(recs))
        return 0
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    learners = list(LEARNERS) if args.learners == "all" else [s.strip() for s in args.learners.split(";")]
    unknown = [x for x in learners if x not in LEARNERS]
    if unknown:
        ap.error(f"unknown learner(s) {unknown}; choose from {list(LEARNERS)}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if args.curves:
            stems = [s.strip() for s in args.curve_maps.split(",")]
            if args.learners == "all":
                learners = [s.strip() for s in args.curve_learners.split(";")]
            curves = []
            for b in [int(float(x)) for x in args.budgets.split(",")]:
                for rec in run(stems, learners, args.rows, b, folder, quiet=True):
                    rec["budget"] = b
                    curves.append(rec)
                    print(f"budget {b:,}: {_line(rec)}", flush=True)
            payload = {"settings": vars(args), "learners": {k: LEARNERS[k] for k in learners}, "curves": curves}
            if args.figure:
                plot(curves, Path(args.figure))
        else:
            stems = MAPS if args.maps == "all" else [s.strip() for s in args.maps.split(",")]
            print(HEAD)
            recs = run(stems, learners, args.rows, args.max_env_steps or None, folder)
            payload = {"settings": vars(args), "learners": {k: LEARNERS[k] for k in learners}, "results": recs}
            if args.markdown:
                Path(args.markdown).write_text(HEAD + "\n" + "\n".join(_line(r) for r in recs) + "\n")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(payload, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

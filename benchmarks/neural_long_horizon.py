"""Long-horizon planning: the ``--recipe planner`` curriculum per net, judged by optimal path length.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/neural_long_horizon.py [--nets vin,gppn,dilated]
        [--seeds 0,1,2] [--evals maze-32-32-2,room-32-32-4,random-64-64-10,random:64x64:0.2]
        [--out runs/long-horizon] [--json benchmarks/results/neural-long-horizon.json]
    .venv/bin/python benchmarks/neural_long_horizon.py --table benchmarks/results/neural-long-horizon.json

Each (net, seed) is one command, ``iql-torch train-neural --recipe planner --seed S --quiet
--out OUT/NET-seedS`` plus the net's flags (:data:`NETS`: ``--net gppn`` / ``--net dilated``
replace the preset's VIN in both stages; ``vin-g1`` is the VIN with ``--gamma 1 --vin-discount 1``),
then one ``iql-torch evaluate`` per target (:data:`EVALS`: every row of the shipped maps, 200 fresh
64x64 draws), a VIN planning until its values converge, the other nets with their trained passes; a
VIN (:data:`VIN_NETS`) a second time with ``--vin-legal`` (target ``"TARGET legal"``).
Every command runs as a child process, one at a time (with :data:`WORK_ENV`); its CPU time is the child's user + system
time (``resource.getrusage``), its wall time this script's clock. A run folder that already holds
``checkpoint.pt`` and ``train-time.json`` is not trained again (its recorded times are kept), and
an evaluation whose JSON exists is read back, so an interrupted grid continues where it stopped;
the runs already in ``--json`` for other (net, seed) pairs are kept, so the grid may be run in parts.

The JSON: ``settings`` (the commands, the length buckets :data:`EDGES`), ``runs`` (per net and
seed: the training's frames, CPU and wall seconds, held-out 16x16 success and gap; per target:
``overall``, ``by_length``, the VIN's passes, CPU and wall seconds) and ``summary`` (per net and
target, each bucket's success over the seeds: mean, min, max, and the mean gap). ``--table``
prints the Markdown tables of docs/neural-results.md from it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))  # this checkout's iql_torch, whatever is installed

from iql_torch.experiments import LENGTH_EDGES, success_by_length  # noqa: E402

CLI = [sys.executable, "-m", "iql_torch.cli"]

#: net name -> the flags given beside ``--recipe planner`` (they replace the preset's in both stages)
NETS = {
    "vin": [],
    "gppn": ["--net", "gppn"],
    "dilated": ["--net", "dilated"],
    "vin-g1": ["--gamma", "1.0", "--vin-discount", "1.0"],
}

#: target -> evaluate's flags (the step cap: 8 x the side; random-64-64-10: the first 200 of its 1000 rows, which
#: its scenario file lists in random order)
EVALS = {
    "maze-32-32-2": ["--map", "maze-32-32-2", "--max-steps", "256"],
    "room-32-32-4": ["--map", "room-32-32-4", "--max-steps", "256"],
    "random-64-64-10": ["--map", "random-64-64-10", "--rows", "200", "--max-steps", "512"],
    "random:64x64:0.2": ["--pool", "random:64x64:0.2", "--episodes", "200", "--seed", "1000000", "--max-steps", "512"],
}

#: the nets whose evaluations run twice: as trained, and with ``--vin-legal`` (target key ``"TARGET legal"``)
VIN_NETS = ("vin", "vin-g1")

#: :func:`value_floor`'s buckets of the optimal length
VALUE_EDGES = (0, 16, 32, 48, 64, 96, 128)

#: the optimal-length buckets' lower edges (moves' octile length; the last bucket open): evaluate's
EDGES = LENGTH_EDGES

#: the work limit of every command here: evaluate's estimate counts every pass of every step up to the cap (a
#: converging VIN's cap of passes) and would refuse the 64x64 evaluations, which take minutes; the GPPN's 16x16
#: stage estimates its held-out evaluations at 2e13 multiply-adds (the default limit: 1e13)
WORK_ENV = {"IQL_TORCH_MAX_WORK": "1e15"}


def timed(cmd: list[str], env: dict | None = None) -> dict:
    """Run ``cmd`` (stdout, stderr passed through); ``{"cpu_s", "wall_s"}`` of the child. Raises on failure.

    Example:
        >>> sorted(timed([sys.executable, "-c", "pass"]))
        ['cpu_s', 'wall_s']
    """
    before, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env=None if env is None else {**os.environ, **env})
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"cpu_s": round(cpu, 1), "wall_s": round(time.perf_counter() - t0, 1)}


def train(net: str, seed: int, out: Path) -> dict:
    """Train (or reuse) ``out``: the recipe with ``net``'s flags; its command, frames, times, held-out figures.

    Example:
        >>> train("vin", 0, Path("/nonexistent/x"))["command"][-4:]  # doctest: +SKIP
        ['--seed', '0', '--out', '/nonexistent/x']
    """
    cmd = ["train-neural", "--recipe", "planner", *NETS[net], "--seed", str(seed), "--quiet", "--out", str(out)]
    stamp = out / "train-time.json"
    if not (stamp.exists() and (out / "checkpoint.pt").exists()):
        times = timed(CLI + cmd, WORK_ENV)
        stamp.write_text(json.dumps(times))
    times = json.loads(stamp.read_text())
    stages = [json.loads((d / "results.json").read_text()) for d in (out / "stage-8x8", out)]
    return {"command": "iql-torch " + " ".join(cmd), **times,
            "frames": sum(_frames(s) for s in stages), "held_out": [_final(s) for s in stages]}


def _frames(res: dict) -> int:
    return int(res["curve"][-1][0]) if res.get("curve") else int(res["settings"]["frames"])


def _final(res: dict) -> dict:
    frames, success, gap = res["curve"][-1][:3]
    return {"frames": int(frames), "success": success, "gap": gap}


def evaluate(net: str, target: str, checkpoint: Path, into: Path, legal: bool = False) -> dict:
    """Evaluate ``checkpoint`` on ``target`` (or read back ``into``); overall, by length, passes, times.

    ``legal``: with ``--vin-legal`` (the value iterations' max over the legal moves only)."""
    cmd = ["evaluate", "--checkpoint", str(checkpoint), *EVALS[target], *(["--vin-legal"] if legal else []),
           "--quiet", "--json", str(into)]
    stamp = into.with_suffix(".time.json")
    if not (into.exists() and stamp.exists()):
        stamp.write_text(json.dumps(timed(CLI + cmd, WORK_ENV)))
    res = json.loads(into.read_text())
    return {"command": "iql-torch " + " ".join(cmd), **json.loads(stamp.read_text()),
            "overall": res["overall"], "by_length": success_by_length(res["rows"], EDGES),
            "vin_passes": res["settings"].get("vin_passes"),
            "longest_solved": max((r["optimum"] for r in res["rows"] if r["reached"]), default=None)}


def summarise(runs: list[dict]) -> dict:
    """Per net and target: each bucket's success rate over the seeds (mean, min, max, seeds), its mean gap.

    Example:
        >>> b = {"bucket": "0-16", "rows": 2, "successes": 1, "success_rate": 0.5, "mean_gap": 0.1}
        >>> ev = {"by_length": [b], "overall": {"success_rate": 0.5, "mean_gap": 0.1, "rows": 2}}
        >>> summarise([{"net": "vin", "seed": 0, "evals": {"m": ev}}])["vin"]["m"]["0-16"]["mean"]
        0.5
    """
    out: dict = {}
    for run in runs:
        for target, ev in run["evals"].items():
            cells = out.setdefault(run["net"], {}).setdefault(target, {})
            for b in [*ev["by_length"], {"bucket": "all", **ev["overall"]}]:
                cell = cells.setdefault(b["bucket"], {"rows": b["rows"], "rates": [], "gaps": []})
                if b["rows"]:
                    cell["rates"].append(b["success_rate"])
                    if b["mean_gap"] is not None:
                        cell["gaps"].append(b["mean_gap"])
    for cells in (c for per in out.values() for c in per.values()):
        for cell in cells.values():
            rates, gaps = cell.pop("rates"), cell.pop("gaps")
            cell.update(seeds=len(rates), mean=statistics.fmean(rates) if rates else None,
                        min=min(rates, default=None), max=max(rates, default=None),
                        gap=statistics.fmean(gaps) if gaps else None)
    return out


#: the tables' names of the nets
LABELS = {"vin": "VIN-Bellman", "gppn": "GPPN", "dilated": "dilated conv", "vin-g1": "VIN-Bellman, gamma 1"}


def table(data: dict, target: str) -> str:
    """The Markdown table of ``target``: a row per net (a VIN's twice: as trained, ``--vin-legal``), a column per
    length bucket (the mean success over the seeds, their range, the mean gap)."""
    buckets = [f"{lo}-{hi}" for lo, hi in zip(EDGES, EDGES[1:])] + [f"{EDGES[-1]}+", "all"]
    rows = [(n, key) for n in data["summary"] for key in (target, f"{target} legal") if key in data["summary"][n]]
    if not rows:
        return ""
    first = data["summary"][rows[0][0]][target]
    shown = [b for b in buckets if first[b]["rows"]]
    lines = ["| net (seeds) | " + " | ".join(f"{b} ({first[b]['rows']})" for b in shown) + " |",
             "| --- |" + " --- |" * len(shown)]
    for net, key in rows:
        cells = data["summary"][net][key]
        name = LABELS.get(net, net) + (", `--vin-legal`" if key != target else "")
        seeds = max(c["seeds"] for c in cells.values())
        lines.append(f"| {name} ({seeds}) | " + " | ".join(_cell(cells[b]) for b in shown) + " |")
    return "\n".join(lines)


def train_table(data: dict) -> str:
    """The Markdown table of the training runs: frames, CPU and wall seconds, each stage's held-out success."""
    lines = ["| net, seed | frames | CPU | wall | held-out 8x8 (gap) | held-out 16x16 (gap) |", "| --- |" + " --- |" * 5]
    for r in data["runs"]:
        t = r["train"]
        cpu = f"{t['cpu_s']:.0f} s" if t.get("cpu_s") is not None else "–"
        held = [f"{h['success']:.3f} ({100 * h['gap']:.1f} %)" for h in t["held_out"]]
        lines.append(f"| {LABELS.get(r['net'], r['net'])}, {r['seed']} | {t['frames']} | {cpu} | {t['wall_s']:.0f} s | {held[0]} | {held[1]} |")
    return "\n".join(lines)


def values_table(data: dict) -> str:
    """The Markdown table of ``value_floor``: a row per run, mode and length bucket."""
    lines = ["| run | V iterations | optimal length | rows | first move optimal | V at the start | "
             "discounted unit cost | V on blocked cells |", "| --- |" + " --- |" * 7]
    for name, modes in data.get("value_floor", {}).items():
        for mode, rows in modes.items():
            for b in rows:
                lines.append(f"| {name} | {mode} | {b['bucket']} | {b['rows']} | {b['first_move_optimal']} | "
                             f"{b['v_start']:.1f} | {b['v_discounted']:.1f} | {b['v_blocked']:.1f} |")
    return "\n".join(lines)


def _cell(c: dict) -> str:
    if c["mean"] is None:
        return "–"
    lo, hi = f"{100 * c['min']:.0f}", f"{100 * c['max']:.0f}"
    spread = f" ({lo}-{hi})" if c["seeds"] > 1 and lo != hi else ""
    gap = f", gap {100 * c['gap']:.1f} %" if c["gap"] is not None else ""
    return f"{100 * c['mean']:.1f} %{spread}{gap}"


def value_floor(checkpoint: str, map_name: str = "maze-32-32-2", legal: bool = False) -> list[dict]:
    """A VIN checkpoint's converged values at each scenario row's start, by optimal length (:data:`VALUE_EDGES`).

    Per bucket: ``rows``, ``first_move_optimal`` (the greedy legal move at the start lies on a shortest path),
    the medians of ``v_start`` (V at the start, the agent there), ``v_discounted`` (``-(1 - g^d) / (1 - g)``:
    a unit cost a move over the optimal length d, discounted by the net's g) and ``v_blocked`` (V over the
    blocked cells). ``legal``: with :meth:`~iql_torch.rl.VINQ.legal_moves`.
    """
    import torch

    from iql_torch.core.grid import action_deltas
    from iql_torch.experiments import load_policy
    from iql_torch.rl.planners import legal_moves
    from iql_torch.rl.pool_env import map_channels
    from iql_torch.world import distance_to_goal, load_shipped

    policy = load_policy(checkpoint).until_converged()
    if legal:
        policy.legal_moves()
    grid, rows = load_shipped(map_name)
    W, g = grid.width, policy.module.discount
    dist = distance_to_goal(grid, [r.goal for r in rows])
    moves = legal_moves(grid.obstacles[None], 8)[0]
    dr, dc = action_deltas(8)
    found = []
    for i, r in enumerate(rows):
        (sx, sy), d = r.start, float(dist[i, r.start[1], r.start[0]])
        x = map_channels(grid.obstacles[None], torch.tensor([r.goal[1] * W + r.goal[0]]),
                         torch.tensor([sy * W + sx])).float()
        with torch.no_grad():
            q, v = policy.module.plan(x)
            av = policy.module.head(q[0, :, sy, sx])
        best = max((a for a in range(8) if moves[a, sy, sx]), key=lambda a: float(av[a]))
        ny, nx = sy + int(dr[best]), sx + int(dc[best])
        step = math.hypot(int(dr[best]), int(dc[best]))
        found.append({"d": d, "ok": abs(step + float(dist[i, ny, nx]) - d) < 1e-6, "v": float(v[0, sy, sx]),
                      "vd": -(1 - g ** d) / (1 - g) if g < 1 else -d, "vb": float(v[0][grid.obstacles].median())})
    out = []
    for lo, hi in zip(VALUE_EDGES, [*VALUE_EDGES[1:], math.inf]):
        b = [f for f in found if lo <= f["d"] < hi]
        if b:
            out.append({"bucket": f"{lo}-{hi}" if hi < math.inf else f"{lo}+", "rows": len(b),
                        "first_move_optimal": sum(f["ok"] for f in b),
                        **{k: round(statistics.median(f[s] for f in b), 2) for k, s in
                           (("v_start", "v"), ("v_discounted", "vd"), ("v_blocked", "vb"))}})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nets", default="vin,gppn,dilated", help=f"comma-separated, from {', '.join(NETS)}")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--evals", default=",".join(EVALS), help=f"comma-separated, from {', '.join(EVALS)}")
    ap.add_argument("--out", default="runs/long-horizon", help="the run folders and evaluation JSONs (reused)")
    ap.add_argument("--json", default="results/neural-long-horizon.json")
    ap.add_argument("--table", metavar="JSON", help="no runs: print the tables of this JSON")
    ap.add_argument("--values", metavar="RUN,RUN", help="no runs: value_floor on maze-32-32-2 of these run folders "
                    "under --out (e.g. vin-seed0), as trained and with --vin-legal, into --json's value_floor")
    args = ap.parse_args(argv)
    if args.table:
        data = json.loads(Path(args.table).read_text())
        print(f"training\n\n{train_table(data)}\n")
        if data.get("value_floor"):
            print(f"values\n\n{values_table(data)}\n")
        for target in EVALS:
            if (text := table(data, target)):
                print(f"{target}\n\n{text}\n")
        return 0
    if args.values:
        data = json.loads(Path(args.json).read_text())
        for name in args.values.split(","):
            ck = str(Path(args.out) / name / "checkpoint.pt")
            data.setdefault("value_floor", {})[name] = {"as trained": value_floor(ck), "legal": value_floor(ck, legal=True)}
            for key, rows in data["value_floor"][name].items():
                print(name, key, *rows, sep="\n  ")
        Path(args.json).write_text(json.dumps(data, indent=1) + "\n")
        return 0
    nets, seeds, targets = args.nets.split(","), [int(s) for s in args.seeds.split(",")], args.evals.split(",")
    for name, known in (("--nets", NETS), ("--evals", EVALS)):
        bad = [x for x in (nets if name == "--nets" else targets) if x not in known]
        if bad:
            ap.error(f"{name}: unknown {', '.join(bad)}; choose from {', '.join(known)}")
    out, runs = Path(args.out), []
    for net in nets:
        for seed in seeds:
            where = out / f"{net}-seed{seed}"
            run = {"net": net, "seed": seed, "train": train(net, seed, where), "evals": {}}
            for target in targets:
                into = where / f"eval-{target.replace(':', '_')}.json"
                run["evals"][target] = evaluate(net, target, where / "checkpoint.pt", into)
                if net in VIN_NETS:
                    run["evals"][f"{target} legal"] = evaluate(net, target, where / "checkpoint.pt",
                                                               into.with_name(into.stem + "-legal.json"), legal=True)
            runs.append(run)
            _write(args.json, runs)
    print(f"wrote {args.json} ({len(runs)} runs of this call)")
    return 0


def _write(path: str, runs: list[dict]) -> None:
    """Write ``runs`` and the runs of ``path`` for other (net, seed) pairs, ordered by net and seed."""
    import torch

    new = {(r["net"], r["seed"]) for r in runs}
    old = json.loads(Path(path).read_text())["runs"] if Path(path).exists() else []
    order = list(NETS)
    runs = sorted([r for r in old if (r["net"], r["seed"]) not in new] + runs,
                  key=lambda r: (order.index(r["net"]), r["seed"]))

    data = {"settings": {"machine": f"{platform.machine()}, {platform.processor() or 'cpu'}; one thread per command",
                         "torch": torch.__version__, "edges": list(EDGES), "nets": NETS, "evals": EVALS},
            "runs": runs, "summary": summarise(runs)}
    if Path(path).exists() and "value_floor" in (before := json.loads(Path(path).read_text())):
        data["value_floor"] = before["value_floor"]
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(data, indent=1) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())

"""Markdown tables from a ``throughput.py --json`` file (what docs/performance.md shows).

Usage: ``python benchmarks/report.py benchmarks/results/cpu-2core.json``
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict


def rate(x: float) -> str:
    if x != x:  # nan
        return "–"
    if x >= 1e6:
        return f"{x / 1e6:.2f} M"
    if x >= 1e3:
        return f"{x / 1e3:.1f} k"
    return f"{x:.0f}"


def main(path: str) -> int:
    data = json.load(open(path))
    recs = data["records"]
    m = data["machine"]
    print(f"Machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']}, Python {m['python']}, "
          f"load average at start {m['load_average'][0]:.1f}, {m['date']}.\n")
    plain = {r["algo"]: r for r in recs if r["section"] == "plain"}
    if plain:
        print("Baseline (plain Python, one env, to the stop rule or 3000 episodes):\n")
        print("| algo | env-steps/s | seconds per run |")
        print("| --- | --- | --- |")
        for a, r in plain.items():
            print(f"| {a} | {rate(r['env_steps_per_s'])} | {r['seconds']:.2f} |")
        print()
    fused = [r for r in recs if r["section"] in ("torch", "native")]
    if fused:
        batches = sorted({r["batch"] for r in fused})
        cell = defaultdict(dict)
        for r in fused:
            ratio = r.get("ratio_vs_baseline")
            cell[(r["algo"], r["driver"])][r["batch"]] = (
                f"{rate(r['env_steps_per_s'])} ({ratio:.1f}x)" if ratio else rate(r["env_steps_per_s"]))
        print("Fused trainer, env-steps/s (median of repeats; in brackets: x the plain loop of the same algorithm):\n")
        print("| algo | driver | " + " | ".join(f"B={b}" for b in batches) + " |")
        print("| --- | --- | " + " | ".join("---" for _ in batches) + " |")
        for (a, d), row in cell.items():
            print(f"| {a} | {d} | " + " | ".join(row.get(b, "") for b in batches) + " |")
        print()
        print("Memory, MB: the trainer's tensors (torch loop) / the peak resident-set growth during the run "
              "(– where it stayed within memory the process already held):\n")
        print("| algo | driver | " + " | ".join(f"B={b}" for b in batches) + " |")
        print("| --- | --- | " + " | ".join("---" for _ in batches) + " |")
        mem = defaultdict(dict)
        for r in fused:
            st = r.get("state_mb", float("nan"))
            st = f"{st:.0f}" if st == st else ""
            pk = f"{r['peak_mem_mb']:.0f}" if r["peak_mem_mb"] >= 1 else "–"
            mem[(r["algo"], r["driver"])][r["batch"]] = f"{st} / {pk}" if st else pk
        for (a, d), row in mem.items():
            print(f"| {a} | {d} | " + " | ".join(row.get(b, "") for b in batches) + " |")
        print()
    rl = [r for r in recs if r["section"] == "torchrl"]
    if rl:
        batches = sorted({r["batch"] for r in rl})
        cell = defaultdict(dict)
        for r in rl:
            cell[r["driver"]][r["batch"]] = rate(r["env_steps_per_s"])
        print("TorchRL path, env-steps/s:\n")
        print("| driver | " + " | ".join(f"B={b}" for b in batches) + " |")
        print("| --- | " + " | ".join("---" for _ in batches) + " |")
        for d, row in cell.items():
            print(f"| {d} | " + " | ".join(row.get(b, "") for b in batches) + " |")
        print()
    env = [r for r in recs if r["section"] == "env"]
    if env:
        base = {(r["algo"], r["batch"]): r["env_steps_per_s"] for r in recs if r["section"] == "torch"}
        print("Allocator settings (fresh process each), fused torch loop, env-steps/s (x the default run):\n")
        print("| algo | setting | B | env-steps/s | x default |")
        print("| --- | --- | --- | --- | --- |")
        for r in env:
            b0 = base.get((r["algo"], r["batch"]))
            x = f"{r['env_steps_per_s'] / b0:.2f}" if b0 else "–"
            print(f"| {r['algo']} | {r['driver'].split('+', 1)[1]} | {r['batch']} | {rate(r['env_steps_per_s'])} | {x} |")
        print()
    rep = [r for r in recs if r["section"] == "reproduce"]
    if rep:
        print("`iql-torch reproduce` (90 runs), subprocess wall time:\n")
        print("| command | episodes | wall s (median) | training s |")
        print("| --- | --- | --- | --- |")
        for r in rep:
            print(f"| `{r['command']}` | {r['episodes']} | {r['wall_s']:.2f} | {r['train_s']:.2f} |")
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))

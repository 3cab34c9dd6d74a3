"""Reproduce the paper's Table I with the Python API -- a script to read top to bottom.

30 seeds each of CQL, SARSA and IQL on the reconstructed 25x25 map of the paper, all 90
runs in ONE batch. The same thing, with files and figures, is ``iql-torch reproduce``.

    .venv/bin/python examples/reproduce_table1.py                 # the paper's setting (21 s here)
    .venv/bin/python examples/reproduce_table1.py --seeds 5 --episodes 1000   # a quick look
"""

import argparse
import statistics

from iql_torch.experiments import MAIN_ALGOS, PAPER_TABLE1, ReproduceSettings
from iql_torch.learn import ALGOS
from iql_torch.train import TrainSettings, train_tabular
from iql_torch.world import GridProblem, load_shipped, path_length, render_ascii, shortest_path

# the defaults are the library's: 30 seeds (ReproduceSettings), 3000 episodes (TrainSettings)
parser = argparse.ArgumentParser()
parser.add_argument("--seeds", type=int, default=ReproduceSettings().seeds, help="runs per algorithm")
parser.add_argument("--episodes", type=int, default=TrainSettings().max_episodes, help="episode budget per run")
parser.add_argument("--backend", default="auto", help="auto | torch | native (same numbers)")
args = parser.parse_args()

# 1. The map and the task: the first row of the map's scenario file gives start and goal.
grid_map, scenarios = load_shipped("paper-25-25")
start, goal = scenarios[0].start, scenarios[0].goal
best = shortest_path(grid_map, start, goal)  # the exact optimum, for reference
print(f"{grid_map.name}: start {start}, goal {goal}, optimum {path_length(best):.3f} ({len(best) - 1} moves)")

# 2. One batch: env k * seeds + i runs algorithm k with seed i, so run i of every
#    algorithm sees the same seed (paired runs).
algos = list(MAIN_ALGOS)  # cql, sarsa, iql
configs = [ALGOS[a] for a in algos for _ in range(args.seeds)]  # the shipped alpha, gamma and Q0
seeds = [i for _ in algos for i in range(args.seeds)]
problem = GridProblem.build(grid_map, starts=start, goals=goal, batch_size=len(configs))  # octile rewards

# 3. Train everything at once. The stop rule (TrainSettings' repeat, 10 as in the paper):
#    the same successful path 10 times in a row.
#    (TorchLoop(problem, configs, settings, seed=seeds).run() is the pure-torch path.)
#    On the native backend each algorithm's runs form one sub-batch (`groups`), which gives
#    per-algorithm times; the numbers are the same however the batch is split.
settings = TrainSettings(max_episodes=args.episodes)
groups = [list(range(k * args.seeds, (k + 1) * args.seeds)) for k in range(len(algos))]
result = train_tabular(problem, configs, settings, seed=seeds, backend=args.backend, groups=groups)
print(f"trained {len(configs)} runs in {result.wall_time:.2f} s on the {result.backend} backend")

# 4. Table I: final path of the greedy policy, episodes at convergence, time per run.
paper = {a: (f"{p['final_path']}", "failed" if p["episodes"] is None else f"{p['episodes']}", f"{p['time_s']:g} s")
         for a, p in PAPER_TABLE1.items()}
print(f"{'':6} {'path (moves)':>13} {'path (octile)':>14} {'episodes':>14} {'conv.':>6} {'ms/run':>7}   paper")
for k, algo in enumerate(algos):
    idx = range(k * args.seeds, (k + 1) * args.seeds)
    reached = [i for i in idx if bool(result.greedy.reached[i])]
    moves = [int(result.greedy.moves[i]) for i in reached]
    octile = [float(result.greedy.octile[i]) for i in reached]
    conv = [int(result.metrics["converged_episode"][i]) for i in idx if bool(result.metrics["converged"][i])]
    ms = 1000 * result.wall_per_env(idx)  # amortized over the batch
    ep = f"{statistics.fmean(conv):.0f}" if conv else "-"
    path_m = f"{statistics.fmean(moves):.2f}" if moves else "-"
    path_o = f"{statistics.fmean(octile):.2f}" if octile else "-"
    print(f"{algo:6} {path_m:>13} {path_o:>14} {ep:>14} {len(conv):>3}/{args.seeds:<2} {ms:7.1f}   "
          f"{' / '.join(paper[algo])}")

# 5. One learned path (IQL, seed 0), drawn as text.
iql_seed0 = 2 * args.seeds
print(render_ascii(grid_map, start=start, goal=goal, paths=[result.greedy.path(iql_seed0, grid_map.width)]))

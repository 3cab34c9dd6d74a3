"""The TorchRL-native pipeline, step by step: env, transforms, policy, Collector, learner.

Trains CQL and IQL side by side on a shipped Moving AI map with TorchRL pieces only, then
checks that the fused trainer gives exactly the same Q-tables for the same seeds.

    .venv/bin/python examples/torchrl_collector.py     # progress on stderr, then the checks
"""

import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type

from iql_torch.experiments import ProgressBar
from iql_torch.learn import ALGOS
from iql_torch.rl import GridWorldEnv, make_pipeline
from iql_torch.world import load_shipped
from iql_torch.train import TorchLoop, TrainSettings

torch.set_num_threads(1)

# 1. the environment: 4 envs on one map, each with its own start/goal scenario row
grid, scenarios = load_shipped("empty-8-8")
rows = scenarios[4:8]
env = GridWorldEnv(grid, starts=[r.start for r in rows], goals=[r.goal for r in rows], reward="octile")
env.set_seed(0)  # env b draws from the stream seeded 0 + b

# 2. the pipeline: TransformedEnv(EpisodeTracking) + TabularQ -> Exploration, and Backtracking,
# which cuts the collected data into whole episodes (the chains the learner sweeps)
# alpha = 0.5 (not the paper's 0.1) so that this demo converges within 800 episodes; the whole
# script took 120 s on a 2-core shared VM with other jobs running (a Collector step costs ~10 ms)
algos = [ALGOS["cql"].replace(alpha=0.5)] * 2 + [ALGOS["iql"].replace(alpha=0.5)] * 2
settings = TrainSettings(max_episodes=800)
pipe = make_pipeline(env, algos, settings)
print(pipe.env.transform)
print(pipe.policy)

# 3. collect one step of every env per batch and learn from it online
collector = Collector(pipe.env, pipe.policy, frames_per_batch=env.batch_size[0], total_frames=-1,
                      auto_register_policy_transforms=False)  # the tabular policy needs no InitTracker
tracker = pipe.tracking.tracker
bar = ProgressBar("collector", lines=10)  # on stderr: the episode budget used, averaged over the envs
for i, td in enumerate(collector):
    chains = pipe.learner.update(td)  # TD updates, then reverse sweeps of chains that reached the goal
    # (chains: every episode that ended in this batch, whole, e.g. for ReplayBuffer.extend)
    if bool(tracker.finished.all()):
        break
    if i % 500 == 0:
        used = torch.where(tracker.finished, 1.0, (tracker.episode - 1) / settings.max_episodes)
        bar(float(used.mean()), f"batch {i}, runs finished {int(tracker.finished.sum())}/{len(rows)}")
bar(1.0, f"batch {i + 1}, runs finished {int(tracker.finished.sum())}/{len(rows)}")
bar.close()
collector.shutdown()
print(f"{i + 1} collector batches; converged at episode {tracker.converged_episode.tolist()}")

# 4. the greedy policy, evaluated with TorchRL's exploration switch
with set_exploration_type(ExplorationType.DETERMINISTIC):
    td = pipe.env.rollout(200, pipe.policy, break_when_any_done=False)
hit = td["next", "terminated"].squeeze(-1)
moves = [int(h.nonzero()[0]) + 1 if bool(h.any()) else None for h in hit]
print("greedy moves to the goal:", moves, "optimal octile lengths:", [r.optimal_length for r in rows])

# 5. the fused trainer: same seeds, same numbers
fused = TorchLoop(env.problem, algos, settings, seed=0).run()
print("fused trainer gives the same Q-tables:", torch.equal(fused.q, pipe.q.table))

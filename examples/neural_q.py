"""Goal-conditioned neural Q-learning on a shipped map, with TorchRL's parts and the library's.

A batch of envs draws a (start, goal) pair per episode from the training pairs; a small MLP
Q(position, goal, .) acts epsilon-greedily inside a TorchRL ``Collector``; ``Backtracking``
turns each collected batch into whole episodes (chains), which a ``NeuralLearner`` stores
and learns from (DQN, or the Episodic Backward Update with ``--algo ebu``). At the end the
greedy policy runs once from every held-out pair, pairs it never trained on, and the
script prints how often it reaches the goal (against a random policy) and how far its
paths are from the planner's optimum.

    .venv/bin/python examples/neural_q.py [--algo dqn|ebu] [--frames 64000] [--seed 0]

Seen here (seed 0, the defaults): dqn 1.00 on the held-out pairs (random policy 0.41), mean
optimality gap 0.081; ebu 1.00, gap 0.112; each run took 134-150 s on a 2-core shared VM
with other jobs running (the time depends on the machine).

``iql_torch.rl.train_neural`` (and ``iql-torch train-neural``) is this loop with
checkpoints, exact resume, loggers and a progress bar.
"""

import argparse

import torch
from torchrl.collectors import Collector

from iql_torch import TrainSettings, load_shipped
from iql_torch.rl import (FrameEpsilon, GoalMLP, GridWorldEnv, NeuralLearner, evaluate_greedy, make_pipeline,
                          random_success_rate)
from iql_torch.train import DQN, EBU
from iql_torch.world import split_pairs

parser = argparse.ArgumentParser()
parser.add_argument("--algo", choices=["dqn", "ebu"], default="dqn")
parser.add_argument("--frames", type=int, default=64_000, help="env steps in all (a multiple of 64)")
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()
torch.set_num_threads(1)
torch.manual_seed(args.seed)
algo = DQN() if args.algo == "dqn" else EBU()  # the driver's defaults: lr, gamma, batch sizes, ...

# 1. the map and its (start, goal) pairs: 64 held out, every other valid pair trains
grid, _ = load_shipped("empty-8-8")
train_pairs, eval_pairs = split_pairs(grid, n_eval=64, seed=0)
max_steps = 4 * (grid.height + grid.width)

# 2. the env (one pair per env per episode), a goal-conditioned network, exploration over frames
B = 16
env = GridWorldEnv(grid, pairs=train_pairs, batch_size=B, max_steps=max_steps, seed=args.seed)
net = GoalMLP(grid.height, grid.width, env.n_actions, hidden=(128, 128))
explore = FrameEpsilon(1.0, 0.05, decay_steps=0.5 * args.frames / B, batch=B, width=grid.width)
pipe = make_pipeline(env, "cql", TrainSettings(max_episodes=2**62, stop_on_converge=False, history=False),
                     q_module=net, exploration=explore, backtracking=True)

# 3. the learner: a replay buffer of transitions (dqn) or whole episodes (ebu), a target net
learner = NeuralLearner(net, **algo.learner_kwargs(), max_len=max_steps, seed=args.seed)

# 4. collect, cut the batch into ended episodes, learn
collector = Collector(pipe.env, pipe.policy, frames_per_batch=4 * B, total_frames=args.frames,
                      auto_register_policy_transforms=False, track_traj_ids=False)
for td in collector:                      # td: [B, 4] (envs x steps)
    learner.extend(pipe.backtracking(td))  # every episode that ended in td, whole
    if learner.ready():
        for _ in range(algo.updates_per_batch):
            learner.update()
collector.shutdown()

# 5. the greedy policy on the held-out pairs (env.rollout under ExplorationType.DETERMINISTIC)
ev = evaluate_greedy(grid, eval_pairs, pipe.policy, max_steps=max_steps)
rand = random_success_rate(grid, eval_pairs, max_steps=max_steps, seed=args.seed, repeats=4)
print(f"{args.algo}, {args.frames} frames: greedy success on {len(eval_pairs)} held-out pairs {ev.success:.2f} "
      f"(random policy {rand:.2f}); mean optimality gap of the successes {ev.gap:.3f}")

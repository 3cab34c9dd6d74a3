"""Neural Q-learning with the paper's backtracking idea, inside the TorchRL pipeline.

The tabular pieces carry over unchanged: the batched ``GridWorldEnv``, the
``EpisodeTracking`` transform (episode index, visit counts for the exploration module) and
``Backtracking`` (the memory matrix M, applied to the collected data). Only the Q-table is
swapped for a small goal-conditioned network. Learning is online DQN (a target network, one
gradient step per collected batch) plus the backtracking sweep: when an env reaches the goal,
its whole chain comes back from ``Backtracking``, is swept last transition first, and each
position gets one gradient step towards ``r + gamma * max_a Q(s', a)`` computed with the
just-updated network, so the goal's reward travels back along the chain in one sweep.

    .venv/bin/python examples/neural_backtracking.py [--steps 2000] [--no-backtracking]

Seen here (seed 0, 2000 batches of 16 env-steps): with backtracking the greedy path is
optimal (12.83) at the end (the run took 162 s on a 2-core shared VM with other jobs
running; the time depends on the machine); without it, after the same number of env steps,
the greedy policy does not reach the goal yet.
"""

import argparse

import torch
import torch.nn.functional as F
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from iql_torch.core.explore import Schedule, masked_argmax
from iql_torch.core.grid import step_cells
from iql_torch.rl import GridWorldEnv
from iql_torch.world import GridMap
from iql_torch.rl import Backtracking, EpisodeTracking, EpsilonGreedy
from iql_torch.world import shortest_path_lengths
from iql_torch.train import TrainSettings

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=2000, help="collector batches (one step of every env each)")
parser.add_argument("--no-backtracking", action="store_true")
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()
torch.manual_seed(args.seed)
torch.set_num_threads(1)

GRID = GridMap.from_ascii(
    """
........
..####..
.....#..
.###.#..
...#....
.#.#.##.
.#......
.#......
"""
)
B, START, GOAL = 16, (0, 0), (7, 7)
S, A, W = GRID.n_cells, 8, GRID.width
GAMMA = 0.99

env = GridWorldEnv(GRID, starts=START, goals=GOAL, batch_size=[B], seed=args.seed)
tracking = EpisodeTracking.for_env(env, TrainSettings(max_episodes=10**6, stop_on_converge=False, history=False))
backtracking = Backtracking(torch.ones(B, dtype=torch.bool), capacity=int(env.problem.max_steps.max()))
tenv = TransformedEnv(env, tracking)


class QNet(nn.Module):
    """Q(s, g, .) from one-hot cell and goal."""

    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(2 * S, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, A))

    def forward(self, observation, goal):
        goal_cell = goal[..., 1] * W + goal[..., 0]
        x = torch.cat([F.one_hot(observation, S), F.one_hot(goal_cell, S)], -1).float()
        return self.net(x)


qnet = QNet()
target = QNet()
target.load_state_dict(qnet.state_dict())
opt = torch.optim.Adam(qnet.parameters(), lr=1e-3)
q_module = TensorDictModule(qnet, in_keys=["observation", "goal"], out_keys=["action_value"])
explore = EpsilonGreedy(Schedule("multiplicative", eps0=1.0, eps_min=0.05, decay=0.97), batch=B, width=W)
policy = TensorDictSequential(q_module, explore)
legal_table = env.problem.tables.legal


def td_step(s, g, a, r, s2, terminal, net_for_target):
    """One gradient step of Q(s, a) towards r + gamma * max_a' Q(s', a') (legal moves only)."""
    with torch.no_grad():
        nq = net_for_target(s2, g).masked_fill(~legal_table[0, s2], float("-inf")).amax(-1)
        y = r + GAMMA * torch.where(terminal, torch.zeros_like(nq), nq)
    q = qnet(s, g).gather(-1, a.unsqueeze(-1)).squeeze(-1)
    loss = F.smooth_l1_loss(q, y)
    opt.zero_grad()
    loss.backward()
    opt.step()


collector = Collector(tenv, policy, frames_per_batch=B, total_frames=B * args.steps,
                      auto_register_policy_transforms=False)
goal_t = torch.tensor([GOAL] * B)
sweeps = 0
for i, td in enumerate(collector):
    chains = backtracking(td)  # the episodes that ended in this batch, whole
    td = td[:, 0]
    nxt = td["next"]
    # online DQN step on this batch of transitions
    td_step(td["observation"], td["goal"], td["action"], nxt["reward"].squeeze(-1), nxt["observation"],
            nxt["terminated"].squeeze(-1), target)
    # backtracking: sweep finished chains in reverse with the current network
    goal_ids = chains["episode_id"][chains["next", "terminated"].reshape(-1)]
    if not args.no_backtracking and goal_ids.numel():
        c = chains[torch.isin(chains["episode_id"], goal_ids)]
        for k in range(int(c["chain_step"].max()), -1, -1):  # one chain position at a time, last first
            m = c["chain_step"] == k
            td_step(c["observation"][m], c["goal"][m], c["action"][m], c["next", "reward"][m].reshape(-1),
                    c["next", "observation"][m], c["next", "terminated"][m].reshape(-1), qnet)
        sweeps += goal_ids.numel()
    if i % 200 == 0:
        target.load_state_dict(qnet.state_dict())
collector.shutdown()

# evaluate the greedy policy from the start
cell = torch.tensor([START[1] * W + START[0]])
length, reached = 0.0, False
with torch.no_grad():
    for _ in range(S):
        a = masked_argmax(qnet(cell, goal_t[:1]), legal_table[0, cell])
        cell, bumped, moved = step_cells(env.problem.tables, torch.zeros(1, dtype=torch.long), cell, a)
        length += float(moved)
        if int(cell) == GOAL[1] * W + GOAL[0]:
            reached = True
            break
optimum = float(shortest_path_lengths(GRID, [START], [GOAL])[0])
print(f"episodes per env: {tracking.tracker.episode.float().mean():.0f}, chains swept: {sweeps}")
print(f"greedy path reaches the goal: {reached}, length {length:.3f} (optimum {optimum:.3f})")

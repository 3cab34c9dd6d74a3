"""Watkins Q(lambda) with replacing traces (``AlgoConfig.trace_lambda``, :mod:`iql_torch.core.traces`).

Checked against a hand-computed chain, against a plain sequential dict-based reference on a
random walk, across the torch loop's modes, the native backend and the TorchRL pipeline, and
through a checkpoint taken mid-episode; lambda = 0 is plain Q-learning bit for bit.
"""

import math
import random

import numpy as np
import pytest
import torch

from iql_torch.core.traces import TRACE_CUTOFF, trace_weights, trace_window
from iql_torch.learn import ALGOS, AlgoConfig, TDLearner
from iql_torch.rl import GridWorldEnv, train_torchrl
from iql_torch.train import TorchLoop, TrainSettings, native, train_tabular
from iql_torch.train.checkpoint import validate_state
from iql_torch.world import GridProblem

from helpers import MAZE, assert_same_result

needs_native = pytest.mark.skipif(not native.available(), reason=f"native trainer unavailable: {native.load_error()!r}")

CQL9 = ALGOS["cql"].replace(name="cql-l0.9", trace_lambda=0.9)
IQL9 = ALGOS["iql"].replace(name="iql-l0.9", trace_lambda=0.9)
SETTINGS = TrainSettings(max_episodes=15, repeat=3)
SHORT = TrainSettings(max_episodes=8, repeat=3)


def _maze(batch):
    return GridProblem.build(MAZE, starts=(0, 0), goals=(5, 4), batch_size=batch)


# -- (1) lambda = 0 is plain Q-learning -------------------------------------------------------

@pytest.mark.parametrize("backend", ["torch", pytest.param("native", marks=needs_native)])
def test_lambda_zero_is_plain_q_learning_bit_for_bit(backend):
    zero = [ALGOS[n].replace(trace_lambda=0.0) for n in ("cql", "iql")]
    p = _maze(2)
    r0 = train_tabular(p, zero, SHORT, seed=4, backend=backend)
    r1 = train_tabular(p, ["cql", "iql"], SHORT, seed=4, backend=backend)
    assert_same_result(r0, r1)
    t0 = TorchLoop(p, zero, SHORT, seed=4)
    t1 = TorchLoop(p, ["cql", "iql"], SHORT, seed=4)
    assert t0.learner.trace is None and t0.state_dict().keys() == t1.state_dict().keys()  # no new state


# -- (2) a hand-computed chain -----------------------------------------------------------------

def test_hand_computed_chain_with_a_revisit_and_a_cut():
    # 4 cells in a row (3: the goal), 2 actions (0: east, 1: west), reward -1 a step, Q0 = 0.
    # alpha = 0.5, gamma = 0.9, lambda = 0.5: w[k] = 0.45 ** k, so w[1] = 0.45, w[2] = 0.2025.
    ln = TDLearner([AlgoConfig(alpha=0.5, gamma=0.9, trace_lambda=0.5)], memory_capacity=10, n_cells=4)
    q = torch.zeros(1, 4, 2)
    legal = torch.ones(1, 2, dtype=torch.bool)

    def step(s, a, s2, goal=False):
        t = lambda v: torch.tensor([v])  # noqa: E731
        ln.observe(q, t(True), t(s), t(a), t(-1.0), t(s2), t(goal), t(False), legal, t(0.0), legal_here=legal)
        return [[round(v, 6) for v in row] for row in q[0].tolist()]

    # 1: (0, E) -> 1, greedy (ties). target -1 + 0.9 * 0 = -1, delta -1: Q(0,E) = 0.5 * -1 = -0.5
    assert step(0, 0, 1) == [[-0.5, 0], [0, 0], [0, 0], [0, 0]]
    # 2: (1, W) -> 0, greedy. target -1 + 0.9 * max(-0.5, 0) = -1, delta -1: Q(1,W) = -0.5;
    #    (0,E) of age 1: -0.5 + 0.5 * -1 * 0.45 = -0.725
    assert step(1, 1, 0) == [[-0.725, 0], [0, -0.5], [0, 0], [0, 0]]
    # 3: (0, W) -> 0 (a bump), greedy: Q(0,.) = (-0.725, 0). target -1 + 0.9 * 0 = -1, delta -1: Q(0,W) = -0.5;
    #    revisit of 0: (0,E) left the trace (replacing; accumulating would add -0.5 * 0.2025);
    #    (1,W) of age 1: -0.5 - 0.225 = -0.725
    assert step(0, 1, 0) == [[-0.725, -0.5], [0, -0.725], [0, 0], [0, 0]]
    # 4: (0, E) -> 1 is NOT greedy (-0.725 < -0.5): the trace is cut. target -1 + 0.9 * max(0, -0.725) = -1,
    #    delta -1 + 0.725 = -0.275: Q(0,E) = -0.725 - 0.1375 = -0.8625; (0,W), (1,W) untouched
    assert step(0, 0, 1) == [[-0.8625, -0.5], [0, -0.725], [0, 0], [0, 0]]
    # 5: (1, E) -> 2, greedy. delta -1: Q(1,E) = -0.5; (0,E) of age 1 (entered after the cut): -0.8625 - 0.225
    assert step(1, 0, 2) == [[-1.0875, -0.5], [-0.5, -0.725], [0, 0], [0, 0]]
    # 6: (2, E) -> 3, the goal: target -1, delta -1: Q(2,E) = -0.5; (1,E) age 1: -0.725;
    #    (0,E) age 2: -1.0875 - 0.5 * 0.2025 = -1.18875
    assert step(2, 0, 3, goal=True) == [[-1.18875, -0.5], [-0.725, -0.725], [-0.5, 0], [0, 0]]
    # the episode ended: the next step's TD error reaches no earlier pair. (0, W) greedy, target -1 + 0.9 * -0.5
    # = -1.45, delta -0.95: Q(0,W) = -0.975
    assert step(0, 1, 0) == [[-1.18875, -0.975], [-0.725, -0.725], [-0.5, 0], [0, 0]]


def test_window_and_weights():
    assert trace_window(0.45, None) == 9 and 0.45 ** 8 >= TRACE_CUTOFF > 0.45 ** 9
    assert trace_window(0.99 * 0.9, None) == math.ceil(math.log(TRACE_CUTOFF) / math.log(0.891))
    assert trace_window(0.99, 50) == 50 and trace_window(0.0, 50) == 1 and trace_window(1.0, 30) == 30
    w = trace_weights(0.891, 5)
    assert w.dtype == torch.float32 and w.tolist() == torch.tensor([0.891 ** k for k in range(5)],
                                                                   dtype=torch.float64).float().tolist()


# -- (3) a plain sequential reference ----------------------------------------------------------

def _reference_walk(lam, gamma, alpha, cap, steps, n_cells, n_actions):
    """Watkins Q(lambda), replacing traces, one env, dicts and lists, float32 by numpy."""
    f = np.float32
    decay = gamma * lam
    window = trace_window(decay, cap)
    w = [f(decay ** k) for k in range(window)]
    q = {(s, a): f(0.0) for s in range(n_cells) for a in range(n_actions)}
    trace = []  # [state, action, age]
    for s, a, r, s2, legal_s, legal_s2, term, trunc in steps:
        if q[s, a] < max(q[s, b] for b in legal_s):
            trace = []
        best = max(q[s2, b] for b in legal_s2)
        target = f(f(r) + f(0.0)) if term else f(f(r) + f(gamma) * best)
        d = f(alpha) * f(target - q[s, a])
        q[s, a] = f(q[s, a] + d)
        trace = [[ts, ta, age + 1] for ts, ta, age in trace if ts != s and age + 1 < window]
        for ts, ta, age in trace:
            q[ts, ta] = f(q[ts, ta] + f(d * w[age]))
        trace.append([s, a, 0])
        if term or trunc:
            trace = []
    return q


def test_batched_traces_equal_a_sequential_reference_on_a_random_walk():
    p = _maze(1)
    nxt, legal = p.tables.next_cell[0], p.tables.legal[0]
    goal, cap = int(p.goal_cell[0]), 12
    cfgs = [AlgoConfig(alpha=0.5, gamma=0.9, trace_lambda=0.9), AlgoConfig(alpha=0.3, gamma=1.0, trace_lambda=1.0),
            AlgoConfig(alpha=0.7, gamma=0.8, trace_lambda=0.3), AlgoConfig(alpha=0.5, gamma=0.9)]
    b, s_n, a_n = len(cfgs), p.n_cells, p.n_actions
    rng = random.Random(5)
    ln = TDLearner(cfgs, memory_capacity=cap, n_cells=s_n)
    q = torch.zeros(b, s_n, a_n)
    cell, t = [0] * b, [0] * b
    walks = [[] for _ in range(b)]
    greedy_taken = 0
    for _ in range(400):
        acts = []
        for e in range(b):
            moves = legal[cell[e]].nonzero().flatten().tolist()
            if rng.random() < 0.6:  # greedy half the time (ties included), so both branches run
                row = q[e, cell[e]]
                acts.append(max(moves, key=lambda m: (row[m].item(), -m)))
                greedy_taken += 1
            else:
                acts.append(rng.choice(moves))
        a = torch.tensor(acts)
        c = torch.tensor(cell)
        n = nxt[c, a]
        term = n == goal
        t = [x + 1 for x in t]
        trunc = (torch.tensor(t) >= cap) & ~term
        r = torch.full((b,), -1.0)
        ln.observe(q, torch.ones(b, dtype=torch.bool), c, a, r, n, term, trunc, legal[n], torch.zeros(b),
                   legal_here=legal[c])
        for e in range(b):
            walks[e].append((cell[e], acts[e], -1.0, int(n[e]), legal[cell[e]].nonzero().flatten().tolist(),
                             legal[n[e]].nonzero().flatten().tolist(), bool(term[e]), bool(trunc[e])))
        cell = [0 if bool(term[e] | trunc[e]) else int(n[e]) for e in range(b)]
        t = [0 if bool(term[e] | trunc[e]) else t[e] for e in range(b)]
    assert greedy_taken > 100
    for e, c in enumerate(cfgs):
        ref = _reference_walk(c.trace_lambda, c.gamma, c.alpha, cap, walks[e], s_n, a_n)
        want = torch.tensor([[ref[s, a] for a in range(a_n)] for s in range(s_n)])
        assert torch.equal(q[e], want), f"env {e}"
    # the traces mattered: the same walk without them (lambda = 0) ends elsewhere
    plain = _reference_walk(0.0, 0.9, 0.5, cap, walks[0], s_n, a_n)
    assert not torch.equal(q[0], torch.tensor([[plain[s, a] for a in range(a_n)] for s in range(s_n)]))


# -- (4) native == torch; the sync-free mode ----------------------------------------------------

@needs_native
def test_native_equals_torch_with_traces():
    algos = [CQL9, IQL9, "cql", ALGOS["iql"].replace(heuristic=False, trace_lambda=0.5)]
    p = _maze(len(algos))
    rt = TorchLoop(p, algos, SETTINGS, seed=3).run()
    rn = train_tabular(p, algos, SETTINGS, seed=3, backend="native")
    assert_same_result(rt, rn)
    plain = TorchLoop(_maze(2), ["cql", "iql"], SETTINGS, seed=3).run()
    assert not torch.equal(rt.q[:2], plain.q)  # the traces did something


def test_sync_free_mode_equals_host_mode_with_traces():
    p = GridProblem.build(MAZE, starts=None, goals=[(5, 4), (0, 4), (5, 0)], slip_prob=0.1, max_steps=15)
    algos = [CQL9, IQL9, "sarsa"]
    s = TrainSettings(max_episodes=15, repeat=2)
    r0 = TorchLoop(p, algos, s, seed=[1, 2, 3]).run()
    r1 = TorchLoop(p, algos, s, seed=[1, 2, 3], sync_every=3).run()
    assert_same_result(r0, r1)


@pytest.mark.slow  # about 5 s: one torch.compile trace
def test_compiled_block_with_traces_traces_whole_and_gives_the_host_loops_numbers():
    p = _maze(2)
    s = TrainSettings(max_episodes=6, repeat=2)
    r0 = TorchLoop(p, [CQL9, IQL9], s, seed=1).run()
    t = TorchLoop(p, [CQL9, IQL9], s, seed=1, sync_every=4, capture="compile",
                     compile_backend="eager")
    r1 = t.run()
    assert t._captured.captured  # fullgraph: the traces' step has no host sync
    assert_same_result(r0, r1)


# -- (5) the TorchRL pipeline ------------------------------------------------------------------

def test_torchrl_pipeline_equals_fused_trainer_with_traces():
    algos = [CQL9, IQL9]
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), max_steps=20, batch_size=[len(algos)])
    s = TrainSettings(max_episodes=6, repeat=2)
    assert_same_result(train_torchrl(env, algos, s, seed=7),
                       TorchLoop(env.problem, algos, s, seed=7).run())


# -- (6) resume mid-episode ---------------------------------------------------------------------

@pytest.mark.parametrize("sync_every", [0, 4])
def test_resume_mid_episode_is_exact(sync_every):
    p = _maze(2)
    full = TorchLoop(p, [CQL9, IQL9], SHORT, seed=6, sync_every=sync_every).run()
    a = TorchLoop(p, [CQL9, IQL9], SHORT, seed=6, sync_every=sync_every)
    a.run(max_steps=30)
    st = a.state_dict()
    assert bool((st["t"] > 1).any()) and bool((st["learner.trace.count"] > st["learner.trace.start"] + 1).any())
    validate_state("torch", st, p, SHORT)
    b = TorchLoop(p, [CQL9, IQL9], SHORT, seed=6, sync_every=sync_every)
    b.load_state_dict(st)
    assert_same_result(b.run(), full)


# -- (7) bad input -----------------------------------------------------------------------------

def test_bad_input():
    for bad in (-0.1, 1.5, float("nan"), True, "0.5"):
        with pytest.raises(ValueError, match="trace_lambda must be a number in"):
            AlgoConfig(trace_lambda=bad)
    for rule in ("sarsa", "expected_sarsa"):
        with pytest.raises(ValueError, match="Watkins Q\\(lambda\\) traces, a Q-learning method"):
            AlgoConfig(update=rule, trace_lambda=0.5)
    assert AlgoConfig(update="sarsa", trace_lambda=0.0).trace_lambda == 0.0
    with pytest.raises(ValueError, match="needs the step cap"):
        trace_window(1.0, None)
    with pytest.raises(ValueError, match="need n_cells"):
        TDLearner([CQL9], memory_capacity=4)
    ln = TDLearner([CQL9], memory_capacity=4, n_cells=2)
    z, m = torch.tensor([0]), torch.tensor([True])
    with pytest.raises(ValueError, match="legal moves at the current state"):
        ln.observe(torch.zeros(1, 2, 1), m, z, z, torch.tensor([-1.0]), torch.tensor([1]), torch.tensor([False]),
                   torch.tensor([False]), torch.ones(1, 1, dtype=torch.bool), torch.tensor([0.0]))

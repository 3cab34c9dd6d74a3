"""Potential-based reward shaping (``AlgoConfig.shaping``): the shaped reward by hand, Wiewiora's
equivalence with the state-only initialisation Q0 = Phi(s), the same optimal policy as the
octile init, native == torch, pipeline == fused trainer, resume, and refusals."""

import math

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.core.choices import RewardConfig  # noqa: E402
from iql_torch.core.grid import transition, truncated  # noqa: E402
from iql_torch.learn import ALGOS, AlgoConfig, TDLearner, greedy_paths, potential_table  # noqa: E402
from iql_torch.train import TorchLoop, TrainSettings, native, train_tabular  # noqa: E402
from iql_torch.world import GridMap, GridProblem, shortest_path_lengths  # noqa: E402

from helpers import MAZE, assert_same_result as assert_same  # noqa: E402

T, F = True, False


def test_shaped_reward_by_hand_on_a_corridor():
    # 1 x 3 corridor, goal at x = 2, gamma 0.5, octile rewards (straight -1, bump -5):
    # D = 2, 1, 0 straight steps, so Phi = -[D] = -(1 + 0.5), -1, 0
    p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
    cfg = ALGOS["cql"].replace(shaping="octile", gamma=0.5, alpha=0.5)
    assert potential_table(p, [cfg]).tolist() == [[-1.5, -1.0, 0.0]]
    ln = TDLearner([cfg], 4, problem=p)
    sh = lambda r, s, s2, term: ln.shape(torch.tensor([r]), torch.tensor([s]), torch.tensor([s2]),  # noqa: E731
                                         torch.tensor([term])).item()
    assert sh(-1.0, 0, 1, F) == -1.0 + 0.5 * -1.0 + 1.5 == 0.0   # east: the bound is tight
    assert sh(-1.0, 1, 0, F) == -1.0 + 0.5 * -1.5 + 1.0 == -0.75  # west, away from the goal
    assert sh(-6.0, 0, 0, F) == -6.0 + 0.5 * -1.5 + 1.5 == -5.25  # a bump: s' = s
    assert sh(-1.0, 1, 2, T) == -1.0 + 0.0 + 1.0 == 0.0            # into the goal: Phi(goal) = 0
    # two steps of Q-learning: west from 1 (Q(1, W) = 0.5 * -0.75), then east from 0 (bootstraps Q(1, .) max 0)
    q = torch.zeros(1, 3, 8)
    legal = p.tables.legal[0]
    m = torch.tensor([T])
    ln.observe(q, m, torch.tensor([1]), torch.tensor([4]), torch.tensor([-1.0]), torch.tensor([0]),
               torch.tensor([F]), torch.tensor([F]), legal[[0]], torch.tensor([0.0]))
    assert q[0, 1, 4].item() == -0.375
    ln.observe(q, m, torch.tensor([0]), torch.tensor([0]), torch.tensor([-1.0]), torch.tensor([1]),
               torch.tensor([F]), torch.tensor([F]), legal[[1]], torch.tensor([0.0]))
    assert q[0, 0, 0].item() == 0.0 and int((q != 0).sum()) == 1
    # a positive goal reward g adds gamma^(K - 1) g (K moves at least): Phi = -1.5 + 0.5 * 4, -1 + 4
    p4 = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0),
                           reward=[RewardConfig(goal=4.0)])
    assert potential_table(p4, [cfg]).tolist() == [[0.5, 3.0, 4.0]]


def _random_walk(p: GridProblem, n_steps: int, seed: int, max_steps: int = 25):
    """A fixed transition sequence (random headings, illegal ones included) over episodes on
    ``p`` (one env): (cell, action, reward, next cell, terminated, truncated) per step."""
    g = torch.Generator().manual_seed(seed)
    out, cell, t = [], int(p.start_cell[0]), 0
    for k in range(n_steps):
        a = torch.randint(p.n_actions, (1,), generator=g)
        tr = transition(p.tables, p.map_index, torch.tensor([cell]), a, p.goal_cell, p.reward, None,
                        torch.zeros(1, dtype=torch.int64), torch.tensor([k]))
        t += 1
        term = bool(tr.terminated[0])
        trunc = bool(truncated(torch.tensor([t]), torch.tensor([max_steps]), tr.terminated)[0])
        out.append((cell, int(a), float(tr.reward[0]), int(tr.next_cell[0]), term, trunc))
        cell = int(tr.next_cell[0])
        if term or trunc:
            cell, t = int(p.start_cell[0]), 0
    return out


@pytest.mark.parametrize("gamma,reward", [(0.9, None), (0.95, RewardConfig(goal=5.0, bump=-2.0))])
def test_wiewiora_shaping_from_zero_equals_no_shaping_from_the_potential(gamma, reward):
    """Q_shaped(s, a) + Phi(s) == Q_unshaped(s, a) at every step, the unshaped learner started from
    Q0(s, a) = Phi(s), for Q-learning, SARSA, Expected SARSA and IQL's backtracking."""
    kinds = [ALGOS["cql"], ALGOS["sarsa"], ALGOS["cql"].replace(update="expected_sarsa"), ALGOS["iql"]]
    plain = [c.replace(gamma=gamma, alpha=0.3) for c in kinds]
    shaped = [c.replace(shaping="exact") for c in plain]
    b = len(plain)
    p = GridProblem.build(MAZE, starts=(3, 4), goals=(5, 4), batch_size=b,
                          reward="octile" if reward is None else [reward] * b)
    phi = potential_table(p, shaped)
    assert torch.equal(potential_table(p, plain), torch.zeros_like(phi))
    ls, lu = TDLearner(shaped, 30, problem=p, n_cells=p.n_cells), TDLearner(plain, 30, n_cells=p.n_cells)
    qs = torch.zeros(b, p.n_cells, p.n_actions)
    qu = phi.unsqueeze(-1).expand_as(qs).contiguous()
    legal, mi = p.tables.legal, p.map_index
    eps = torch.full((b,), 0.3)
    m = torch.ones(b, dtype=torch.bool)
    rep = lambda v, dt=torch.int64: torch.full((b,), v, dtype=dt)  # noqa: E731
    steps = _random_walk(p, 400, seed=3, max_steps=12)
    assert sum(s[4] for s in steps) >= 3 and sum(s[5] for s in steps) >= 3  # goals and truncations
    for cell, a, r, nxt, term, trunc in steps:
        for ln, q in ((ls, qs), (lu, qu)):
            ln.apply_pending(q, m, rep(cell), rep(a))
            ln.observe(q, m, rep(cell), rep(a), rep(r, torch.float32), rep(nxt), rep(term, torch.bool),
                       rep(trunc, torch.bool), legal[0][rep(nxt)], eps)
            if term:
                ln.sweep(q, torch.tensor([3]), legal, mi)
            if term or trunc:
                ln.forget(m)
        assert torch.allclose(qs + phi.unsqueeze(-1), qu, atol=1e-5, rtol=0)
    assert float((qs - qs[..., :1]).abs().max()) > 0.1  # it learnt something


@pytest.mark.slow  # about 5 s: 300 episodes of 4 envs in the torch loop
def test_shaped_iql_finds_the_octile_inits_optimal_path():
    obs = MAZE.clone()
    m = GridMap(obs, name="maze")
    starts, goals = [(0, 0), (0, 4)], [(5, 4), (5, 0)]
    opt = shortest_path_lengths(m, starts, goals)
    p = GridProblem.build(m, starts=starts * 2, goals=goals * 2)
    algos = [ALGOS["iql"].replace(shaping="octile")] * 2 + [ALGOS["iql"].replace(q_init="octile")] * 2
    res = TorchLoop(p, algos, TrainSettings(max_episodes=300, repeat=5), seed=2).run()
    paths = greedy_paths(res.q, p)
    assert bool(paths.reached.all())
    assert torch.allclose(paths.octile, torch.cat([opt, opt]), atol=1e-9)
    for i in range(2):
        assert paths.path(i, p.width) == paths.path(i + 2, p.width)
    # a shaped Q is Q - Phi: the shaped table itself is not the init's
    assert not torch.equal(res.q[0], res.q[2])


def _mixed():
    p = GridProblem.build(MAZE, starts=[(0, 0), (0, 4), (5, 0), (0, 0), (2, 0), (0, 0)],
                          goals=[(5, 4), (3, 0), (0, 4), (5, 4), (5, 4), (0, 4)], slip_prob=0.1,
                          max_steps=20)
    algos = [ALGOS["cql"].replace(shaping="octile"), ALGOS["sarsa"].replace(shaping="exact"),
             ALGOS["iql"].replace(shaping="octile"), AlgoConfig(name="es", update="expected_sarsa", shaping="exact",
                                                               gamma=0.9),
             ALGOS["iql"].replace(shaping="exact", q_init="octile"), ALGOS["iql"]]
    return p, algos


def test_torch_loop_modes_agree_and_shaping_changes_only_the_shaped_envs():
    p, algos = _mixed()
    s = TrainSettings(max_episodes=10, repeat=3)
    r0 = TorchLoop(p, algos, s, seed=4).run()
    assert_same(r0, TorchLoop(p, algos, s, seed=4, sync_every=1).run())
    ru = TorchLoop(p, [a.replace(shaping=None) for a in algos], s, seed=4).run()
    assert torch.equal(r0.q[5], ru.q[5])  # the unshaped env of the batch: untouched
    assert not any(torch.equal(r0.q[i], ru.q[i]) for i in range(5))


@pytest.mark.slow  # about 15 s on 2 cores: tracing the sync-free block
def test_captured_block_with_shaping_gives_the_host_loops_numbers():
    p, algos = _mixed()
    s = TrainSettings(max_episodes=10, repeat=3)
    r0 = TorchLoop(p, algos, s, seed=4).run()
    assert_same(TorchLoop(p, algos, s, seed=4, sync_every=4, capture="compile",
                             compile_backend="eager").run(), r0)


@pytest.mark.skipif(not native.available(), reason="native trainer unavailable")
@pytest.mark.parametrize("n_actions", [8, 4])
def test_native_equals_torch_with_shaping(n_actions):
    p, algos = _mixed()
    if n_actions == 4:
        p = GridProblem.build(MAZE, starts=(0, 0), goals=(5, 4), n_actions=4, batch_size=len(algos))
    s = TrainSettings(max_episodes=25, repeat=3)
    r1 = TorchLoop(p, algos, s, seed=4).run()
    assert_same(train_tabular(p, algos, s, seed=4, backend="native"), r1)
    run = native.NativeLoop(p, algos, s, 4)
    while not run.done:
        run.advance(4)
    assert_same(run.result(), r1)


@pytest.mark.parametrize("backend", ["torch", "native"])
@pytest.mark.slow  # a second check of what the default tests cover (CI runs it)
def test_checkpoint_resume_with_shaping_is_exact(tmp_path, backend):
    from iql_torch.train import Checkpoint

    if backend == "native" and not native.available():
        pytest.skip("native trainer unavailable")
    p = GridProblem.build(MAZE, starts=[(0, 0), (0, 4)], goals=[(5, 4), (5, 0)])
    algos = [ALGOS["iql"].replace(shaping="octile"), ALGOS["sarsa"].replace(shaping="exact")]
    s = TrainSettings(max_episodes=12, repeat=3)
    ck = tmp_path / "ck.pt"
    r0 = train_tabular(p, algos, s, seed=1, checkpoint=Checkpoint(ck, every=20, stop_after=30), backend=backend)
    assert r0.stopped
    r1 = train_tabular(p, algos, s, seed=1, checkpoint=Checkpoint(ck, every=40, resume=True), backend=backend)
    assert_same(r1, TorchLoop(p, algos, s, seed=1).run())


def test_torchrl_pipeline_equals_fused_with_shaping():
    from iql_torch.rl import GridWorldEnv, train_torchrl

    algos = [ALGOS["iql"].replace(shaping="octile"), ALGOS["sarsa"].replace(shaping="exact"),
             ALGOS["cql"].replace(shaping="octile", gamma=0.9)]
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=[(5, 4), (5, 0), (0, 4)], batch_size=[3], max_steps=20)
    s = TrainSettings(max_episodes=4, repeat=3)
    r_rl = train_torchrl(env, algos, s, seed=2)
    r_fused = TorchLoop(env.problem, algos, s, seed=2).run()
    assert_same(r_rl, r_fused)
    unshaped = TorchLoop(env.problem, [a.replace(shaping=None) for a in algos], s, seed=2).run()
    assert not torch.equal(r_rl.q[0], unshaped.q[0])


def test_bad_shaping_is_refused():
    with pytest.raises(ValueError, match="shaping must be None or one of octile, exact, got the string 'foo'"):
        AlgoConfig(shaping="foo")
    rewarded = GridProblem.build(MAZE, starts=(0, 0), goals=(5, 4), reward=[RewardConfig(straight=0.5)])
    cfg = [AlgoConfig(shaping="octile")]
    with pytest.raises(ValueError, match="shaping='octile' needs negative step rewards"):
        potential_table(rewarded, cfg)
    with pytest.raises(ValueError, match="shaping='octile' needs negative step rewards"):
        TorchLoop(rewarded, cfg).run()
    with pytest.raises(ValueError, match="needs the problem"):
        TDLearner(cfg, 4)
    pairs = GridProblem.build(MAZE, pairs=[((0, 0), (5, 4)), ((0, 4), (5, 0))])
    with pytest.raises(ValueError, match="draws every episode's goal"):
        potential_table(pairs, cfg)
    with pytest.raises(ValueError, match="draws every episode's goal"):
        TDLearner(cfg, 4, problem=pairs)
    assert math.isfinite(float(potential_table(GridProblem.build(MAZE, goals=(5, 4)), cfg).min()))

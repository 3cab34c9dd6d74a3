"""Heuristic Q initialisation (``AlgoConfig.q_init = "octile" | "exact"``): hand-computed
values, optimism against the optimal Q of value iteration, the exact init's greedy paths
against the planner, and the same numbers on every driver."""

import math

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.core.choices import RewardConfig  # noqa: E402
from iql_torch.core.grid import SQRT2  # noqa: E402
from iql_torch.learn import ALGOS, AlgoConfig, greedy_paths, heuristic_q, init_q  # noqa: E402
from iql_torch.train import TorchLoop, TrainSettings, native, train_tabular  # noqa: E402
from iql_torch.world import GridMap, GridProblem, distance_to_goal, shortest_path_lengths  # noqa: E402

from helpers import MAZE, assert_same_result as assert_same  # noqa: E402

# headings counter-clockwise from east, (dx, dy) with y down
DXY = [(1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1)]


def random_map(seed: int, h: int = 9, w: int = 10, p: float = 0.25) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(h, w, generator=g) < p


def q_star(problem: GridProblem, gamma: float, slip: float = 0.0, iters: int = 5000) -> torch.Tensor:
    """Optimal Q [B, S, A] of every env by plain value iteration (float64), from the envs' own rewards,
    until the values of the cells that reach the goal stop changing (the others diverge at gamma = 1)."""
    t = problem.tables
    nxt, legal = t.next_cell[problem.map_index], t.legal[problem.map_index]  # [B, S, A]
    goal = problem.goal_cell.view(-1, 1, 1)
    g, straight, diagonal, bump = (problem.reward.double()[:, k].view(-1, 1, 1) for k in range(4))
    A = t.n_actions
    diag = torch.tensor([A == 8 and a % 2 == 1 for a in range(A)]).view(1, 1, A)
    r = torch.where(diag, diagonal, straight) + bump * (~legal).double() + g * (nxt == goal).double()
    cont = (nxt != goal).double()
    reach = torch.stack([torch.isfinite(distance_to_goal(~t.free[m].view(t.height, t.width),
                                                         [(int(gc) % t.width, int(gc) // t.width)])).reshape(-1)
                         for m, gc in zip(problem.map_index.tolist(), problem.goal_cell.tolist())])
    v = torch.zeros(nxt.shape[:2], dtype=torch.float64)
    has_legal = legal.any(-1)
    for _ in range(iters):
        qd = r + gamma * cont * torch.gather(v, 1, nxt.flatten(1)).view_as(r)  # Q of each executed heading
        q = (1 - slip) * qd + slip / 2 * (torch.roll(qd, 1, 2) + torch.roll(qd, -1, 2)) if slip else qd
        v_new = torch.where(has_legal, q.masked_fill(~legal, -math.inf).max(-1).values, q.max(-1).values)
        done = bool(((v_new - v).abs() <= 1e-13)[reach].all())
        v = v_new
        if done:
            break
    return q


def test_octile_init_with_gamma_1_on_an_open_3x3_is_minus_step_cost_minus_distance():
    p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
    q = heuristic_q(p, [AlgoConfig(q_init="octile", gamma=1.0)])[0].double()
    d32 = float(torch.tensor(SQRT2, dtype=torch.float32))  # the float32 diagonal reward the env pays
    # by hand, from cell (0, 0) = 0: east -> (1, 0), 1 + sqrt2 from the goal; SE -> (1, 1), sqrt2 away;
    # south -> (0, 1): 1 + sqrt2; west is a bump: 1 + 5 and the cell's own 2 sqrt2
    assert q[0, 0].item() == pytest.approx(-(1 + 1 + d32), abs=1e-6)
    assert q[0, 7].item() == pytest.approx(-(d32 + d32), abs=1e-6)
    assert q[0, 6].item() == pytest.approx(-(1 + 1 + d32), abs=1e-6)
    assert q[0, 4].item() == pytest.approx(-(1 + 5 + 2 * d32), abs=1e-6)
    assert q[4, 7].item() == pytest.approx(-d32, abs=1e-6)          # (1, 1) SE into the goal: the step alone
    assert q[5, 6].item() == pytest.approx(-1.0, abs=1e-6)          # (2, 1) S into the goal
    # the whole table: -(step cost + the planner's distance from the next cell); the map is empty
    dist = distance_to_goal(torch.zeros(3, 3, dtype=torch.bool), [(2, 2)])[0].reshape(-1)
    nxt, legal = p.tables.next_cell[0], p.tables.legal[0]
    cost = torch.tensor([d32 if a % 2 else 1.0 for a in range(8)], dtype=torch.float64).view(1, 8) + 5.0 * (~legal)
    assert torch.allclose(q, -(cost + dist[nxt]), atol=1e-6)
    # and that is the optimal Q itself
    assert torch.allclose(q, q_star(p, 1.0)[0], atol=1e-5)


@pytest.mark.parametrize("gamma", [1.0, 0.99, 0.9])
@pytest.mark.parametrize("reward", ["octile", "paper"])
def test_every_heuristic_init_is_optimistic_against_value_iteration(gamma, reward):
    obs = random_map(3)
    m = GridMap(obs, name="r")
    free = [(c, r) for r, c in (~obs).nonzero().tolist()]
    reach = torch.isfinite(distance_to_goal(obs, free)).reshape(len(free), -1).sum(-1)
    goals = [xy for xy, n in zip(free, reach.tolist()) if n >= 10][::7][:4]  # goals of a big component
    assert len(goals) == 4
    p = GridProblem.build(m, starts=None, goals=goals, reward=reward)
    dist = distance_to_goal(obs, goals).reshape(len(goals), -1)
    stars = q_star(p, gamma)
    for kind in ("octile", "exact"):
        q0 = heuristic_q(p, [AlgoConfig(q_init=kind, gamma=gamma)] * p.batch).double()
        for b, qs in enumerate(stars):
            ok = torch.isfinite(dist[b]).view(-1, 1).expand_as(qs) & torch.isfinite(qs)
            assert bool((q0[b][ok] >= qs[ok] - 1e-9).all()), (kind, b, float((qs - q0[b])[ok].max()))
            if kind == "exact" and gamma == 1.0 and reward == "octile":  # the exact init is Q* itself
                assert torch.allclose(q0[b][ok], qs[ok], atol=1e-4)
        if kind == "octile":
            octile_q = q0
    # the exact bound is the tighter of the two everywhere
    assert bool((q0 <= octile_q).all())


@pytest.mark.parametrize("gamma", [0.99, 0.9])
def test_heuristic_inits_stay_optimistic_with_slips(gamma):
    p = GridProblem.build(MAZE, starts=None, goals=[(5, 4), (0, 0)], slip_prob=0.2)
    stars = q_star(p, gamma, slip=0.2)
    for kind in ("octile", "exact"):
        q0 = heuristic_q(p, [AlgoConfig(q_init=kind, gamma=gamma)] * 2).double()
        for b, qs in enumerate(stars):
            ok = torch.isfinite(qs)
            assert bool((q0[b][ok] >= qs[ok] - 1e-9).all()), kind


def test_exact_init_gives_the_optimal_greedy_path_before_any_learning():
    obs = random_map(5, 12, 12, 0.2)
    m = GridMap(obs, name="r")
    free = [(c, r) for r, c in (~obs).nonzero().tolist()]
    g = torch.Generator().manual_seed(1)
    pick = torch.randperm(len(free), generator=g)[:16].tolist()
    starts, goals = [free[i] for i in pick[:8]], [free[i] for i in pick[8:]]
    opt = shortest_path_lengths(m, starts, goals)
    keep = [i for i in range(8) if math.isfinite(opt[i])]
    starts, goals, opt = [starts[i] for i in keep], [goals[i] for i in keep], opt[keep]
    assert len(keep) >= 4
    p = GridProblem.build(m, starts=starts, goals=goals)
    for gamma in (1.0, 0.99):
        q0 = init_q([AlgoConfig(q_init="exact", gamma=gamma)] * p.batch, p.n_cells, p.n_actions, problem=p)
        paths = greedy_paths(q0, p)
        assert paths.reached.all()
        assert torch.allclose(paths.octile, opt, atol=1e-9), gamma
    # the octile init on this map is not that good: it is a bound, not the answer
    q0 = init_q([AlgoConfig(q_init="octile", gamma=1.0)] * p.batch, p.n_cells, p.n_actions, problem=p)
    assert bool((q0 >= init_q([AlgoConfig(q_init="exact", gamma=1.0)] * p.batch, p.n_cells, p.n_actions,
                              problem=p)).all())


def test_scalar_inits_are_unchanged_and_bad_inits_are_refused():
    p = GridProblem.build(MAZE, starts=(0, 0), goals=(5, 4), batch_size=3)
    cfgs = [ALGOS["cql"], ALGOS["iql"].replace(q_init=-2.5), ALGOS["sarsa"].replace(q_init="zero")]
    assert cfgs[2].q_init == 0.0 and isinstance(cfgs[2].q_init, float)
    q = init_q(cfgs, p.n_cells, p.n_actions, problem=p)
    assert torch.equal(q, torch.tensor([0.0, -2.5, 0.0]).view(3, 1, 1).expand(3, 30, 8))
    assert torch.equal(heuristic_q(p, cfgs), q)  # the same scalar fill, whichever function builds it
    mixed = heuristic_q(p, [cfgs[1], ALGOS["iql"].replace(q_init="octile"), cfgs[1]])
    assert torch.equal(mixed[0], q[1]) and torch.equal(mixed[2], q[1]) and not torch.equal(mixed[1], q[1])
    with pytest.raises(ValueError, match="q_init must be a number or one of octile, exact, zero, got the string 'manhattan'"):
        AlgoConfig(q_init="manhattan")
    with pytest.raises(ValueError, match="q_init must be a number or one of octile, exact, zero, got inf"):
        AlgoConfig(q_init=math.inf)
    with pytest.raises(ValueError, match="needs the problem"):
        init_q([ALGOS["iql"].replace(q_init="octile")], 30, 8)
    rewarded = GridProblem.build(MAZE, starts=(0, 0), goals=(5, 4), reward=[RewardConfig(straight=0.5)])
    with pytest.raises(ValueError, match="q_init='octile' needs negative step rewards"):
        heuristic_q(rewarded, [AlgoConfig(q_init="octile")])


@pytest.mark.slow
@pytest.mark.skipif(not native.available(), reason="native trainer unavailable")
@pytest.mark.parametrize("n_actions,cc,slip", [(8, False, None), (4, True, 0.1)])
def test_native_equals_torch_with_heuristic_inits(n_actions, cc, slip):
    p = GridProblem.build(MAZE, starts=[(0, 0), (0, 4), (5, 0)] * 3, goals=[(5, 4), (3, 0), (0, 4)] * 3,
                          slip_prob=0.0 if slip is None else slip, corner_cutting=cc, n_actions=n_actions)
    algos = [ALGOS[a].replace(q_init=k) for k in ("octile", "exact", -3.0) for a in ("cql", "sarsa", "iql")]
    s = TrainSettings(max_episodes=30, repeat=3)
    r1 = TorchLoop(p, algos, s, seed=4).run()
    r2 = train_tabular(p, algos, s, seed=4, backend="native")
    assert_same(r1, r2)
    # chunked native runs (the illegal slots written back after every call) end the same
    run = native.NativeLoop(p, algos, s, 4)
    while not run.done:
        run.advance(3)
    assert_same(run.result(), r1)


def test_torchrl_pipeline_starts_from_the_heuristic_table():
    from iql_torch.rl import GridWorldEnv, make_pipeline, train_torchrl

    algos = [ALGOS["iql"].replace(q_init="octile"), ALGOS["cql"].replace(q_init="exact", gamma=1.0)]
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=[(5, 4), (5, 0)], batch_size=[2])
    pipe = make_pipeline(env, algos)
    assert torch.equal(pipe.q.table, heuristic_q(env.problem, algos))
    s = TrainSettings(max_episodes=3, repeat=3)
    assert_same(train_torchrl(env, algos, s, seed=2), TorchLoop(env.problem, algos, s, seed=2).run())



def test_cli_q_init_option_results_and_checkpoints_record_it(tmp_path, capsys):
    import json

    from iql_torch.cli import build_parser, main

    parse = lambda *a: vars(build_parser().parse_args(["reproduce", *a]))["q_init"]  # noqa: E731
    assert (parse("--q-init", "octile"), parse("--q-init", "zero"), parse("--q-init", "-3"), parse("--q-init", "exact")) \
        == ("octile", 0.0, -3.0, "exact")
    assert main(["reproduce", "--q-init", "manhattan"]) == 2
    assert "--q-init: q_init must be a number or one of octile, exact, zero, got 'manhattan'" in capsys.readouterr().err
    tiny = ["--map", "empty-8-8", "--start", "0,0", "--goal", "3,2", "--episodes", "20", "--quiet"]
    assert main(["reproduce", *tiny, "--seeds", "1", "--algos", "iql", "--q-init", "octile", "--no-figures",
                 "--out", str(tmp_path / "rep")]) == 0
    res = json.loads((tmp_path / "rep" / "results.json").read_text())
    assert res["settings"]["q_init"] == "octile" and res["algo_configs"]["iql"]["q_init"] == "octile"
    ck = tmp_path / "ck.pt"
    assert main(["train", *tiny, "--q-init", "exact", "--checkpoint", str(ck), "--stop-after", "5",
                 "--out", str(tmp_path / "tr")]) == 0
    from iql_torch.train import load_checkpoint

    assert load_checkpoint(ck)["config"]["q_init"] == "exact"
    capsys.readouterr()
    assert main(["train", *tiny, "--q-init", "octile", "--checkpoint", str(ck), "--resume",
                 "--out", str(tmp_path / "tr")]) == 2
    assert "q_init is 'exact' there and 'octile' now" in capsys.readouterr().err
    assert main(["train", *tiny, "--q-init", "exact", "--checkpoint", str(ck), "--resume",
                 "--out", str(tmp_path / "tr")]) == 0


@pytest.mark.parametrize("backend", ["torch", "native"])
def test_checkpoints_record_the_init_and_resume_it_exactly(tmp_path, backend):
    from iql_torch.train import Checkpoint, load_checkpoint

    if backend == "native" and not native.available():
        pytest.skip("native trainer unavailable")
    p = GridProblem.build(MAZE, starts=[(0, 0), (0, 4)], goals=[(5, 4), (5, 0)])
    algos = [ALGOS["iql"].replace(q_init="octile"), ALGOS["cql"].replace(q_init="exact")]
    s = TrainSettings(max_episodes=10, repeat=3)
    ck = tmp_path / "ck.pt"
    r0 = train_tabular(p, algos, s, seed=1, checkpoint=Checkpoint(ck, every=20, stop_after=30), backend=backend)
    assert r0.stopped and load_checkpoint(ck)["q_init"] == ["octile", "exact"]
    with pytest.raises(ValueError, match=r"q_init \['octile', 'exact'\]; this run has \[0.0\]"):
        train_tabular(p, ["iql", "cql"], s, seed=1, checkpoint=Checkpoint(ck, every=40, resume=True), backend=backend)
    r1 = train_tabular(p, algos, s, seed=1, checkpoint=Checkpoint(ck, every=40, resume=True), backend=backend)
    assert_same(r1, TorchLoop(p, algos, s, seed=1).run())


@pytest.mark.slow
def test_torch_loop_from_a_heuristic_table_equals_the_plain_reference():
    """The plain sequential reference (tests/reference.py) started from the same table."""
    from reference import run_reference

    blocked = MAZE.int().tolist()
    algos = [ALGOS[a].replace(q_init=k) for a in ("cql", "sarsa", "iql") for k in ("octile", "exact")]
    p = GridProblem.build(MAZE, starts=(0, 0), goals=(5, 4), batch_size=len(algos))
    s = TrainSettings(max_episodes=40, repeat=3)
    res = TorchLoop(p, algos, s, seed=5).run()
    q0 = heuristic_q(p, algos)
    for b, c in enumerate(algos):
        sch = c.schedule
        cfg = dict(alpha=c.alpha, gamma=c.gamma, q_init=None, q_table=q0[b].tolist(), update=c.update,
                   backtracking=c.backtracking, heuristic=c.heuristic, staged=c.staged,
                   heuristic_episodes=c.heuristic_episodes, eps_final=c.eps_final,
                   schedule=(sch.kind, sch.eps0, sch.eps_min, sch.decay))
        ref = run_reference(blocked, (0, 0), (5, 4), cfg, seed=5 + b, max_episodes=s.max_episodes, repeat=s.repeat)
        q_ref = torch.tensor([[float(x) for x in row] for row in ref["q"]], dtype=torch.float32)
        assert torch.equal(res.q[b], q_ref), (c.name, c.q_init)
        assert res.metrics["total_steps"][b].item() == ref["total_steps"]
        assert res.metrics["episodes"][b].item() == ref["episodes"]

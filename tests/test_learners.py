"""The batched learners against the plain sequential reference, exactly.

``tests/reference.py`` is an independent one-env-at-a-time implementation in plain
Python with float32 arithmetic; the fused trainer must reproduce its Q-tables and
metrics bit for bit, for every algorithm, in mixed batches.
"""

import math
from collections import deque

import pytest
import torch

from iql_torch.learn import ABLATIONS, ALGOS, AlgoConfig, EpisodeTracker, resolve_algos
from iql_torch.core.choices import Schedule
from iql_torch.core.grid import build_tables, reward_params
from iql_torch.world import GridProblem
from iql_torch.train import TorchLoop, Phase, TrainSettings, train_tabular

import helpers
from helpers import assert_same_result
from reference import RefGrid, run_reference

MAZE = helpers.MAZE.int().tolist()  # lists of 0/1: the reference's input
OPEN = [[0] * 5 for _ in range(4)]
REWARDS = {"octile": (0.0, -1.0, -math.sqrt(2), -5.0), "paper": (1.0, -0.01, -0.01, -1.0)}


def cfg_dict(c: AlgoConfig) -> dict:
    s = c.schedule
    return dict(alpha=c.alpha, gamma=c.gamma, q_init=c.q_init, update=c.update, backtracking=c.backtracking,
                heuristic=c.heuristic, staged=c.staged, heuristic_episodes=c.heuristic_episodes,
                eps_final=c.eps_final, schedule=(s.kind, s.eps0, s.eps_min, s.decay))


def reachable(blocked, goal, n_actions, cc):
    g = RefGrid(blocked, n_actions, cc)
    w = g.w
    seen = {goal[1] * w + goal[0]}
    dq = deque(seen)
    while dq:  # moves are symmetric, so cells reaching the goal = cells reached from it
        c = dq.popleft()
        for a in range(n_actions):
            n, bumped = g.move(c, a)
            if not bumped and n not in seen:
                seen.add(n)
                dq.append(n)
    return sorted(seen - {goal[1] * w + goal[0]})


def problem(blocked_list, starts, goals, *, n_actions=8, cc=False, reward="octile", max_steps=None, slip=0.0):
    """A GridProblem built by hand (one map per env if blocked_list has several)."""
    b = len(goals)
    obs = torch.tensor(blocked_list, dtype=torch.bool)
    _, h, w = obs.shape
    tables = build_tables(obs, n_actions, cc)
    map_index = torch.arange(b) if obs.shape[0] > 1 else torch.zeros(b, dtype=torch.long)
    start_cell = torch.tensor([-1 if s is None else s[1] * w + s[0] for s in starts])
    goal_cell = torch.tensor([g[1] * w + g[0] for g in goals])
    cand = None
    if any(s is None for s in starts):
        cand = torch.zeros(b, h * w, dtype=torch.bool)
        for i, g in enumerate(goals):
            cand[i, reachable(blocked_list[int(map_index[i])], g, n_actions, cc)] = True
    steps = torch.full((b,), max_steps or 4 * h * w)
    slip_t = torch.full((b,), float(slip)) if slip > 0 else None
    return GridProblem(tables=tables, obstacles=obs, map_index=map_index, start_cell=start_cell, goal_cell=goal_cell,
                       start_candidates=cand, reward=reward_params(reward, b), max_steps=steps, slip_prob=slip_t,
                       map_names=["m"] * b)


def check_against_reference(p, blocked_list, starts, goals, algos, settings, seed, *, n_actions=8, cc=False,
                            reward="octile", max_steps=None, slip=0.0):
    res = TorchLoop(p, algos, settings, seed=seed).run()
    configs = resolve_algos(algos, p.batch)
    for b, c in enumerate(configs):
        blocked = blocked_list[b if len(blocked_list) > 1 else 0]
        cand = reachable(blocked, goals[b], n_actions, cc) if starts[b] is None else None
        ref = run_reference(
            blocked, starts[b], goals[b], cfg_dict(c), seed=seed + b, max_episodes=settings.max_episodes,
            repeat=settings.repeat, stop_on_converge=settings.stop_on_converge, n_actions=n_actions,
            corner_cutting=cc, reward=REWARDS[reward], max_steps=max_steps, slip=slip, random_start_cells=cand,
        )
        q_ref = torch.tensor([[float(x) for x in row] for row in ref["q"]], dtype=torch.float32)
        where = f"env {b} ({c.name})"
        assert torch.equal(res.q[b], q_ref), f"{where}: Q differs by {(res.q[b] - q_ref).abs().max()}"
        m = res.metrics
        assert m["converged"][b].item() == ref["converged"], where
        assert m["converged_episode"][b].item() == ref["converged_episode"], where
        assert m["episodes"][b].item() == ref["episodes"], where
        assert m["successes"][b].item() == ref["successes"], where
        assert m["total_steps"][b].item() == ref["total_steps"], where
        assert m["repeated_moves"][b].item() == ref["repeated_moves"], where
        n = ref["episodes"]
        assert m["steps_history"][b, :n].tolist() == ref["steps_history"], where
        assert m["success_history"][b, :n].tolist() == ref["success_history"], where
        if ref["successes"]:
            assert m["repeated_octile"][b].item() == pytest.approx(ref["repeated_octile"], abs=1e-5), where
    return res


ALL = ["cql", "sarsa", "iql", *ABLATIONS]


def test_every_algorithm_matches_reference_in_one_mixed_batch():
    algos = [a for a in ALL for _ in range(2)] + [ALGOS["cql"].replace(name="esarsa", update="expected_sarsa")]
    # pessimistic starts converge within the short budget, so the stop rule is exercised too
    algos += [ALGOS["iql"].replace(q_init=-20.0, alpha=0.5), ALGOS["cql"].replace(q_init=-20.0, alpha=0.5)]
    b = len(algos)
    starts, goals = [(0, 0)] * b, [(5, 4)] * b
    p = problem([MAZE], starts, goals)
    res = check_against_reference(p, [MAZE], starts, goals, algos, TrainSettings(max_episodes=120, repeat=4), seed=7)
    assert bool(res.metrics["converged"].any())  # the check covers converging runs too


def test_truncation_slip_random_start_and_paper_reward():
    algos = ["cql", "sarsa", "iql", "iql-no-heuristic", ALGOS["sarsa"].replace(update="expected_sarsa")]
    b = len(algos)
    starts, goals = [None, (0, 0), None, (0, 0), None], [(5, 4)] * b
    p = problem([MAZE], starts, goals, reward="paper", max_steps=9, slip=0.2)
    res = check_against_reference(p, [MAZE], starts, goals, algos, TrainSettings(max_episodes=60, repeat=3), seed=3,
                                  reward="paper", max_steps=9, slip=0.2)
    assert not bool(res.metrics["success_history"][:, :60].all())  # some episodes were truncated


@pytest.mark.slow
def test_four_actions_corner_cutting_per_env_maps_and_no_stop():
    maze2 = [row[:] for row in MAZE]
    maze2[2][3] = 1
    blocked = [MAZE, maze2, MAZE]
    starts, goals = [(0, 0), (0, 4), (5, 0)], [(5, 4), (5, 4), (0, 4)]
    algos = ["iql", "cql", "iql"]
    for n_actions, cc in ((4, False), (8, True)):
        p = problem(blocked, starts, goals, n_actions=n_actions, cc=cc)
        settings = TrainSettings(max_episodes=80, repeat=3, stop_on_converge=False)
        res = check_against_reference(p, blocked, starts, goals, algos, settings, seed=11, n_actions=n_actions, cc=cc)
        assert (res.metrics["episodes"] == 80).all()  # nobody stopped early


@pytest.mark.slow
def test_env_alone_equals_env_in_a_batch():
    starts, goals = [(0, 0)] * 4, [(5, 4)] * 4
    batch = TorchLoop(problem([MAZE], starts, goals), ["cql", "iql", "sarsa", "iql"],
                         TrainSettings(max_episodes=60), seed=[5, 6, 7, 8]).run()
    alone = TorchLoop(problem([MAZE], starts[:1], goals[:1]), "iql", TrainSettings(max_episodes=60), seed=[8]).run()
    assert torch.equal(batch.q[3], alone.q[0])
    for k, v in batch.metrics.items():  # every metric, its history included
        assert torch.equal(v[3].nan_to_num(-7.0), alone.metrics[k][0].nan_to_num(-7.0)), k
    n = alone.greedy.cells.shape[1]  # the batch pads its paths to its longest one
    assert torch.equal(batch.greedy.cells[3, :n], alone.greedy.cells[0])
    assert bool((batch.greedy.cells[3, n:] == alone.greedy.cells[0, -1]).all())
    for f in ("reached", "moves", "octile"):
        assert torch.equal(getattr(batch.greedy, f)[3], getattr(alone.greedy, f)[0]), f


@pytest.mark.slow  # about 10 s on 2 cores: two runs to the budget
def test_sweep_timing_does_not_change_results():
    starts, goals = [(0, 0)] * 6, [(5, 4)] * 6
    algos = ["iql", "cql", "iql", "sarsa", "iql", "iql-no-heuristic"]
    runs = [
        TorchLoop(problem([MAZE], starts, goals), algos, TrainSettings(max_episodes=60, sweep_fraction=f), seed=2).run()
        for f in (0.0, 1.0)
    ]
    assert runs[0].settings["sweep_fraction"] == 0.0 and runs[1].settings["sweep_fraction"] == 1.0
    assert_same_result(runs[1], runs[0], settings=False)  # the one setting that differs


@pytest.mark.slow
def test_iql_learns_the_optimal_path_on_an_open_grid():
    # 4x5 open grid from (0,0) to (4,3): octile optimum 3 diagonals + 1 straight
    starts, goals = [(0, 0)] * 4, [(4, 3)] * 4
    res = TorchLoop(problem([OPEN], starts, goals), ["iql", "cql", "iql", "cql"],
                       TrainSettings(max_episodes=3000), seed=0).run()
    assert res.metrics["converged"].all()
    assert res.greedy.reached.all()
    assert res.greedy.octile.tolist() == pytest.approx([3 * math.sqrt(2) + 1] * 4, abs=1e-5)
    iql, cql = res.metrics["converged_episode"][[0, 2]], res.metrics["converged_episode"][[1, 3]]
    assert iql.float().mean() < cql.float().mean()


@pytest.mark.slow
def test_converged_env_stops_learning_while_others_go_on():
    starts, goals = [(0, 0)] * 2, [(4, 3)] * 2
    t = TorchLoop(problem([OPEN], starts, goals), ["iql", "cql"], TrainSettings(max_episodes=3000), seed=0)
    while not bool(t.tracker.finished[0]):
        t.run_steps(1)  # the host loop: one step, and a waiting sweep done at once
    s = t.state
    assert bool(t.tracker.converged[0]) and int(s.phase[0]) == Phase.FINISHED
    assert not bool(t.tracker.finished[1]) and int(s.phase[1]) == Phase.ACTING
    q_frozen, q_other = t.q[0].clone(), t.q[1].clone()
    counter, episodes = s.counter.clone(), t.tracker.episode.clone()
    assert t.run_steps(200) == 200
    assert not bool(t.tracker.finished[1])  # the other env learned all along
    assert torch.equal(t.q[0], q_frozen)  # not one entry of the converged env's table moved
    assert int(s.counter[0]) == int(counter[0]) and int(t.tracker.episode[0]) == int(episodes[0])
    assert int(s.counter[1]) == int(counter[1]) + 200  # 200 more steps of the other env ...
    assert not torch.equal(t.q[1], q_other)  # ... and its Q-table changed
    assert int((t.q[1] != q_other).sum()) > 1


def test_tracker_failure_at_budget_and_stage_three():
    tr = EpisodeTracker(1, 4, 2, 8, max_episodes=3, repeat=2)
    m = torch.tensor([True])
    for i in range(3):
        tr.start(m, torch.tensor([0]), torch.tensor([3]))
        tr.step(m, torch.tensor([0]), torch.tensor([1]), torch.tensor([1.0]))
        tr.end(m, torch.tensor([i == 1]))  # fail, succeed, fail
    assert tr.finished.item() and not tr.converged.item() and tr.episodes_run.item() == 3
    from iql_torch.learn import Explorer
    ex = Explorer([ALGOS["iql"], ALGOS["cql"]], 8)
    conv = torch.tensor([True, True])
    assert ex.stage(torch.tensor([50, 50]), conv).tolist() == [3, 2]
    assert ex.epsilon(torch.tensor([50, 1]), conv).tolist() == pytest.approx([0.001, 1.0])


def test_config_validation():
    with pytest.raises(ValueError, match="unknown algorithm"):
        resolve_algos("dqn", 1)
    with pytest.raises(ValueError, match="batch of 3"):
        resolve_algos(["cql", "iql"], 3)
    with pytest.raises(ValueError, match="alpha"):
        AlgoConfig(alpha=0.0)
    with pytest.raises(ValueError, match="backtracking"):
        AlgoConfig(update="sarsa", backtracking=True)
    assert ALGOS["iql"].replace(schedule={"eps0": 0.5}).schedule == Schedule("inverse", 0.5, 0.0, 1.0)


def test_auto_backend_gives_the_torch_numbers():
    starts, goals = [(0, 0)] * 3, [(5, 4)] * 3
    p = problem([MAZE], starts, goals)
    s = TrainSettings(max_episodes=30, repeat=3)  # tests/test_native.py checks the two backends at length
    auto = train_tabular(p, ["cql", "iql", "sarsa"], s, seed=4, backend="auto")
    ref = TorchLoop(p, ["cql", "iql", "sarsa"], s, seed=4).run()
    assert_same_result(auto, ref)
    with pytest.raises(ValueError, match="backend"):
        train_tabular(p, "cql", s, backend="cuda")


def test_discounted_optimum_on_the_paper_map_is_the_shortest_path():
    """The reproduction's premise: with gamma = 0.99 the octile reward's best path is the planner's."""
    from iql_torch.learn import greedy_paths
    from iql_torch.world import load_shipped

    grid, scen = load_shipped("paper-25-25")
    p = GridProblem.build(grid, starts=scen[0].start, goals=scen[0].goal)
    t = p.tables
    diag = torch.arange(8) % 2 == 1
    r = torch.where(diag, p.reward[0, 2], p.reward[0, 1]).double()  # [A]
    v = torch.zeros(t.n_cells, dtype=torch.float64)
    goal = int(p.goal_cell[0])
    for _ in range(10 * t.n_cells):  # value iteration to a fixed point
        q = (r + 0.99 * v[t.next_cell[0]]).masked_fill(~t.legal[0], float("-inf"))
        new = q.amax(-1).masked_fill(~t.free[0], 0.0)
        new[goal] = 0.0
        if torch.equal(new, v):
            break
        v = new
    g = greedy_paths(q.float().unsqueeze(0), p)
    assert bool(g.reached[0]) and g.octile[0].item() == pytest.approx(scen[0].optimal_length, abs=1e-5)


def test_settings_and_seed_validation():
    with pytest.raises(ValueError, match="max_episodes must be an int"):
        TrainSettings(max_episodes=2.5)
    with pytest.raises(ValueError, match="repeat must be an int"):
        TrainSettings(repeat=0)
    with pytest.raises(ValueError, match="decay must lie in"):
        Schedule("multiplicative", decay=-0.5)
    from iql_torch.train import per_env_seeds
    import numpy as np

    assert per_env_seeds(np.int64(3), 2).tolist() == [3, 4]
    for bad in (True, torch.tensor([True, False]), [0.5, 1.5], [1, 2, 3]):
        with pytest.raises(ValueError, match="seed"):
            per_env_seeds(bad, 2)


def test_algo_config_rejects_non_integer_stage_and_non_finite_q0():
    with pytest.raises(ValueError, match="heuristic_episodes"):
        AlgoConfig(heuristic_episodes=1.5)
    with pytest.raises(ValueError, match="q_init"):
        AlgoConfig(q_init=float("nan"))

"""VINQ.until_converged: passes until the values converge, checked against the exact planner's lengths."""

import json
import math

import pytest
import torch

from iql_torch.experiments import evaluate_policy, scenario_pool
from iql_torch.rl import VINQ
from iql_torch.world import GridMap, shortest_path_lengths

torch.set_num_threads(1)

# a serpentine: from the top-left corner to the goal at the bottom-left the path runs every row, 30 moves
SNAKE = "\n".join([
    ".......",
    "######.",
    ".......",
    ".######",
    ".......",
    "######.",
    ".......",
])
GOAL = (0, 6)
PLANNERS = [dict(), dict(kernel="fixed", boundary="frame", terminal="goal")]


def _grid(m: GridMap, goal) -> torch.Tensor:
    g = torch.zeros(1, 3, m.height, m.width)
    g[0, 0] = (~m.free).float()
    g[0, 1, goal[1], goal[0]] = 1.0
    return g


@pytest.mark.parametrize("kw", PLANNERS)
def test_converged_values_are_the_exact_planners_lengths(kw):
    m = GridMap.from_ascii(SNAKE)
    net = VINQ.planner(8, k=4, **kw).until_converged(tol=0.0)
    _, v = net.module.plan(_grid(m, GOAL))
    free = [(x, y) for y in range(m.height) for x in range(m.width) if m.is_free(x, y)]
    exact = shortest_path_lengths(m, free, [GOAL] * len(free))
    got = torch.tensor([-float(v.detach()[0, y, x]) for x, y in free], dtype=torch.float64)
    assert float(exact.max()) == 30.0  # the top-left corner: 6 east, 2 south, 6 west, 2, 6 east, 2, 6 west
    torch.testing.assert_close(got, exact, rtol=0, atol=1e-3)  # float32 sums of sqrt(2)
    # the iterations it took: the longest path, 30 moves, then one that changes nothing (the fixed kernel's
    # passes count the first one from the pad too)
    assert net.module.passes_used == [31 if not kw else 32]


def _snake_rows(tmp_path):
    m = GridMap.from_ascii(SNAKE)
    path = m.save(tmp_path / "snake.map")
    opt = float(shortest_path_lengths(m, [(0, 0)], [GOAL])[0])
    scen = tmp_path / "snake.map.scen"
    scen.write_text(f"version 1\n0\tsnake.map\t7\t7\t0\t0\t{GOAL[0]}\t{GOAL[1]}\t{opt}\n")
    return scenario_pool(str(path), str(scen)), opt


@pytest.mark.parametrize("kw", PLANNERS)
def test_a_path_longer_than_k_is_solved_only_by_the_convergence_rule(kw, tmp_path):
    pool, opt = _snake_rows(tmp_path)
    fixed = evaluate_policy(VINQ.planner(8, k=8, **kw), pool, max_steps=100)
    assert fixed["overall"]["successes"] == 0  # 8 passes do not see a goal 30 moves away
    conv = evaluate_policy(VINQ.planner(8, k=8, **kw).until_converged(), pool, max_steps=100)
    row = conv["rows"][0]
    assert row["reached"] and row["octile"] == pytest.approx(opt) and row["gap"] == 0.0


def test_one_rule_over_the_batch_the_slowest_map_sets_the_passes():
    m = GridMap.from_ascii(SNAKE)
    near = _grid(GridMap.from_ascii("\n".join(["." * 7] * 7)), (1, 0))  # open: the far corner 6 moves away
    far = _grid(m, GOAL)
    net = VINQ.planner(8, k=4).until_converged(tol=0.0)
    net.module.plan(near)
    alone = net.module.passes_used[-1]
    net.module.plan(far)
    slow = net.module.passes_used[-1]
    net.module.plan(torch.cat((near, far)))
    assert alone < 10 < slow and net.module.passes_used[-1] == slow


@pytest.mark.parametrize("kernel", ["learned", "fixed"])
def test_the_cap_gives_the_fixed_k_plan_bit_for_bit(kernel):
    torch.manual_seed(0)
    grid = (torch.rand(2, 3, 9, 8) < 0.2).float()
    net = VINQ(8, k=3, hidden=4, init="shifts", kernel=kernel, boundary="frame", terminal="goal", discount=0.99)
    ref_q, ref_v = net.with_k(5).module.plan(grid)
    q, v = net.until_converged(tol=0.0, max_k=5).module.plan(grid)
    assert net.module.passes_used == [5]  # a learned reward image does not converge in 5 passes
    assert torch.equal(q, ref_q) and torch.equal(v, ref_v)
    # with_k goes back to the fixed rule: the trained k of the config, no passes recorded
    net.with_k(3)
    assert net.module.tol is None and net.config["k"] == 3


def test_the_default_cap_is_four_times_the_sides():
    torch.manual_seed(1)
    net = VINQ(8, k=2, hidden=4, init="shifts", kernel="fixed", boundary="frame", terminal="goal")
    grid = torch.zeros(1, 3, 3, 5)  # no goal: a random reward image's values drift every pass, never settle
    net.until_converged(tol=0.0).module.plan(grid)
    assert net.module.passes_used == [4 * (3 + 5)]


@pytest.mark.parametrize("bad, msg", [(dict(tol=-1.0), "tol must be a number >= 0"),
                                      (dict(tol=math.nan), "tol must be a number >= 0"),
                                      (dict(max_k=0), "max_k must be an int >= 1")])
def test_bad_settings_are_named(bad, msg):
    with pytest.raises(ValueError, match=msg):
        VINQ(8, k=2).until_converged(**bad)


def test_evaluate_converges_by_default_and_records_the_passes(tmp_path, capsys):
    from iql_torch.cli import main
    from iql_torch.experiments import save_policy
    from iql_torch.rl import ConvQ

    pool, _ = _snake_rows(tmp_path)
    ck = save_policy(VINQ.planner(8, k=8), tmp_path / "vin.pt")
    args = ["evaluate", "--checkpoint", str(ck), "--map", str(tmp_path / "snake.map"), "--scen",
            str(tmp_path / "snake.map.scen"), "--max-steps", "100"]
    js = tmp_path / "e.json"
    assert main([*args, "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    p = res["settings"]["vin_passes"]
    assert res["overall"]["successes"] == 1 and p["rule"] == "converge" and p["tol"] == 1e-3
    # one plan a step; the first sees the goal 30 moves away (31 iterations), the last one move away
    assert p["plans"] == res["rows"][0]["steps"] == 30 and p["max"] == 31 and p["max_k"] == 4 * 14
    assert p["capped"] == 0 and "VIN passes until the values converge (tol 0.001): " in capsys.readouterr().out
    assert main([*args, "--vin-k", "8", "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    assert res["overall"]["successes"] == 0 and res["settings"]["vin_passes"] == {"rule": "fixed", "k": 8}
    assert main([*args, "--vin-max-k", "10", "--json", str(js)]) == 0
    assert json.loads(js.read_text())["settings"]["vin_passes"]["capped"] > 0
    conv = save_policy(ConvQ(8, channels=(4,)), tmp_path / "conv.pt")
    capsys.readouterr()
    for argv, msg in ((["--vin-k", "8", "--vin-tol", "0.1"], "give one or the other"),
                      (["--checkpoint", str(conv), "--vin-tol", "0.1"], "apply to a VIN policy"),
                      (["--vin-tol", "-1"], "--vin-tol")):
        assert main([*args, *argv]) == 2
        assert msg in capsys.readouterr().err, argv


def test_the_work_estimate_of_a_converging_vin_counts_its_cap():
    from iql_torch.experiments.evaluate import check_evaluation
    from iql_torch.world import parse_pool

    pool = parse_pool("random:10x10:0.2")
    net = VINQ(8, k=3, hidden=4)
    fixed = check_evaluation(net, pool, 4)
    assert check_evaluation(net.until_converged(max_k=3), pool, 4) == fixed
    per_pass = check_evaluation(net.until_converged(max_k=4), pool, 4) - fixed  # one pass more than k = 3
    assert per_pass > 0 and check_evaluation(net.until_converged(), pool, 4) == fixed + (4 * 20 - 3) * per_pass


def _cheap_walls_vin(d: int):
    """A VIN-Bellman (discount 0.99) on a corridor of d + 1 cells between walls, by hand: every move out of a free
    cell costs 1, out of a blocked cell 0.1 (walls' values, which training never pins down), 0 to stay at the goal."""
    net = VINQ(8, k=4, hidden=2, init="shifts", boundary="frame", terminal="goal", kernel="fixed", discount=0.99)
    conv1, conv2 = net.module.reward[0], net.module.reward[2]
    with torch.no_grad():
        for p in net.module.reward.parameters():
            p.zero_()
        conv1.weight[0, 0, 1, 1] = 1.0  # h0 = blocked
        conv1.bias[1] = 1.0             # h1 = 1
        conv2.weight[0, 0] = 0.9        # R0 = 0.9 blocked - 1
        conv2.weight[0, 1] = -1.0
    grid = torch.zeros(1, 3, 3, d + 1)
    grid[0, 0, 0], grid[0, 0, 2] = 1.0, 1.0
    grid[0, 1, 1, d] = 1.0
    return net, grid


def test_legal_moves_lift_the_floor_a_cheap_wall_puts_under_far_values():
    from tensordict import TensorDict

    d = 40
    net, grid = _cheap_walls_vin(d)
    td = TensorDict({"map": grid, "position": torch.tensor([[0, 1]])}, [1])
    net.until_converged(tol=1e-6, max_k=2000)
    with torch.no_grad():
        _, v = net.module.plan(grid)
    exact = -(1 - 0.99 ** d) / (1 - 0.99)  # d moves of cost 1 to the goal, discounted: -33.1
    # the max over every move takes the route over the walls, at 0.1 a move: far above the corridor's value
    assert exact < -33 and float(v[0, 1, 0]) > -5.0
    net.legal_moves()
    with torch.no_grad():
        _, v = net.module.plan(grid)
    torch.testing.assert_close(v[0, 1, :d + 1].double(), torch.tensor(
        [-(1 - 0.99 ** (d - x)) / 0.01 for x in range(d + 1)], dtype=torch.float64), rtol=0, atol=1e-3)
    assert float(v[0, 1, 0]) == pytest.approx(exact, abs=1e-3)
    with torch.no_grad():
        q = net(td.set("position", torch.tensor([[20, 1]])))["action_value"][0]
    assert float(q[0]) > float(q[4]) + 0.5  # east (0), towards the goal, over west (4): the env's legal moves
    net.legal_moves(False)
    assert net.module.legal is None


def test_legal_moves_keep_the_exact_planner_and_need_a_fixed_kernel():
    m = GridMap.from_ascii(SNAKE)
    net = VINQ.planner(8, k=4, **PLANNERS[1]).until_converged(tol=0.0).legal_moves()
    with torch.no_grad():
        _, v = net.module.plan(_grid(m, GOAL))
    free = [(x, y) for y in range(m.height) for x in range(m.width) if m.is_free(x, y)]
    exact = shortest_path_lengths(m, free, [GOAL] * len(free))
    got = torch.tensor([-float(v[0, y, x]) for x, y in free], dtype=torch.float64)
    torch.testing.assert_close(got, exact, rtol=0, atol=1e-3)
    with pytest.raises(ValueError, match="VINQ.legal_moves: needs a fixed kernel"):
        VINQ.planner(8, k=4).legal_moves()

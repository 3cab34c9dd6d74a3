"""Map-conditioned Q-networks (rl.planners) and the evaluation against the planner (experiments.evaluate)."""

import json
import math
import pickle

import pytest
import torch

torch.set_num_threads(1)

from tensordict import TensorDict  # noqa: E402
from tensordict.nn import TensorDictModule  # noqa: E402
from torch import nn  # noqa: E402

from iql_torch.core.grid import action_deltas, build_tables, move_lengths  # noqa: E402
from iql_torch.experiments import evaluate_policy, load_policy, save_policy, scenario_pool  # noqa: E402
from iql_torch.rl import ConvQ, MapPoolEnv, VINQ, map_channels  # noqa: E402
from iql_torch.world import GridMap, MapFilePool, shortest_path_lengths  # noqa: E402

BIG = 1e4
ROOMS = GridMap.from_ascii(
    "......#.\n"
    ".####.#.\n"
    ".#....#.\n"
    ".#.##...\n"
    "...#..#.\n"
    "##.#.##.\n"
    "....#...",
    name="rooms",
)
GOAL = (5, 2)


def _grid(grid_map, goal, agent=(0, 0)):
    H, W = grid_map.height, grid_map.width
    obs = grid_map.obstacles.unsqueeze(0)
    return map_channels(obs, torch.tensor([goal[1] * W + goal[0]]), torch.tensor([agent[1] * W + agent[0]]))


def _reference_vi(grid_map, goal, k, n_actions, corner_cutting):
    """Plain value iteration, k sweeps from D = inf (0 at the goal), on the env's move table; float64."""
    t = build_tables(grid_map.obstacles, n_actions, corner_cutting)
    W, S = grid_map.width, grid_map.n_cells
    cost = move_lengths(n_actions, dtype=torch.float64).tolist()
    g = goal[1] * W + goal[0]
    d = [math.inf] * S
    d[g] = 0.0
    for _ in range(k):
        new = list(d)
        for s in range(S):
            if s == g or not bool(t.free[0, s]):
                continue
            best = math.inf
            for a in range(n_actions):
                if bool(t.legal[0, s, a]):
                    best = min(best, cost[a] + d[int(t.next_cell[0, s, a])])
            new[s] = best
        d = new
    return torch.tensor(d, dtype=torch.float64).view(grid_map.height, grid_map.width)


# ----------------------------------------------------------------------------- the hand-set VIN
SHAPES = [("pad", "learned"), ("frame", "learned"), ("pad", "goal"), ("frame", "goal")]


@pytest.mark.parametrize("boundary,terminal", SHAPES)
@pytest.mark.parametrize("n_actions,corner_cutting", [(8, False), (8, True), (4, False)])
def test_planner_vin_equals_the_planners_distances(n_actions, corner_cutting, boundary, terminal):
    vin = VINQ.planner(n_actions, k=60, corner_cutting=corner_cutting, boundary=boundary, terminal=terminal)
    _, v = vin.module.plan(_grid(ROOMS, GOAL))
    v = v[0].detach().double()
    free = [(x, y) for y in range(ROOMS.height) for x in range(ROOMS.width) if ROOMS.is_free(x, y)]
    dist = shortest_path_lengths(ROOMS, free, [GOAL] * len(free), diagonal=n_actions == 8,
                                 corner_cutting=corner_cutting)
    reached = 0
    for (x, y), dd in zip(free, dist.tolist()):
        if math.isfinite(dd):
            assert abs(-float(v[y, x]) - dd) < 1e-4, ((x, y), float(v[y, x]), dd)
            reached += 1
        else:
            assert float(v[y, x]) <= -BIG / 2
    assert reached > 30
    blocked = ROOMS.obstacles
    assert (v[blocked] <= -BIG / 2).all()


@pytest.mark.parametrize("boundary,terminal", SHAPES)
@pytest.mark.parametrize("k", [1, 3, 6])
def test_k_iterations_are_k_steps_of_value_iteration(k, boundary, terminal):
    for n_actions, cc in ((8, False), (8, True), (4, False)):
        with torch.no_grad():
            _, v = VINQ.planner(n_actions, k=k, corner_cutting=cc, boundary=boundary,
                                terminal=terminal).module.plan(_grid(ROOMS, GOAL))
        ref = _reference_vi(ROOMS, GOAL, k, n_actions, cc)
        fin = torch.isfinite(ref)
        assert torch.allclose(-v[0].double()[fin], ref[fin], atol=1e-4)
        assert (v[0][~fin] <= -BIG / 2).all()
        assert 1 < int(fin.sum()) < ROOMS.n_free  # some cells are beyond k moves


@pytest.mark.parametrize("boundary,terminal", SHAPES)
def test_planner_action_values_are_reward_plus_next_value(boundary, terminal):
    k = 40
    vin = VINQ.planner(8, k=k, boundary=boundary, terminal=terminal)
    t = build_tables(ROOMS.obstacles)
    W = ROOMS.width
    cost = move_lengths(8).tolist()
    with torch.no_grad():
        _, v_prev = VINQ.planner(8, k=k - 1, boundary=boundary, terminal=terminal).module.plan(_grid(ROOMS, GOAL))
    for agent in [(0, 0), (2, 2), (7, 6), (4, 3)]:
        td = TensorDict({"map": _grid(ROOMS, GOAL, agent), "position": torch.tensor([agent])}, [1])
        with torch.no_grad():
            q = vin(td)["action_value"][0]
        s = agent[1] * W + agent[0]
        for a in range(8):
            if bool(t.legal[0, s, a]):
                n = int(t.next_cell[0, s, a])
                assert abs(float(q[a]) - (-cost[a] + float(v_prev[0].flatten()[n]))) < 1e-4
            else:
                assert float(q[a]) <= -BIG / 2  # a bump


def test_vin_runs_on_any_map_size_and_leading_dims():
    vin = VINQ(8, k=4, hidden=5)
    for H, W in ((3, 3), (7, 11)):
        td = TensorDict({"map": torch.rand(2, 3, 3, H, W), "position": torch.zeros(2, 3, 2, dtype=torch.long)}, [2, 3])
        assert vin(td)["action_value"].shape == (2, 3, 8)
    with pytest.raises(ValueError, match="position must be"):
        vin.module(torch.zeros(2, 3, 4, 4), torch.zeros(3, 2, dtype=torch.long))
    with pytest.raises(ValueError, match="set_planner_weights needs"):
        VINQ(8, k=2, hidden=2).module.set_planner_weights()


# ----------------------------------------------------------------------------- the conv net
def test_conv_q_is_fully_convolutional_and_trains():
    net = ConvQ(8, channels=(6, 6))
    torch.manual_seed(0)
    small = torch.zeros(1, 3, 5, 5)
    big = torch.zeros(1, 3, 9, 9)
    small[0, 0, 1, 1] = big[0, 0, 1, 1] = 1.0
    pos = torch.tensor([[0, 0]])
    # receptive field 2 layers + 1x1: the top-left corner sees only cells within 2 of it, framed alike
    a = net.module(small, pos)
    b = net.module(big, pos)
    assert torch.allclose(a, b, atol=1e-6)
    loss = net.module(torch.rand(4, 3, 6, 6), torch.randint(0, 6, (4, 2))).pow(2).sum()
    loss.backward()
    assert all(p.grad is not None for p in net.parameters())
    assert pickle.loads(pickle.dumps(net)).config == {"n_actions": 8, "channels": [6, 6]}


def test_save_and_load_policy_round_trip(tmp_path):
    for net in (ConvQ(4, channels=(3,)), VINQ(8, k=3, hidden=4, in_keys={"map": "grid"})):
        p = save_policy(net, tmp_path / "p.pt")
        back = load_policy(p)
        assert type(back) is type(net) and back.config == net.config and back.in_keys == net.in_keys
        key = net.in_keys[0]
        td = TensorDict({key: torch.rand(2, 3, 5, 6), "position": torch.tensor([[1, 2], [5, 4]])}, [2])
        assert torch.equal(back(td.clone())["action_value"], net(td.clone())["action_value"])
    assert sorted(f.name for f in tmp_path.iterdir()) == ["p.pt"]  # no temporary left behind
    torch.save({"format": "other/1"}, tmp_path / "o.pt")
    with pytest.raises(ValueError, match="format 'other/1'"):
        load_policy(tmp_path / "o.pt")
    with pytest.raises(TypeError, match="ConvQ, VINQ, GPPNQ, DilatedConvQ, GoalMLP or OneHotQ"):
        save_policy(nn.Linear(2, 2), tmp_path / "x.pt")


# ----------------------------------------------------------------------------- evaluation
def test_planner_policy_scores_100_percent_and_gap_0():
    vin = VINQ.planner(8, k=60)  # deeper than any of these paths (in moves)
    res = evaluate_policy(vin, "random:16x16:0.2", episodes=12, seed=5)
    o = res["overall"]
    assert (o["success_rate"], o["mean_gap"], o["optimal_rows"]) == (1.0, 0.0, 12)
    for r in res["rows"]:
        assert r["gap"] == 0.0 and r["octile"] == pytest.approx(r["optimum"], abs=1e-9) and r["steps"] == r["moves"]
    # the same maps are drawn again for the same seeds: an env seeded 5 + b
    env = MapPoolEnv("random:16x16:0.2", batch_size=1, seed=5 + 3)
    env.reset()
    assert [int(c) for c in env.cell_to_xy(env.state.goal)[0]] == res["rows"][3]["goal"]
    rooms = scenario_pool("room-32-32-4", rows=6)
    res = evaluate_policy(vin, rooms)
    assert res["overall"]["success_rate"] == 1.0 and res["overall"]["mean_gap"] == 0.0
    assert [r["pool_row"] for r in res["rows"]] == list(range(6))
    assert json.loads(json.dumps(res))["overall"]["rows"] == 6


class _Prefer(nn.Module):
    """Action values preferring heading ``a`` (1 there, 0 elsewhere), whatever the state."""

    def __init__(self, a, n_actions=8):
        super().__init__()
        self.a, self.n = a, n_actions

    def forward(self, position):
        q = torch.zeros(*position.shape[:-1], self.n)
        q[..., self.a] = 1.0
        return q


def test_evaluate_numbers_on_a_hand_made_policy():
    # "....\n.#..": always east when legal, else the lowest legal heading.
    # row 0: (0,0) -> (3,0): E, E, E: reached in 3 steps, octile 3, gap 0.
    # row 1: (0,1) -> (3,1): E blocked, NE cuts the corner of (1,1): N to (0,0), then E, E, E to (3,0);
    #        there only W (heading 4) is legal among 0..4 ... back to (2,0), E again: a loop, truncated at 12.
    # row 2: (3,1) -> (0,0): E off the map; NE off; N to (3,0); E off, ..., W to (2,0), E to (3,0): a loop.
    m = GridMap.from_ascii("....\n.#..", name="hand")
    pool = MapFilePool.from_maps([m], [[((0, 0), (3, 0)), ((0, 1), (3, 1)), ((3, 1), (0, 0))]], pick="seed")
    pol = TensorDictModule(_Prefer(0), in_keys=["position"], out_keys=["action_value"])
    res = evaluate_policy(pol, pool, max_steps=12)
    rows = res["rows"]
    assert [r["reached"] for r in rows] == [True, False, False]
    assert (rows[0]["steps"], rows[0]["moves"], rows[0]["octile"], rows[0]["gap"], rows[0]["optimum"]) == (3, 3, 3.0, 0.0, 3.0)
    assert rows[1]["steps"] == rows[2]["steps"] == 12 and rows[1]["gap"] is None
    # (0,1) N (0,0), E (1,0), E (2,0), SE (3,1) (SE from (1,0) would cut the corner of (1,1))
    assert rows[1]["optimum"] == pytest.approx(3 + math.sqrt(2))
    o = res["overall"]
    assert (o["rows"], o["successes"], o["success_rate"], o["mean_gap"], o["mean_steps"], o["worst_steps"]) == (
        3, 1, 1 / 3, 0.0, 3.0, 3)
    # a detour with a known gap, on an open 3x3 from (0,0) to (2,0), ranking SE > E > N > the rest:
    # SE (1,1), SE (2,2), then SE and E are off the map: N (2,1), N (2,0). 2 sqrt2 + 2 against 2.
    open3 = GridMap.from_ascii("...\n...\n...", name="open")
    pool = MapFilePool.from_maps([open3], [[((0, 0), (2, 0))]], pick="seed")
    res = evaluate_policy(TensorDictModule(_PreferList([7, 0, 2]), in_keys=["position"], out_keys=["action_value"]),
                          pool, max_steps=10)
    r = res["rows"][0]
    assert r["reached"] and r["steps"] == 4 and r["moves"] == 4 and r["optimum"] == 2.0
    assert r["octile"] == pytest.approx(2 + 2 * math.sqrt(2)) and r["gap"] == pytest.approx(math.sqrt(2))
    assert res["overall"]["mean_gap"] == pytest.approx(math.sqrt(2)) and res["overall"]["optimal_rows"] == 0


class _Recording(nn.Module):
    """Prefers east; records the batch size of every call."""

    def __init__(self):
        super().__init__()
        self.sizes = []

    def forward(self, position):
        self.sizes.append(int(position.shape[0]))
        q = torch.zeros(*position.shape[:-1], 8)
        q[..., 0] = 1.0
        return q


def test_evaluate_calls_the_policy_on_the_running_envs_only():
    # a 1x5 corridor going east from x = 0, 1, 2, 3 to the goal at x = 4: the envs finish after
    # 4, 3, 2, 1 steps, so the policy sees 4, 3, 2, 1 envs; the numbers are those of each row alone
    corridor = GridMap.from_ascii(".....", name="corridor")
    pool = MapFilePool.from_maps([corridor], [[((x, 0), (4, 0)) for x in range(4)]], pick="seed")
    rec = _Recording()
    res = evaluate_policy(TensorDictModule(rec, in_keys=["position"], out_keys=["action_value"]), pool)
    assert rec.sizes == [4, 3, 2, 1]
    assert [r["steps"] for r in res["rows"]] == [4, 3, 2, 1] and all(r["gap"] == 0.0 for r in res["rows"])


class _PreferList(nn.Module):
    """Action values ranking the headings of ``order`` first, in that order."""

    def __init__(self, order, n_actions=8):
        super().__init__()
        self.q = torch.zeros(n_actions)
        for i, a in enumerate(order):
            self.q[a] = float(len(order) - i)

    def forward(self, position):
        return self.q.expand(*position.shape[:-1], -1).clone()


def test_random_policy_on_a_corridor_matches_a_hand_count():
    # a 1x3 corridor, start (0,0), goal (2,0), 4 moves: from (0,0) only E is legal, from (1,0) E or W.
    # With action values drawn from a seeded generator, the episode is E, then E (goal) or W (back to the
    # start, then E again ...): steps = 2 * (number of visits to (1,0)) - ... counted here by hand from the
    # same draws: every visit to (1,0) picks E iff q[E] > q[W].
    corridor = GridMap.from_ascii("...", name="corridor")
    pool = MapFilePool.from_maps([corridor], [[((0, 0), (2, 0))]], n_actions=4, pick="seed")

    class Random(nn.Module):
        def __init__(self):
            super().__init__()
            self.g = torch.Generator().manual_seed(3)
            self.draws = []

        def forward(self, position):
            q = torch.rand(*position.shape[:-1], 4, generator=self.g)
            self.draws.append(q[0].clone())
            return q

    net = Random()
    res = evaluate_policy(TensorDictModule(net, in_keys=["position"], out_keys=["action_value"]), pool, max_steps=50)
    steps, at, k = 0, 0, 0
    while at != 2 and steps < 50:
        q = net.draws[k]
        k += 1
        at = 1 if at == 0 else (2 if q[0] > q[2] else 0)  # E = 0, W = 2
        steps += 1
    r = res["rows"][0]
    assert r["steps"] == steps and r["reached"] == (at == 2)
    if r["reached"]:
        assert r["moves"] == steps and r["gap"] == pytest.approx(steps / 2 - 1)


# ----------------------------------------------------------------------------- the command line
def test_evaluate_command(tmp_path, capsys):
    from iql_torch.cli import main

    ck = save_policy(VINQ.planner(8, k=40), tmp_path / "vin.pt")
    out = tmp_path / "res" / "e.json"
    assert main(["evaluate", "--checkpoint", str(ck), "--pool", "random:8x8:0.2", "--episodes", "5", "--seed", "2",
                 "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["overall"]["success_rate"] == 1.0 and res["overall"]["mean_gap"] == 0.0 and len(res["rows"]) == 5
    assert res["settings"]["checkpoint"] == str(ck) and [r["seed"] for r in res["rows"]] == [2, 3, 4, 5, 6]
    assert "success 5/5 (100.0%)" in capsys.readouterr().out
    assert main(["evaluate", "--checkpoint", str(ck), "--map", "empty-8-8", "--rows", "4"]) == 0
    assert "empty-8-8 (4 rows): success 4/4" in capsys.readouterr().out
    for argv, msg in (
        ([], "needs --checkpoint"),
        (["--checkpoint", str(ck)], "give --pool SPEC, or --map"),
        (["--checkpoint", str(ck), "--pool", "random:8x8:0.2", "--map", "empty-8-8"], "not both"),
        (["--checkpoint", str(ck), "--pool", "random:8x8"], "expected random:HxW:DENSITY"),
        (["--checkpoint", str(tmp_path / "none.pt"), "--pool", "random:8x8:0.1"], "none.pt"),
        (["--checkpoint", str(ck), "--map", "empty-8-8", "--rows", "999"], "more than the"),
    ):
        assert main(["evaluate", *argv]) == 2
        assert msg in capsys.readouterr().err, argv


def test_tabular_yardstick_is_bench_maps_on_the_same_rows():
    from iql_torch.experiments import run_bench
    from iql_torch.train import TrainSettings

    vin = VINQ.planner(8, k=20)
    res = evaluate_policy(vin, scenario_pool("empty-8-8", rows=5), tabular_episodes=300)
    bench = run_bench(map_spec="empty-8-8", rows=5, train=TrainSettings(max_episodes=300), seed=0)
    for r, b in zip(res["rows"], bench["rows"], strict=True):
        assert (r["start"], r["goal"]) == (b["start"], b["goal"])
        t = r["tabular"]
        assert (t["reached"], t["octile"], t["gap"], t["episodes"]) == (b["reached"], b["octile"], b["gap"], b["episodes"])
    o = res["overall"]["tabular"]
    assert (o["success_rate"], o["mean_gap"]) == (bench["overall"]["success_rate"], bench["overall"]["mean_gap"])

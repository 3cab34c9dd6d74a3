"""Per-episode (start, goal) pairs: pools, all-pairs draws and held-out splits."""

import math

import pytest
import torch

torch.set_num_threads(1)

from torchrl.envs.utils import check_env_specs  # noqa: E402

from iql_torch.core.rng import Lane, uniform  # noqa: E402
from iql_torch.rl import GridWorldEnv, make_pipeline  # noqa: E402
from iql_torch.train import TorchLoop, NativeLoop, TrainSettings, train_tabular  # noqa: E402
from iql_torch.world import EndpointError, GridMap, GridProblem, PairPool, all_pairs, shortest_path_lengths, split_pairs  # noqa: E402

# two components: the left block {(0,0),(1,0),(0,1),(1,1)} and the right column {(3,0),(3,1),(3,2)}
TWO = GridMap.from_ascii("..#.\n..#.\n###.")
LEFT = {(0, 0), (1, 0), (0, 1), (1, 1)}
RIGHT = {(3, 0), (3, 1), (3, 2)}


def _chi2(counts, expected):
    return sum((c - e) ** 2 / e for c, e in zip(counts, expected))


def _reachable(grid_map, start, goal):
    return math.isfinite(float(shortest_path_lengths(grid_map, [start], [goal])[0]))


def _kept(env):
    """The env with its book-keeping ("rng", "moved") published, as the policy below reads "rng"."""
    from torchrl.envs import TransformedEnv

    from iql_torch.rl import Bookkeeping

    return TransformedEnv(env, Bookkeeping())


def _policy(td):
    """A batch-independent deterministic policy (a function of each env's own observation)."""
    td["action"] = (td["observation"] * 5 + td["goal"][..., 0] + td["rng"][..., 1]) % 8
    return td


# ----------------------------------------------------------------------------- draws
def test_pool_draws_every_pair_uniformly():
    pool = [[(0, 0), (3, 2)], [(1, 1), (2, 2)], [(3, 0), (0, 2)], [(2, 1), (0, 0)], [(0, 2), (3, 0)], [(1, 0), (1, 2)]]
    env = GridWorldEnv(torch.zeros(3, 4, dtype=torch.bool), pairs=pool, batch_size=6000, seed=17)
    s = env.state
    drawn = list(zip(env.cell_to_xy(s.episode_start).tolist(), env.cell_to_xy(s.goal).tolist()))
    counts = [sum(1 for a, b in drawn if [list(a), list(b)] == [list(p[0]), list(p[1])]) for p in pool]
    assert sum(counts) == 6000 and min(counts) > 0
    assert _chi2(counts, [1000] * 6) < 20.5  # chi2(5) 99.9 % quantile


def test_all_pairs_draw_follows_the_documented_distribution():
    # goal uniform over the 7 cells, start uniform over the other cells of its component:
    # P(s, g) = 1 / (7 * 3) on the left block, 1 / (7 * 2) on the right column
    env = GridWorldEnv(TWO, batch_size=21000, seed=3)
    s = env.state
    starts = [tuple(v) for v in env.cell_to_xy(s.episode_start).tolist()]
    goals = [tuple(v) for v in env.cell_to_xy(s.goal).tolist()]
    pairs = [(a, b) for comp in (LEFT, RIGHT) for a in comp for b in comp if a != b]
    assert len(pairs) == 4 * 3 + 3 * 2
    counted = {p: 0 for p in pairs}
    for a, b in zip(starts, goals):
        assert (a, b) in counted, (a, b)  # valid: distinct, same component
        counted[(a, b)] += 1
    expected = [21000 / (7 * (len(LEFT if p[1] in LEFT else RIGHT) - 1)) for p in pairs]
    assert min(counted.values()) > 0
    assert _chi2([counted[p] for p in pairs], expected) < 40.8  # chi2(17) 99.9 % quantile


def test_random_pairs_are_always_valid_on_two_components():
    env = GridWorldEnv(TWO, batch_size=64, seed=0, max_steps=3)
    roll = _kept(env).rollout(20, _policy, break_when_any_done=False)
    start = roll["position"][:, 0]
    goals = roll["goal"]
    seen = set()
    for b in range(64):
        for t in range(20):
            g = tuple(goals[b, t].tolist())
            seen.add(g)
            if t == 0 or roll["next", "done"][b, t - 1].item():  # first step of an episode
                p = tuple(roll["position"][b, t].tolist())
                assert p != g and _reachable(TWO, p, g), (b, t, p, g)
    assert seen == LEFT | RIGHT  # every free cell was a goal
    assert start.shape == (64, 2)


def test_corner_cutting_decides_which_cells_pair():
    m = GridMap.from_ascii(".#\n#.")
    with pytest.raises(EndpointError, match="no two free cells"):
        GridWorldEnv(m)
    env = GridWorldEnv(m, corner_cutting=True, batch_size=8)
    assert sorted(set(zip(env.state.episode_start.tolist(), env.state.goal.tolist()))) == [(0, 3), (3, 0)]
    assert all_pairs(m).shape[0] == 0 and all_pairs(m, corner_cutting=True).shape[0] == 2


# ----------------------------------------------------------------------------- reproducibility
def test_same_seed_same_draws_and_alone_equals_in_batch():
    pool = torch.tensor([[[0, 0], [3, 3]], [[3, 0], [0, 3]], [[1, 2], [2, 1]], [[0, 3], [3, 1]]])
    obs = torch.zeros(4, 4, dtype=torch.bool)
    kw = dict(max_steps=4, slip_prob=0.2)
    batch = _kept(GridWorldEnv(obs, pairs=pool, batch_size=5, seed=10, **kw)).rollout(
        40, _policy, break_when_any_done=False)
    again = _kept(GridWorldEnv(obs, pairs=pool, batch_size=5, seed=10, **kw)).rollout(
        40, _policy, break_when_any_done=False)
    for key in ("position", "goal", ("next", "reward"), ("next", "done")):
        assert torch.equal(batch[key], again[key])
    assert len({tuple(g) for g in batch["goal"].reshape(-1, 2).tolist()}) == 4  # several episodes, all goals
    for b in (0, 3):
        alone = _kept(GridWorldEnv(obs, pairs=pool, seed=10 + b, **kw)).rollout(
            40, _policy, break_when_any_done=False)
        for key in ("position", "goal", "rng", ("next", "reward"), ("next", "done")):
            assert torch.equal(alone[key][0], batch[key][b]), (b, key)
    for b in (1, 4):  # the all-pairs draw too
        whole = _kept(GridWorldEnv(TWO, batch_size=5, seed=2, max_steps=3)).rollout(
            30, _policy, break_when_any_done=False)
        alone = _kept(GridWorldEnv(TWO, seed=2 + b, max_steps=3)).rollout(30, _policy, break_when_any_done=False)
        assert torch.equal(alone["goal"][0], whole["goal"][b]) and torch.equal(alone["position"][0], whole["position"][b])


def test_the_draw_is_the_documented_hash():
    pool = [[(0, 0), (2, 0)], [(2, 0), (1, 0)], [(1, 0), (0, 0)]]
    env = GridWorldEnv(torch.zeros(1, 3, dtype=torch.bool), pairs=pool, batch_size=40, seed=5)
    u = uniform(torch.arange(5, 45), torch.zeros(40, dtype=torch.int64), Lane.PAIR)
    k = [int(v * 3) for v in u.tolist()]
    assert env.state.episode_start.tolist() == [pool[i][0][0] for i in k]
    assert env.state.goal.tolist() == [pool[i][1][0] for i in k]


# ----------------------------------------------------------------------------- the drawn goal is used
def test_termination_reward_and_render_use_the_drawn_goal():
    corridor = torch.zeros(1, 5, dtype=torch.bool)
    env = GridWorldEnv(corridor, pairs=[[(0, 0), (2, 0)], [(0, 0), (4, 0)]], batch_size=16, seed=0, reward="paper")
    # the reference rewards: a fixed-goal env walking east onto its goal
    ref = GridWorldEnv(corridor, starts=(0, 0), goals=(2, 0), reward="paper")
    r1 = ref.step(ref.reset().set("action", torch.tensor([0])))
    r2 = ref.step(r1["next"].set("action", torch.tensor([0])))
    ref_step, ref_goal = r1["next", "reward"].item(), r2["next", "reward"].item()
    assert r2["next", "terminated"].item() and ref_step != ref_goal
    td = env.reset()
    goal_x = td["goal"][:, 0].clone()
    assert set(goal_x.tolist()) == {2, 4} and (td["goal"][:, 1] == 0).all()
    assert torch.equal(env.state.goal, goal_x)
    ended = torch.zeros(16, dtype=torch.bool)
    for k in range(1, 5):
        td["action"] = torch.zeros(16, dtype=torch.int64)  # east
        out = env.step(td)["next"]
        term = out["terminated"].reshape(-1)
        live = ~ended
        assert torch.equal(term[live], (goal_x == k)[live]), k  # passing (2, 0) does not end a walk to (4, 0)
        r = out["reward"].reshape(-1)
        assert (r[live & term] == ref_goal).all() and (r[live & ~term] == ref_step).all()
        ended |= term
        td = out
    assert ended.all()
    b = int((goal_x == 2).nonzero()[0, 0])
    env.reset()
    print_b = env.render(b, mode="ascii")
    gx = int(env.state.goal[b])
    assert print_b.index("G") == gx


def test_exploration_follows_the_drawn_goal():
    """The pipeline's policy on a pool env acts as on a fixed env with the drawn endpoints."""
    obs = torch.zeros(6, 6, dtype=torch.bool)
    obs[1:5, 3] = True
    pool = [[(0, 0), (5, 5)], [(5, 0), (0, 4)], [(0, 5), (5, 1)]]
    pooled = GridWorldEnv(obs, pairs=pool, batch_size=6, seed=1, max_steps=400)
    starts = pooled.cell_to_xy(pooled.state.episode_start)
    goals = pooled.cell_to_xy(pooled.state.goal)
    assert len({tuple(g) for g in goals.tolist()}) >= 2
    fixed = GridWorldEnv(obs, starts=starts, goals=goals, seed=1, max_steps=400)
    wrong = GridWorldEnv(obs, starts=starts, goals=torch.roll(goals, 1, 0), seed=1, max_steps=400)
    runs = []
    for env in (pooled, fixed, wrong):
        pipe = make_pipeline(env, "iql")
        runs.append(pipe.env.rollout(12, pipe.policy, break_when_any_done=False))
    first = ~runs[1]["next", "done"].reshape(6, 12).cumsum(1).bool()  # steps before the first episode end
    first[:, 0] = True
    assert torch.equal(runs[0]["action"][first], runs[1]["action"][first])
    assert torch.equal(runs[0]["position"][first], runs[1]["position"][first])
    assert not torch.equal(runs[0]["action"][first], runs[2]["action"][first])  # the goal does steer it


def test_check_env_specs_with_pools_and_state_snapshots():
    env = GridWorldEnv(TWO, batch_size=3, seed=4, max_steps=2)
    check_env_specs(env)
    env2 = GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), pairs=torch.tensor([[0, 5], [4, 1]]), batch_size=2)
    check_env_specs(env2)
    snap = env2.state
    before = snap.goal.clone()
    _kept(env2).rollout(10, _policy, break_when_any_done=False)
    assert torch.equal(snap.goal, before)  # a snapshot stays as taken
    assert set(env2.state.goal.tolist()) <= {5, 1}


def test_fixed_goals_keep_the_problem_goals_in_the_state():
    env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), goals=[(2, 2), (0, 1)], seed=0)
    assert env.state.goal.tolist() == [8, 3] and not env.problem.random_goal
    assert env.state.goal.data_ptr() != env.problem.goal_cell.data_ptr()
    env.reset(env.reset().set("_reset", torch.tensor([[True], [False]])))
    assert env.state.goal.tolist() == [8, 3]


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "pairs, match",
    [
        ([[(0, 0), (1, 0)], [(4, 0), (0, 0)]], r"pairs\[1\]: start \(x, y\) = \(4, 0\) is off the 4x3 grid"),
        ([[(0, 0), (1, 0)], [(0, 0), (2, 1)]], r"pairs\[1\]: goal \(x, y\) = \(2, 1\) is on an obstacle"),
        ([[(1, 1), (1, 1)]], r"pairs\[0\]: start \(x, y\) = \(1, 1\) is the goal itself"),
        ([[(0, 0), (1, 0)], [(0, 1), (3, 2)]], r"pairs\[1\]: goal \(x, y\) = \(3, 2\) is unreachable from start \(x, y\) = \(0, 1\)"),
        (torch.tensor([[0, 12]]), r"pairs\[0\]: goal cell 12 is off the 4x3 grid"),
        (torch.tensor([[2, 0]]), r"pairs\[0\]: start \(x, y\) = \(2, 0\) is on an obstacle"),
    ],
)
def test_bad_pools_name_the_pair(pairs, match):
    with pytest.raises(EndpointError, match=match):
        GridWorldEnv(TWO, pairs=pairs)


def test_bad_pool_arguments():
    with pytest.raises(ValueError, match=r"shape \[P, 2, 2\]"):
        GridWorldEnv(TWO, pairs=torch.zeros(3, 3, dtype=torch.int64))
    with pytest.raises(TypeError, match="pairs"):
        GridWorldEnv(TWO, pairs=torch.zeros(1, 2, 2))
    with pytest.raises(ValueError, match="either pairs"):
        GridWorldEnv(TWO, goals=(0, 0), pairs=[[(0, 0), (1, 0)]])
    with pytest.raises(ValueError, match="goals is required"):
        GridWorldEnv(TWO, starts=(0, 0))
    two_maps = torch.zeros(2, 3, 3, dtype=torch.bool)
    with pytest.raises(NotImplementedError, match="one map shared"):
        GridWorldEnv(two_maps, pairs=[[(0, 0), (1, 0)]])
    # fixed starts and goals on a map per env keep working
    assert GridWorldEnv(two_maps, starts=(0, 0), goals=(2, 2)).state.goal.tolist() == [8, 8]


def test_the_training_loops_and_train_tabular_refuse_pools():
    p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), pairs=[[(0, 0), (2, 1)]])
    runs = (
        lambda: TorchLoop(p, "iql"),
        lambda: train_tabular(p, "iql", TrainSettings(max_episodes=2), seed=0),
        lambda: NativeLoop(p, "iql", TrainSettings(max_episodes=2), 0),
    )
    for run in runs:
        with pytest.raises(NotImplementedError, match="TorchRL env GridWorldEnv only"):
            run()


# ----------------------------------------------------------------------------- splits
def test_all_pairs_lists_every_valid_pair_once():
    got = {tuple(map(tuple, p)) for p in all_pairs(TWO).tolist()}
    want = {(a, b) for comp in (LEFT, RIGHT) for a in comp for b in comp if a != b}
    assert got == want and all_pairs(TWO).shape[0] == len(want) == 18


def test_split_is_disjoint_valid_complete_and_deterministic():
    m = GridMap.from_ascii("....#\n.##..\n...#.\n#....")
    train, held = split_pairs(m, n_eval=20, seed=7)
    every = {tuple(map(tuple, p)) for p in all_pairs(m).tolist()}
    tr = {tuple(map(tuple, p)) for p in train.tolist()}
    ev = {tuple(map(tuple, p)) for p in held.tolist()}
    assert len(tr) == train.shape[0] and len(ev) == held.shape[0] == 20
    assert not tr & ev and tr | ev == every
    for s, g in list(ev)[:5]:
        assert s != g and _reachable(m, s, g)
    again = split_pairs(m, n_eval=20, seed=7)
    assert torch.equal(again[0], train) and torch.equal(again[1], held)
    assert not torch.equal(split_pairs(m, n_eval=20, seed=8)[1], held)
    small_train, small_held = split_pairs(m, n_eval=20, seed=7, n_train=30)
    assert torch.equal(small_held, held) and small_train.shape[0] == 30
    assert {tuple(map(tuple, p)) for p in small_train.tolist()} <= tr
    # the split feeds a pool directly
    env = GridWorldEnv(m, pairs=train, batch_size=4)
    assert env.state.goal.shape == (4,)


def test_split_samples_when_there_are_too_many_pairs():
    m = GridMap.from_ascii("....\n.#..\n....")  # 11 free cells: 110 pairs
    with pytest.raises(ValueError, match="pass n_train"):
        split_pairs(m, n_eval=5, max_pairs=50)
    with pytest.raises(ValueError, match="more than max_pairs"):
        all_pairs(m, max_pairs=50)
    with pytest.raises(ValueError, match="n_eval \\+ n_train = 55 is more than max_pairs=50"):
        split_pairs(m, n_eval=10, n_train=45, max_pairs=50)
    train, held = split_pairs(m, n_eval=10, seed=1, n_train=40, max_pairs=50)
    keys = [tuple(map(tuple, p)) for p in torch.cat((train, held)).tolist()]
    assert len(keys) == len(set(keys)) == 50
    assert all(s != g and _reachable(m, s, g) for s, g in keys)
    again = split_pairs(m, n_eval=10, seed=1, n_train=40, max_pairs=50)
    assert torch.equal(again[0], train) and torch.equal(again[1], held)


def test_split_arguments_are_checked():
    with pytest.raises(ValueError, match="only 18 valid pairs"):
        split_pairs(TWO, n_eval=18)
    with pytest.raises(ValueError, match="n_eval must be an int"):
        split_pairs(TWO, n_eval=-1)


def test_pool_on_a_shipped_32x32_map_is_cheap_and_valid():
    from iql_torch.world import load_shipped

    m = load_shipped("room-32-32-4")[0]
    train, held = split_pairs(m, n_eval=200, seed=0)
    assert train.shape[0] + held.shape[0] == all_pairs(m).shape[0] == 682 * 681  # 1024 - 342 free cells, one component
    env = GridWorldEnv(m, pairs=train, batch_size=32, seed=0)
    for s, g in zip(env.state.episode_start.tolist(), env.state.goal.tolist()):
        pair = [[s % 32, s // 32], [g % 32, g // 32]]
        assert pair not in held.tolist()
    assert PairPool.build(m.obstacles, held).n_pairs == 200

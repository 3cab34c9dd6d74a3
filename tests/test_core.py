"""The functional core against hand-computed values."""

import dataclasses
import math
import pickle

import warnings

import pytest
import torch

from iql_torch.core.choices import Schedule
from iql_torch.core.backtrack import ChainMemory, reverse_steps, reverse_sweep
from iql_torch.core.explore import (
    HeuristicContext,
    HeuristicRules,
    KeepHeading,
    schedule_tensor,
    schedule_value,
    TowardGoal,
    epsilon_at,
    goal_heading,
    masked_argmax,
    select_actions,
)
from iql_torch.core.grid import build_tables, circular_distance, transition, reward_params
from iql_torch.core.rng import Lane, choose_index, uniform, uniform_scalar
from iql_torch.core.td import expected_sarsa_target, masked_max, q_learning_target, sarsa_target, td_update
from iql_torch.core.tracking import PathHash, Streak, count_visit

T, F = True, False


# ----------------------------------------------------------------------------- rng
def test_uniform_matches_scalar_reference_and_is_in_range():
    seed = torch.tensor([0, 1, 2**40 + 7, 123456789])
    counter = torch.tensor([0, 5, 2**33 + 1, 99])
    for lane in Lane:
        u = uniform(seed, counter, lane)
        assert u.dtype == torch.float32 and bool(((u >= 0) & (u < 1)).all())
        for i in range(4):
            assert float(u[i]) == uniform_scalar(int(seed[i]), int(counter[i]), lane)


def test_uniform_streams_differ_by_seed_counter_and_lane_and_look_uniform():
    n = 20000
    a = uniform(torch.zeros(n, dtype=torch.long), torch.arange(n), Lane.EXPLORE)
    b = uniform(torch.ones(n, dtype=torch.long), torch.arange(n), Lane.EXPLORE)
    c = uniform(torch.zeros(n, dtype=torch.long), torch.arange(n), Lane.CHOICE)
    assert (a != b).float().mean() > 0.99 and (a != c).float().mean() > 0.99
    for u in (a, b, c):
        assert abs(u.mean().item() - 0.5) < 0.01
        hist = torch.histc(u, bins=10, min=0, max=1) / n
        assert bool(((hist - 0.1).abs() < 0.01).all())
    # neighbouring seeds are uncorrelated
    assert abs(torch.corrcoef(torch.stack([a, b]))[0, 1].item()) < 0.03


def test_uniform_with_lane_tensor_equals_separate_calls():
    s, c = torch.tensor([4, 9]), torch.tensor([10, 11])
    both = uniform(s[:, None], c[:, None], torch.tensor([0, 3]))
    assert torch.equal(both[:, 0], uniform(s, c, 0)) and torch.equal(both[:, 1], uniform(s, c, 3))


def test_uniform_rejects_wrong_dtype():
    with pytest.raises(TypeError, match="int64"):
        uniform(torch.tensor([1.0]), torch.tensor([0]), 0)


def test_choose_index_picks_kth_candidate():
    m = torch.tensor([[F, T, F, T, T], [T, F, F, F, F], [F, F, F, F, F]])
    assert choose_index(m, torch.tensor([0.0, 0.5, 0.5])).tolist() == [1, 0, 0]
    assert choose_index(m, torch.tensor([0.34, 0.99, 0.1])).tolist() == [3, 0, 0]
    assert choose_index(m, torch.tensor([0.9999, 0.0, 0.0])).tolist() == [4, 0, 0]


# ----------------------------------------------------------------------------- grid
def test_transition_reward_and_termination_by_hand():
    obs = torch.zeros(3, 3, dtype=torch.bool)
    t = build_tables(obs)
    z = torch.zeros(3, dtype=torch.long)
    cell = torch.tensor([4, 4, 0])
    action = torch.tensor([1, 0, 4])  # NE -> cell 2 (goal), E -> 5, W from corner -> bump
    out = transition(t, z, cell, action, torch.tensor([2, 2, 2]), reward_params("octile", 3), None, z, z)
    assert out.next_cell.tolist() == [2, 5, 0]
    assert out.terminated.tolist() == [T, F, F]
    assert out.bumped.tolist() == [F, F, T]
    assert torch.allclose(out.reward, torch.tensor([-math.sqrt(2), -1.0, -6.0]))
    assert torch.allclose(out.moved, torch.tensor([math.sqrt(2), 1.0, 0.0]))
    paper = transition(t, z, cell, action, torch.tensor([2, 2, 2]), reward_params("paper", 3), None, z, z)
    assert torch.allclose(paper.reward, torch.tensor([1.0 - 0.01, -0.01, -1.01]))


# ----------------------------------------------------------------------------- td
def test_q_learning_bootstraps_through_truncation_not_termination():
    r = torch.tensor([-1.0, -1.0])
    nq = torch.tensor([[-3.0, -2.0], [-3.0, -2.0]])
    legal = torch.ones(2, 2, dtype=torch.bool)
    g = torch.tensor([0.9, 0.9])
    # env 0 truncated (terminated=False) bootstraps, env 1 reached the goal does not
    tgt = q_learning_target(r, nq, legal, g, torch.tensor([F, T]))
    assert torch.allclose(tgt, torch.tensor([-1.0 + 0.9 * -2.0, -1.0]))


def test_max_is_over_legal_actions_only():
    nq = torch.tensor([[0.0, -4.0, -2.0]])
    legal = torch.tensor([[F, T, T]])
    assert masked_max(nq, legal).item() == -2.0
    tgt = q_learning_target(torch.tensor([-1.0]), nq, legal, torch.tensor([1.0]), torch.tensor([F]))
    assert tgt.item() == -3.0


def test_sarsa_and_expected_sarsa_by_hand():
    assert sarsa_target(torch.tensor([-1.0]), torch.tensor([-5.0]), torch.tensor([0.5]), torch.tensor([F])).item() == -3.5
    assert sarsa_target(torch.tensor([-1.0]), torch.tensor([-5.0]), torch.tensor([0.5]), torch.tensor([T])).item() == -1.0
    nq = torch.tensor([[-1.0, -3.0, -100.0]])
    legal = torch.tensor([[T, T, F]])
    # eps = 0.5: greedy -1 w.p. 0.75, -3 w.p. 0.25 -> -1.5; target -1 + 1 * -1.5
    e = expected_sarsa_target(torch.tensor([-1.0]), nq, legal, torch.tensor([0.5]), torch.tensor([1.0]), torch.tensor([F]))
    assert e.item() == pytest.approx(-2.5)
    assert td_update(torch.tensor([-2.0]), torch.tensor([-4.0]), torch.tensor([0.25])).item() == -2.5


# ----------------------------------------------------------------------------- explore
def test_schedules_by_hand():
    assert schedule_value(Schedule("inverse", 1.0, 0.0), 5) == pytest.approx(0.2)
    assert schedule_value(Schedule("multiplicative", 1.0, 0.01, 0.5), 3) == pytest.approx(0.25)
    assert schedule_value(Schedule("multiplicative", 1.0, 0.3, 0.5), 3) == pytest.approx(0.3)
    assert schedule_value(Schedule("linear", 1.0, 0.2, 4), 3) == pytest.approx(0.6)
    assert schedule_value(Schedule("linear", 1.0, 0.2, 4), 50) == pytest.approx(0.2)
    assert schedule_value(Schedule("constant", 0.3), 1000) == pytest.approx(0.3)
    with pytest.raises(ValueError, match="unknown epsilon schedule"):
        Schedule("cosine")
    p = torch.stack([schedule_tensor(Schedule("inverse")), schedule_tensor(Schedule("linear", 1.0, 0.0, 2))])
    assert epsilon_at(p, torch.tensor([4, 2])).tolist() == [0.25, 0.5]


@pytest.mark.parametrize(
    "dx,dy,expected",
    [(3, 0, 0), (3, -3, 1), (0, -2, 2), (-1, -1, 3), (-4, 0, 4), (-2, 2, 5), (0, 1, 6), (5, 5, 7), (5, -1, 0), (5, -3, 1)],
)
def test_goal_heading_points_at_the_goal(dx, dy, expected):
    r, c = torch.tensor([10]), torch.tensor([10])
    assert goal_heading(r, c, r + dy, c + dx, 8).item() == expected


def test_goal_heading_4_actions():
    r, c = torch.tensor([5]), torch.tensor([5])
    assert goal_heading(r, c, r - 3, c + 1, 4).item() == 1  # mostly north
    assert goal_heading(r, c, r + 1, c - 4, 4).item() == 2  # mostly west


def _ctx(legal, goal_dxdy=(3, 0), prev=0):
    legal = torch.tensor([legal])
    r, c = torch.tensor([5]), torch.tensor([5])
    return HeuristicContext(r, c, r + goal_dxdy[1], c + goal_dxdy[0], torch.tensor([prev]), legal, 8)


def test_default_heuristic_tiers_by_hand():
    rules = HeuristicRules.default()
    allowed = [T] * 8
    assert rules(_ctx(allowed)).nonzero()[:, 1].tolist() == [0]  # a) goal heading (east)
    no_e = [F] + [T] * 7
    assert rules(_ctx(no_e)).nonzero()[:, 1].tolist() == [1, 7]  # b) a_g +- 1
    only_far = [F, F, T, T, T, T, T, F]
    assert rules(_ctx(only_far)).nonzero()[:, 1].tolist() == [2, 6]  # c) a_g +- 2
    back = [F, F, F, T, T, T, F, F]  # only the backward headings; d) keeps the previous heading
    assert rules(_ctx(back, prev=4)).nonzero()[:, 1].tolist() == [3, 4, 5]
    assert rules(_ctx([F, F, F, F, T, F, F, F], prev=0)).nonzero()[:, 1].tolist() == [4]  # fallback: any legal


def test_custom_rules_plug_in_and_are_validated():
    rules = HeuristicRules([TowardGoal(4)])  # always head away from the goal
    assert rules(_ctx([T] * 8)).nonzero()[:, 1].tolist() == [4]
    bad = HeuristicRules([lambda ctx: torch.ones(1, 3, dtype=torch.bool)])
    with pytest.raises(ValueError, match="expected bool"):
        bad(_ctx([T] * 8))
    with pytest.raises(TypeError, match="must be callable"):
        HeuristicRules([3])
    assert KeepHeading(0)(_ctx([T] * 8, prev=5)).nonzero()[:, 1].tolist() == [5]


def _heads(rule, ctx):
    return rule(ctx).nonzero()[:, 1].tolist()


def test_rule_objects_by_hand():
    east = _ctx([T] * 8)  # goal straight east: a_g = 0
    assert _heads(TowardGoal(0), east) == [0]
    assert _heads(TowardGoal(1), east) == [1, 7]
    assert _heads(TowardGoal(2), east) == [2, 6]
    assert _heads(TowardGoal(4), east) == [4]
    assert _heads(TowardGoal(5), east) == []  # no heading is 5 steps away on 8 headings
    assert _heads(TowardGoal(1), _ctx([T] * 8, goal_dxdy=(-2, 2))) == [4, 6]  # a_g = 5 (south-west)
    assert _heads(KeepHeading(1), _ctx([T] * 8, prev=0)) == [0, 1, 7]
    assert _heads(KeepHeading(), _ctx([T] * 8, prev=5)) == [4, 5, 6]
    assert _heads(KeepHeading(2), _ctx([T] * 8, prev=7)) == [0, 1, 5, 6, 7]
    # the raw masks ignore legality (HeuristicRules intersects them with the legal moves)
    assert _heads(TowardGoal(0), _ctx([F] * 8)) == [0]
    r = torch.tensor([5])
    four = HeuristicContext(r, r, r, r + 3, torch.tensor([3]), torch.ones(1, 4, dtype=torch.bool), 4)
    assert _heads(TowardGoal(1), four) == [1, 3] and _heads(KeepHeading(1), four) == [0, 2, 3]


def _old_toward_goal(offset):  # the closure factories the rule objects replaced, verbatim
    def rule(ctx):
        a_g = goal_heading(ctx.row, ctx.col, ctx.goal_row, ctx.goal_col, ctx.n_actions)
        a = torch.arange(ctx.n_actions, device=ctx.legal.device)
        return circular_distance(a.unsqueeze(0), a_g.unsqueeze(-1), ctx.n_actions) == offset

    return rule


def _old_keep_heading(spread=1):
    def rule(ctx):
        a = torch.arange(ctx.n_actions, device=ctx.legal.device)
        return circular_distance(a.unsqueeze(0), ctx.prev_action.unsqueeze(-1), ctx.n_actions) <= spread

    return rule


@pytest.mark.parametrize("n_actions", [4, 8])
def test_rule_objects_give_the_old_closures_masks(n_actions):
    g = torch.Generator().manual_seed(5)
    b = 500
    row, col, gr, gc = torch.randint(0, 9, (4, b), generator=g)
    ctx = HeuristicContext(row, col, gr, gc, torch.randint(0, n_actions, (b,), generator=g),
                           torch.rand(b, n_actions, generator=g) < 0.5, n_actions)
    for k in range(n_actions):
        assert torch.equal(TowardGoal(k)(ctx), _old_toward_goal(k)(ctx)), k
        assert torch.equal(KeepHeading(k)(ctx), _old_keep_heading(k)(ctx)), k
    old = HeuristicRules([_old_toward_goal(0), _old_toward_goal(1), _old_toward_goal(2), _old_keep_heading(1)])
    assert torch.equal(HeuristicRules.default()(ctx), old(ctx))


def test_rule_objects_are_values():
    assert TowardGoal(1) == TowardGoal(offset=1) and hash(TowardGoal(1)) == hash(TowardGoal(1))
    assert TowardGoal(1) != TowardGoal(2) and TowardGoal(1) != KeepHeading(1)
    assert KeepHeading() == KeepHeading(1) and len({KeepHeading(), KeepHeading(1), KeepHeading(0)}) == 2
    assert repr(TowardGoal(2)) == "TowardGoal(offset=2)" and repr(KeepHeading()) == "KeepHeading(spread=1)"
    d = HeuristicRules.default()
    assert d.rules == (TowardGoal(0), TowardGoal(1), TowardGoal(2), KeepHeading(1))
    assert d == HeuristicRules.default() and hash(d) == hash(HeuristicRules.default())
    assert HeuristicRules([TowardGoal(0)]) == HeuristicRules((TowardGoal(0),)) != d
    assert d.heading_only and not HeuristicRules([TowardGoal(0), lambda ctx: ctx.legal]).heading_only
    with pytest.raises(dataclasses.FrozenInstanceError):
        TowardGoal(1).offset = 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.rules = ()
    for bad in (1.5, True, "1", None):
        with pytest.raises(TypeError, match=rf"offset must be an int, got {bad!r}"):
            TowardGoal(bad)
    with pytest.raises(ValueError, match="spread must be >= 0, got -1"):
        KeepHeading(-1)
    assert TowardGoal(torch.tensor(2)).offset == 2 and type(TowardGoal(torch.tensor(2)).offset) is int


def _north(ctx):  # a module-level custom rule pickles by reference
    return torch.zeros_like(ctx.legal).index_fill_(1, torch.tensor([2]), True)


def test_rules_and_explorer_pickle():
    for obj in (TowardGoal(0), TowardGoal(3), KeepHeading(), KeepHeading(0), HeuristicRules.default(),
                HeuristicRules([]), HeuristicRules([_north, KeepHeading(2)])):
        back = pickle.loads(pickle.dumps(obj))
        assert back == obj and type(back) is type(obj) and hash(back) == hash(obj)
    ctx = _ctx([F, T, T, F, T, T, T, T], goal_dxdy=(2, -2), prev=3)
    d = HeuristicRules.default()
    assert torch.equal(pickle.loads(pickle.dumps(d))(ctx), d(ctx))

    from iql_torch.learn import ALGOS, Explorer

    ex = Explorer([ALGOS["iql"], ALGOS["cql"], ALGOS["iql"]], 8)
    back = pickle.loads(pickle.dumps(ex))
    assert back.rules == HeuristicRules.default()
    cell, goal = torch.tensor([0, 5, 14]), torch.tensor([15, 15, 15])
    legal = torch.tensor([[T, F, T, T, F, T, T, T]] * 3)
    args = (cell, goal, 4, torch.tensor([0, 3, 6]), torch.tensor([1, 2, 4]), torch.ones(3),
            torch.arange(3), torch.zeros(3, dtype=torch.int64))
    q = torch.zeros(3, 8)
    for counter in range(5):
        args = args[:-1] + (torch.full((3,), counter),)
        assert torch.equal(back.select(q, legal, *args), ex.select(q, legal, *args))


def test_native_rule_table_reads_the_rule_objects():
    from iql_torch.train.native import rule_table

    assert rule_table(HeuristicRules.default()).tolist() == [[0, 0], [0, 1], [0, 2], [1, 1]]
    assert rule_table(None).tolist() == [[0, 0], [0, 1], [0, 2], [1, 1]]
    assert rule_table([KeepHeading(0), TowardGoal(3)]).tolist() == [[1, 0], [0, 3]]
    assert rule_table(HeuristicRules([])).shape == (0, 2)

    class Sneaky(TowardGoal):  # a subclass may compute anything: not the native rule
        pass

    for custom, name in ((_north, "_north"), (lambda ctx: ctx.legal, "<lambda>"), (Sneaky(0), "Sneaky(offset=0)")):
        with pytest.raises(NotImplementedError, match="torch backend") as e:
            rule_table(HeuristicRules([TowardGoal(0), custom]))
        assert name in str(e.value) and "TowardGoal/KeepHeading" in str(e.value)


def test_auto_backend_runs_custom_rules_on_torch():
    from iql_torch.train import TorchLoop, TrainSettings, train_tabular
    from iql_torch.world import GridProblem

    p = GridProblem.build(torch.zeros(4, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 3), batch_size=2)
    s = TrainSettings(max_episodes=20, repeat=2)
    rules = HeuristicRules([_north, TowardGoal(1)])
    from iql_torch.train import SlowBackendWarning, native_available

    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = train_tabular(p, "iql", s, seed=3, rules=rules, backend="auto")
    assert [type(x.message) for x in w] == ([SlowBackendWarning] if native_available() else [])
    ref = TorchLoop(p, "iql", s, seed=3, rules=rules).run()
    assert res.backend == "torch" and torch.equal(res.q, ref.q)
    with pytest.raises(NotImplementedError, match="_north"):
        train_tabular(p, "iql", s, seed=3, rules=rules, backend="native")


def test_masked_argmax_ties_and_mask():
    q = torch.tensor([[1.0, 5.0, 5.0, 0.0], [9.0, 1.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    legal = torch.tensor([[T, T, T, T], [F, T, T, T], [F, F, F, F]])
    assert masked_argmax(q, legal).tolist() == [1, 1, 0]


def test_select_actions_explore_branch_uses_heuristic_only_where_asked():
    q = torch.zeros(2, 8)
    q[:, 3] = 1.0
    legal = torch.ones(2, 8, dtype=torch.bool)
    heur = torch.zeros(2, 8, dtype=torch.bool)
    heur[:, 6] = True
    eps = torch.tensor([1.0, 1.0])
    a, explored = select_actions(q, legal, eps, torch.tensor([0.2, 0.2]), torch.tensor([0.0, 0.0]), heur,
                                 torch.tensor([T, F]))
    assert a.tolist() == [6, 0] and explored.tolist() == [T, T]
    a, explored = select_actions(q, legal, torch.tensor([0.1, 0.1]), torch.tensor([0.2, 0.05]),
                                 torch.tensor([0.99, 0.99]), heur, torch.tensor([T, F]))
    assert a.tolist() == [3, 7] and explored.tolist() == [F, T]


# ----------------------------------------------------------------------------- backtrack
def _corridor_chain(mem, row, cells, reward=-1.0):
    n = mem.length.shape[0]
    for s in cells:
        mask = torch.zeros(n, dtype=torch.bool)
        mask[row] = True
        mem.append(mask, torch.full((n,), s), torch.zeros(n, dtype=torch.long), torch.full((n,), reward))


def test_reverse_sweep_hand_computed():
    # corridor 0 -> 1 -> 2 -> goal 3, one action, alpha 0.5, gamma 0.9, r = -1
    mem = ChainMemory.empty(1, 8)
    _corridor_chain(mem, 0, [0, 1, 2])
    q = torch.zeros(1, 4, 1)
    legal = torch.ones(1, 4, 1, dtype=torch.bool)
    reverse_sweep(q, mem, torch.tensor([0]), legal, torch.tensor([0]), 0.5, 0.9)
    q2 = 0.5 * -1.0
    q1 = 0.5 * (-1.0 + 0.9 * q2)
    q0 = 0.5 * (-1.0 + 0.9 * q1)
    assert q[0, :3, 0].tolist() == pytest.approx([q0, q1, q2])


def test_reverse_sweep_with_loops_visits_repeated_pairs_in_reverse_order():
    # chain 0 -> 1 -> 0 -> 1 -> goal: (1,0) is updated twice, the later occurrence first
    mem = ChainMemory.empty(1, 8)
    _corridor_chain(mem, 0, [0, 1, 0, 1])
    q = torch.zeros(1, 3, 1)
    legal = torch.ones(1, 3, 1, dtype=torch.bool)
    reverse_sweep(q, mem, torch.tensor([0]), legal, torch.tensor([0]), 0.5, 1.0)
    q1 = -0.5  # k=3, terminal
    q0 = 0.5 * (-1 + q1)  # k=2
    q1 = q1 + 0.5 * (-1 + q0 - q1)  # k=1
    q0 = q0 + 0.5 * (-1 + q1 - q0)  # k=0
    assert q[0, 0, 0].item() == pytest.approx(q0) and q[0, 1, 0].item() == pytest.approx(q1)


def test_batched_sweep_equals_one_env_at_a_time():
    torch.manual_seed(0)
    b, s, a, cap = 5, 12, 4, 30
    mem = ChainMemory.empty(b, cap)
    lengths = [3, 17, 1, 30, 9]
    for i, n in enumerate(lengths):
        for _ in range(n):
            mask = torch.zeros(b, dtype=torch.bool)
            mask[i] = True
            mem.append(mask, torch.randint(0, s, (b,)), torch.randint(0, a, (b,)), -torch.rand(b))
    legal = torch.rand(1, s, a) > 0.3
    q0 = torch.randn(b, s, a)
    batched = q0.clone()
    reverse_sweep(batched, mem, torch.tensor([0, 1, 3, 4, 2]), legal, torch.zeros(b, dtype=torch.long), 0.3, 0.95)
    single = q0.clone()
    for i in range(b):
        reverse_sweep(single, mem, torch.tensor([i]), legal, torch.zeros(b, dtype=torch.long), 0.3, 0.95)
    assert torch.equal(batched, single)
    # rows not selected are untouched
    part = q0.clone()
    reverse_sweep(part, mem, torch.tensor([1]), legal, torch.zeros(b, dtype=torch.long), 0.3, 0.95)
    assert torch.equal(part[[0, 2, 3, 4]], q0[[0, 2, 3, 4]])


def test_reverse_steps_order_and_flags():
    mem = ChainMemory.empty(2, 5)
    _corridor_chain(mem, 0, [4, 5, 6])
    _corridor_chain(mem, 1, [9])
    steps = list(reverse_steps(mem, torch.tensor([0, 1])))
    assert [st.active.tolist() for st in steps] == [[T, F], [T, F], [T, T]]
    assert [st.last.tolist() for st in steps] == [[T, F], [F, F], [F, T]]
    assert steps[0].state[0].item() == 6 and steps[2].state.tolist() == [4, 9]
    assert steps[1].next_state[0].item() == 6


# ----------------------------------------------------------------------------- tracking
def test_path_hash_and_streak():
    h = PathHash.empty(3)
    m = torch.ones(3, dtype=torch.bool)
    h.reset(m, torch.tensor([0, 0, 0]))
    for cells in ([1, 1, 2], [2, 2, 1]):
        h.push(m, torch.tensor(cells))
    assert h.h1[0] == h.h1[1] and h.h1[0] != h.h1[2] and h.length.tolist() == [3, 3, 3]
    st = Streak.empty(1)
    one = torch.tensor([T])
    path_a, path_b = PathHash.empty(1), PathHash.empty(1)
    path_a.reset(one, torch.tensor([1]))
    path_b.reset(one, torch.tensor([2]))
    seq = [(path_a, T), (path_a, T), (path_b, T), (path_b, T), (path_b, F), (path_b, T)]
    counts = [st.end_episode(one, p, torch.tensor([r])).item() for p, r in seq]
    assert counts == [1, 2, 1, 2, 0, 1]


def test_count_visit():
    v = torch.zeros(2, 3, dtype=torch.int32)
    assert count_visit(v, torch.tensor([T, F]), torch.tensor([1, 1])).tolist() == [1, 0]
    assert count_visit(v, torch.tensor([T, T]), torch.tensor([1, 2])).tolist() == [2, 1]

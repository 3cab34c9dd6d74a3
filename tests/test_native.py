"""The native (C++) per-env trainer against the pure-torch TorchLoop: bit-identical
Q-tables and metrics on tiny hand-made maps, independence of batch and thread count,
and clean refusals of what the native path does not run."""

import dataclasses
import math

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.train import native  # noqa: E402
from iql_torch.learn import ABLATIONS, ALGOS, AlgoConfig  # noqa: E402
from iql_torch.core.choices import Schedule  # noqa: E402
from iql_torch.core.explore import HeuristicRules, KeepHeading, TowardGoal  # noqa: E402
from iql_torch.core.grid import build_tables, reward_params  # noqa: E402
from iql_torch.world import GridProblem, shortest_path_lengths  # noqa: E402
from iql_torch.train import TorchLoop, TrainSettings, train_tabular  # noqa: E402

from helpers import assert_same_result as assert_same, grid  # noqa: E402

pytestmark = pytest.mark.skipif(not native.available(), reason=f"native trainer unavailable: {native.load_error()!r}")

ESARSA = AlgoConfig(name="esarsa", update="expected_sarsa")
ALL = list(ALGOS.values()) + list(ABLATIONS.values()) + [ESARSA]


MAP_A = grid(
    "......",
    ".##...",
    "...#..",
    ".#....",
    "......",
)
MAP_B = grid(
    "......",
    "...#..",
    ".#.#..",
    ".#....",
    "......",
)


def cell(x: int, y: int, w: int = 6) -> int:
    return y * w + x


def problem(obs, n_actions=8, cc=False, starts=None, goals=None, batch=1, max_steps=60, slip=None,
            reward="octile", random_start=None):
    """A GridProblem built directly from tables. ``starts``/``goals``: cells (one or per env)."""
    t = build_tables(obs, n_actions, cc)
    per_env = lambda v: torch.as_tensor(v, dtype=torch.int64).expand(batch).clone()  # noqa: E731
    m = t.n_maps
    map_index = torch.arange(batch) % m
    goal = per_env(goals)
    start = per_env(starts)
    cands = None
    if random_start is not None:
        rs = torch.as_tensor(random_start, dtype=torch.bool).expand(batch)
        start = torch.where(rs, -1, start)
        cands = t.free[map_index].clone()
        cands[torch.arange(batch), goal] = False
    slip_t = None if slip is None else torch.as_tensor(slip, dtype=torch.float32).expand(batch).clone()
    return grid_problem(t, map_index=map_index, start_cell=start, goal_cell=goal, start_candidates=cands,
                        reward=reward_params(reward, batch), max_steps=per_env(max_steps), slip_prob=slip_t)


def grid_problem(tables, **fields) -> GridProblem:
    """A GridProblem straight from tables and per-env tensors (whatever optional fields it has)."""
    names = {f.name for f in dataclasses.fields(GridProblem)}
    if "obstacles" in names:
        fields["obstacles"] = ~tables.free.view(tables.n_maps, tables.height, tables.width)
    fields.setdefault("map_names", ["m"] * tables.n_maps)
    return GridProblem(tables=tables, **{k: v for k, v in fields.items() if k in names})


def both(p, algos, settings, seed=0, rules=None):
    r1 = TorchLoop(p, algos, settings, seed=seed, rules=rules).run()
    r2 = train_tabular(p, algos, settings, seed=seed, rules=rules, backend="native")
    assert_same(r1, r2)
    return r2


@pytest.mark.slow
def test_all_algorithms_8_actions_no_corner_cutting():
    n = len(ALL)
    p = problem(MAP_A, 8, False, starts=cell(0, 0), goals=cell(5, 4), batch=n, max_steps=60)
    r = both(p, ALL, TrainSettings(max_episodes=120, repeat=3), seed=11)
    assert bool(r.metrics["converged"].any())  # the stop rule fires for some, stage 3 runs
    assert bool((r.metrics["success_history"].sum(1) > 0).all())


@pytest.mark.slow
def test_all_algorithms_4_actions_corner_cutting_slip_no_stop():
    n = len(ALL)
    p = problem(MAP_A, 4, True, starts=cell(0, 4), goals=cell(5, 0), batch=n, max_steps=50, slip=0.2)
    both(p, ALL, TrainSettings(max_episodes=80, stop_on_converge=False, repeat=3), seed=5)


@pytest.mark.slow
def test_random_starts_per_env_maps_and_goals_8_actions_corner_cutting():
    obs = torch.stack([MAP_A, MAP_B])
    algos = ["iql", "cql", "sarsa", ESARSA, "iql-no-heuristic", "iql"]
    goals = [cell(5, 4), cell(0, 0), cell(4, 2), cell(2, 0), cell(5, 0), cell(0, 4)]
    starts = [cell(0, 0), cell(5, 4), -1, -1, cell(0, 4), -1]
    rs = [s < 0 for s in starts]
    p = problem(obs, 8, True, starts=[max(s, 0) for s in starts], goals=goals, batch=6,
                max_steps=[40, 25, 60, 12, 40, 30], slip=[0.0, 0.1, 0.0, 0.3, 0.0, 0.1], random_start=rs)
    assert p.start_cell.tolist()[2] == -1 and p.map_index.tolist() == [0, 1, 0, 1, 0, 1]
    both(p, algos, TrainSettings(max_episodes=60, repeat=3), seed=[3, -1, 4, 2**40 + 1, -(2**62), 9])


def test_truncations_and_no_history():
    # a step cap below the shortest path: every episode truncates (SARSA's truncation bootstrap)
    p = problem(MAP_B, 8, False, starts=cell(0, 0), goals=cell(5, 4), batch=len(ALL), max_steps=4)
    r = both(p, ALL, TrainSettings(max_episodes=40, history=False), seed=2)
    assert "steps_history" not in r.metrics
    assert int(r.metrics["successes"].sum()) == 0 and bool((r.metrics["repeated_moves"] == -1).all())
    assert bool(r.metrics["repeated_octile"].isnan().all())
    # a start walled in (no legal move): greedy and random actions over all actions, bumps only
    walled = grid(".#....", "##....", "......")
    p = problem(walled, 8, False, starts=cell(0, 0), goals=cell(5, 2), batch=len(ALL), max_steps=7)
    assert not bool(p.tables.legal[0, 0].any())
    r = both(p, ALL, TrainSettings(max_episodes=10), seed=1)
    assert int(r.metrics["successes"].sum()) == 0
    # a cap near the shortest path: a mix of truncations and successes
    p = problem(MAP_B, 8, False, starts=cell(0, 0), goals=cell(5, 4), batch=len(ALL), max_steps=9)
    both(p, ALL, TrainSettings(max_episodes=60), seed=8)


@pytest.mark.slow
def test_schedules_stages_and_hyperparameters():
    cfgs = [
        ALGOS["iql"].replace(name="lin", schedule=Schedule("linear", 0.9, 0.05, 30.0), heuristic_episodes=3),
        ALGOS["iql"].replace(name="const", schedule=Schedule("constant", 0.3, 0.0, 1.0), eps_final=0.2),
        ALGOS["cql"].replace(name="mult", schedule=Schedule("multiplicative", 1.0, 0.2, 0.9), q_init=-1.0),
        ALGOS["sarsa"].replace(name="inv", schedule=Schedule("inverse", 0.8, 0.1, 1.0), alpha=1.0, gamma=1.0),
        ESARSA.replace(name="es-lin", schedule=Schedule("linear", 1.0, 0.0, 10.0), q_init=0.5, gamma=0.9),
        ALGOS["iql"].replace(name="h0", heuristic_episodes=0, alpha=0.5, q_init=-2.0),
    ]
    n = len(cfgs)
    p = problem(MAP_A, 8, False, starts=cell(0, 2), goals=cell(5, 1), batch=n, max_steps=30, reward="paper")
    both(p, cfgs, TrainSettings(max_episodes=70, repeat=2), seed=21)
    p = problem(MAP_B, 4, False, starts=cell(0, 2), goals=cell(5, 1), batch=n, max_steps=30, slip=0.15)
    both(p, cfgs, TrainSettings(max_episodes=50, repeat=1, stop_on_converge=False), seed=22)


@pytest.mark.slow
def test_mixed_rewards_per_env():
    p = problem(MAP_A, 8, True, starts=cell(0, 0), goals=cell(5, 4), batch=4, max_steps=40)
    p.reward = reward_params(["octile", "paper", "octile", "paper"], 4)
    both(p, ["cql", "sarsa", "iql", ESARSA], TrainSettings(max_episodes=60))


@pytest.mark.slow
def test_supported_custom_rule_sets():
    p = problem(MAP_A, 8, False, starts=cell(0, 0), goals=cell(5, 4), batch=3, max_steps=40)
    rules = HeuristicRules([KeepHeading(0), TowardGoal(3), TowardGoal(1)])
    both(p, ["iql", "iql-no-backtracking", "iql"], TrainSettings(max_episodes=40), seed=4, rules=rules)
    both(p, ["iql", "cql", "iql"], TrainSettings(max_episodes=30), seed=4, rules=HeuristicRules([]))


def test_independent_of_batch_composition_and_threads():
    algos = ["iql", "cql", "sarsa", ESARSA, "iql-no-heuristic", "iql-cql-epsilon"] * 2
    n = len(algos)
    p = problem(MAP_A, 8, False, starts=cell(0, 0), goals=cell(5, 4), batch=n, max_steps=50, slip=0.1)
    s = TrainSettings(max_episodes=80)
    seeds = torch.arange(n) * 7 + 100
    full = train_tabular(p, algos, s, seed=seeds, backend="native")
    old = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        two = train_tabular(p, algos, s, seed=seeds, backend="native")
    finally:
        torch.set_num_threads(old)
    assert_same(full, two)
    for b in (0, 3, n - 1):
        pb = problem(MAP_A, 8, False, starts=cell(0, 0), goals=cell(5, 4), batch=1, max_steps=50, slip=0.1)
        alone = train_tabular(pb, [algos[b]], s, seed=seeds[b : b + 1], backend="native")
        assert torch.equal(alone.q[0], full.q[b])
        for k, v in full.metrics.items():
            assert torch.equal(alone.metrics[k][0].nan_to_num(), v[b].nan_to_num()), k
    # reversed batch order gives the reversed results
    rev = train_tabular(p, algos[::-1], s, seed=seeds.flip(0), backend="native")
    assert torch.equal(rev.q.flip(0), full.q)


def test_refuses_what_it_cannot_run():
    p = problem(MAP_A, 8, False, starts=cell(0, 0), goals=cell(5, 4), batch=1)
    custom = HeuristicRules([lambda ctx: ctx.legal])
    with pytest.raises(NotImplementedError, match="TowardGoal"):
        train_tabular(p, "iql", TrainSettings(max_episodes=5), seed=0, rules=custom, backend="native")
    with pytest.raises(NotImplementedError, match="CPU"):
        train_tabular(p.to("meta"), "iql", TrainSettings(max_episodes=5), seed=0, backend="native")
    with pytest.raises(ValueError, match="unknown algorithm 'nope'"):
        train_tabular(p, "nope", TrainSettings(max_episodes=5), seed=0, backend="native")


def test_paper_scale_iql_converges_to_the_shortest_path():
    obs = torch.zeros(12, 12, dtype=torch.bool)
    obs[3:9, 6] = True
    p = problem(obs, 8, False, starts=cell(1, 5, 12), goals=cell(10, 6, 12), batch=3, max_steps=4 * 144)
    r = train_tabular(p, ["iql", "iql", "cql"], TrainSettings(max_episodes=3000), seed=0, backend="native")
    assert bool(r.metrics["converged"][:2].all())
    assert bool(r.greedy.reached[:2].all())
    # the planner's optimum around the wall: 7 diagonals and 2 straight moves, no corner cut
    optimum = float(shortest_path_lengths(obs, [(1, 5)], [(10, 6)])[0])
    assert optimum == pytest.approx(7 * math.sqrt(2) + 2)
    assert r.greedy.octile[:2].tolist() == pytest.approx([optimum] * 2, abs=1e-5)
    assert r.greedy.moves[:2].tolist() == [9, 9]


@pytest.mark.slow
def test_auto_trains_natively_and_the_torch_loop_allocates_its_state_on_first_use():
    p = GridProblem.build(MAP_A, starts=(0, 0), goals=(5, 4), batch_size=3)
    s = TrainSettings(max_episodes=60)
    res = train_tabular(p, ["cql", "iql", "sarsa"], s, seed=4)
    assert res.backend == "native" and res.chunk_times == [([0, 1, 2], res.wall_time)]
    ref = TorchLoop(p, ["cql", "iql", "sarsa"], s, seed=4)
    assert ref.state is None
    assert ref.q.shape == (3, p.n_cells, 8) and ref.state is not None  # first access builds the state
    assert torch.equal(ref.run().q, res.q)


@pytest.mark.slow
def test_one_backend_choice_for_the_trainer_and_batches():
    from iql_torch.train import NativeUnavailable, SlowBackendWarning, resolve_backend

    p = GridProblem.build(MAP_A, starts=(0, 0), goals=(5, 4), batch_size=2)
    custom = HeuristicRules([lambda ctx: ctx.legal])
    s = TrainSettings(max_episodes=30)
    assert resolve_backend("auto", p) == "native" and resolve_backend("auto", p, custom) == "torch"
    assert resolve_backend("auto", p.to("meta")) == "torch" and resolve_backend("torch", p) == "torch"
    for bad, why in (((p, custom), "not '<lambda>'"), ((p.to("meta"), None), "on the CPU; the problem is on meta")):
        with pytest.raises(NotImplementedError, match=why):  # ... and a ValueError, for the CLI
            resolve_backend("native", *bad)
        with pytest.raises(ValueError, match="use --backend torch"):
            resolve_backend("native", *bad)
    with pytest.raises(NativeUnavailable, match="use --backend torch"):
        train_tabular(p, ["iql", "cql"], s, seed=1, rules=custom, backend="native")
    with pytest.warns(SlowBackendWarning):  # custom rules: auto falls back to torch
        auto = train_tabular(p, ["iql", "cql"], s, seed=1, rules=custom)
    assert auto.backend == "torch"
    assert_same(auto, TorchLoop(p, ["iql", "cql"], s, seed=1, rules=custom).run())
    nat = train_tabular(p, ["iql", "cql"], s, seed=1, backend="auto")
    assert nat.backend == "native"
    assert_same(nat, TorchLoop(p, ["iql", "cql"], s, seed=1).run())

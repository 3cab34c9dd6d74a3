"""Map pools: per-episode maps, starts and goals (world.pools) and the env that draws them (rl.MapPoolEnv)."""

import math
import shutil

import pytest
import torch

torch.set_num_threads(1)

from torchrl.envs.utils import check_env_specs  # noqa: E402

from iql_torch.core.grid import build_tables  # noqa: E402
from iql_torch.core.rng import Lane, uniform  # noqa: E402
from iql_torch.rl import GridWorldEnv, MapPoolEnv, map_channels  # noqa: E402
from iql_torch.train import NativeLoop, TorchLoop, TrainSettings, train_tabular  # noqa: E402
from iql_torch.world import EndpointError, GridMap, MapFilePool, RandomMapPool, parse_pool, shipped_path, shortest_path_lengths  # noqa: E402,E501
from iql_torch.world.pairs import drawable_cells, move_labels  # noqa: E402

TINY = GridMap.from_ascii("....\n.#..", name="tiny")


def _actions(step: int, seed: torch.Tensor) -> torch.Tensor:
    """A batch-independent action sequence: a function of each env's own seed and the step."""
    return (seed * 7 + step * 3 + (seed * step) % 5) % 8


def _run(env: MapPoolEnv, steps: int):
    """Step with a fixed action sequence, resetting each env that is done: the step outputs, and the resets."""
    seeds = env.state.rng_seed.clone()
    td = env.reset()
    seen, resets = [], 0
    for k in range(steps):
        td["action"] = _actions(k, seeds)
        out = env.step(td)["next"]
        seen.append(out.clone().set("rng", torch.stack((env.state.rng_seed, env.state.rng_counter), -1)))
        done = out["done"].reshape(-1)
        td = out
        if bool(done.any()):
            resets += int(done.sum())
            td = env.reset(out.set("_reset", done.unsqueeze(-1)))
    return seen, resets


# ----------------------------------------------------------------------------- env alone == env in a batch
@pytest.mark.parametrize("pool", ["random:6x7:0.3", "files"])
def test_an_env_alone_equals_the_same_env_in_a_batch(pool):
    if pool == "files":
        pool = MapFilePool.from_files([shipped_path("empty-8-8"), shipped_path("paper-25-25")], pad=True, max_rows=30)
    batch = MapPoolEnv(pool, batch_size=4, seed=10, max_steps=6)  # short cap: many resets, many maps
    runs, resets = _run(batch, 60)
    for b in range(4):
        alone, _ = _run(MapPoolEnv(pool, batch_size=1, seed=10 + b, max_steps=6), 60)
        for x, y in zip(runs, alone, strict=True):
            for key in ("map", "position", "goal", "reward", "done", "action_mask", "rng"):
                assert torch.equal(x[key][b], y[key][0]), key
    assert resets >= 40  # every env played at least 10 episodes
    assert len({tuple(t["map"][0, 0].flatten().tolist()) for t in runs}) > 1 or pool != "random:6x7:0.3"


@pytest.mark.slow
def test_random_pool_draws_are_valid_and_blocked_at_the_density():
    pool = RandomMapPool(16, 16, 0.2)
    n = 300
    d = pool.draw(torch.arange(n) * 3 + 1, torch.arange(n) * 11)
    assert d.obstacles.shape == (n, 16, 16) and d.obstacles.dtype == torch.bool
    frac = d.obstacles.float().mean().item()
    assert abs(frac - 0.2) < 0.01  # sd 0.0014 over 76800 cells
    assert len({tuple(m.flatten().tolist()) for m in d.obstacles}) == n  # different maps
    for b in range(n):
        s, g = int(d.start[b]), int(d.goal[b])
        assert s != g
        dist = shortest_path_lengths(d.obstacles[b], [(s % 16, s // 16)], [(g % 16, g // 16)])
        assert math.isfinite(float(dist[0]))  # solvable by construction


def test_random_pool_cells_follow_the_documented_lane():
    pool = RandomMapPool(3, 4, 0.5)
    seed, counter = torch.tensor([9]), torch.tensor([5])
    d = pool.draw(seed, counter)
    key = (5 * 16 + 0) * 2**24 + torch.arange(12)
    expect = uniform(seed.expand(12), key, Lane.MAP_CELL) < 0.5
    # this first try has two connected free cells, so it is kept (asserted: the test must not pass vacuously)
    cells, _, _ = drawable_cells(move_labels(expect.view(3, 4), 8, False))
    assert cells.numel() >= 2
    assert torch.equal(d.obstacles[0].flatten(), expect)


def test_random_pool_pairs_uniform_on_an_open_map():
    # density 0: one component of 3 cells, every ordered pair with probability 1/6
    pool = RandomMapPool(1, 3, 0.0)
    n = 6000
    d = pool.draw(torch.arange(n), torch.zeros(n, dtype=torch.int64))
    counts = {}
    for s, g in zip(d.start.tolist(), d.goal.tolist()):
        counts[(s, g)] = counts.get((s, g), 0) + 1
    assert sorted(counts) == [(a, b) for a in range(3) for b in range(3) if a != b]
    chi2 = sum((c - 1000) ** 2 / 1000 for c in counts.values())
    assert chi2 < 20.5  # chi2(5) 99.9 % quantile


def test_dense_random_pool_redraws_and_fails_clearly():
    # 2 cells at density 0.9: a map with both free is rare; the pool redraws up to max_tries
    with pytest.raises(RuntimeError, match="lower the density"):
        RandomMapPool(1, 2, 0.99, max_tries=2).draw(torch.arange(3), torch.zeros(3, dtype=torch.int64))
    d = RandomMapPool(1, 2, 0.5).draw(torch.arange(20), torch.zeros(20, dtype=torch.int64))
    assert not d.obstacles.any()  # the only solvable 1x2 map is the open one


# ----------------------------------------------------------------------------- the env's state
def _check_current_map(env, td):
    p, W = env.problem, env.width
    for b in range(env.batch_size[0]):
        m = td["map"][b]
        assert m.dtype == torch.bool and torch.equal(m[0], p.obstacles[b])
        gx, gy = td["goal"][b].tolist()
        ax, ay = td["position"][b].tolist()
        assert m[1].sum() == 1 and m[1, gy, gx] == 1 and m[2].sum() == 1 and m[2, ay, ax] == 1
        assert env.state.goal[b] == gy * W + gx and env.state.cell[b] == ay * W + ax
        t = build_tables(p.obstacles[b])
        assert torch.equal(p.tables.next_cell[b], t.next_cell[0]) and torch.equal(p.tables.legal[b], t.legal[0])
        legal = t.legal[0, ay * W + ax]
        assert torch.equal(td["action_mask"][b], legal if legal.any() else torch.ones_like(legal))


def test_map_channels_and_tables_match_the_current_map():
    env = MapPoolEnv("random:5x6:0.3", batch_size=5, seed=2, max_steps=4)
    td = env.reset()
    _check_current_map(env, td)
    maps = set()
    for k in range(20):
        td["action"] = _actions(k, env.state.rng_seed)
        out = env.step(td)["next"]
        _check_current_map(env, out)
        td = out
        done = out["done"].reshape(-1)
        if bool(done.any()):
            td = env.reset(out.set("_reset", done.unsqueeze(-1)))
            _check_current_map(env, td)
        maps |= {tuple(m.flatten().tolist()) for m in env.problem.obstacles}
    assert len(maps) > 5  # the maps did change
    # map_channels by hand
    obs = torch.zeros(1, 2, 3, dtype=torch.bool)
    obs[0, 1, 0] = True
    ch = map_channels(obs, torch.tensor([5]), torch.tensor([1]))
    assert ch[0, 0].int().tolist() == [[0, 0, 0], [1, 0, 0]]
    assert ch[0, 1].int().tolist() == [[0, 0, 0], [0, 0, 1]] and ch[0, 2].int().tolist() == [[0, 1, 0], [0, 0, 0]]


def test_reset_mask_redraws_only_the_selected_envs():
    env = MapPoolEnv("random:6x6:0.25", batch_size=3, seed=0)
    td = env.reset()
    before = env.problem.obstacles.clone()
    td["action"] = torch.tensor([0, 1, 2])
    out = env.step(td)["next"]
    again = env.reset(out.set("_reset", torch.tensor([[False], [True], [False]])))
    after = env.problem.obstacles
    assert torch.equal(after[0], before[0]) and torch.equal(after[2], before[2])
    assert not torch.equal(after[1], before[1])  # counter 1: a new map
    assert env.map_counter.tolist() == [0, 1, 0]
    assert torch.equal(again["position"][0], out["position"][0])
    one = MapPoolEnv("random:6x6:0.25", batch_size=1, seed=1)  # env 1 alone: one step, then a reset
    first = one.reset()
    one.step(first.set("action", torch.tensor([1])))
    assert torch.equal(one.reset()["map"][0], again["map"][1])


@pytest.mark.parametrize("pool", ["random:4x5:0.2", "files"])
def test_check_env_specs_passes(pool):
    if pool == "files":
        pool = MapFilePool.from_maps([TINY], [[((0, 0), (3, 0)), ((0, 1), (3, 1))]])
    check_env_specs(MapPoolEnv(pool, batch_size=3, seed=1))


def test_trainers_refuse_a_map_pool_problem():
    env = MapPoolEnv("random:4x4:0.1", batch_size=2)
    for loop in (TorchLoop, NativeLoop):
        with pytest.raises(NotImplementedError, match="map pool"):
            loop(env.problem, "iql")
    with pytest.raises(NotImplementedError, match="map pool"):
        train_tabular(env.problem, "iql", TrainSettings(max_episodes=2), seed=0)


def test_fixed_map_env_unchanged_by_the_pool_code():
    env = GridWorldEnv(TINY, starts=(0, 0), goals=(3, 1), batch_size=2)
    assert env.problem.map_pool is None and "map" not in env.observation_spec.keys()


# ----------------------------------------------------------------------------- map-file pools
def test_file_pool_rows_are_validated_and_padded():
    big = GridMap.from_ascii("....\n....\n....", name="big")
    with pytest.raises(ValueError, match="pad=True"):
        MapFilePool.from_maps([TINY, big], [[((0, 0), (3, 0))], [((0, 0), (3, 2))]])
    with pytest.raises(EndpointError, match=r"rows of map 0 'tiny'\[0\]: start \(x, y\) = \(1, 1\) is on an obstacle"):
        MapFilePool.from_maps([TINY], [[((1, 1), (3, 0))]])
    with pytest.raises(EndpointError, match="off the 4x2 grid"):
        MapFilePool.from_maps([TINY], [[((0, 2), (3, 0))]])  # off the small map, though inside the padded one
    small = GridMap.from_ascii("..", name="small")
    pool = MapFilePool.from_maps([small, big], [[((0, 0), (1, 0))], [((0, 0), (3, 2))]], pad=True)
    assert pool.obstacles.shape == (2, 3, 4)
    assert pool.obstacles[0].tolist() == [[False, False, True, True], [True] * 4, [True] * 4]
    # env on the padded small map: its agent never leaves the two cells
    env = MapPoolEnv(MapFilePool.from_maps([small, big], [[((0, 0), (1, 0))], [((0, 0), (3, 2))]], pad=True,
                                           pick="seed"), batch_size=1, seed=0)
    td = env.reset()
    assert env.problem.obstacles[0].sum() == 10
    for a in range(8):
        td["action"] = torch.tensor([a])
        out = env.step(td)["next"]
        pos = out["position"][0].tolist()
        assert pos in ([0, 0], [1, 0])
        assert (pos == [1, 0]) == (a == 0)  # only east moves (onto the goal)
        td = env.reset()


def test_file_pool_draws_rows_uniformly_and_by_seed():
    rows = [((0, 0), (3, 0)), ((0, 1), (3, 1)), ((3, 0), (0, 0))]
    pool = MapFilePool.from_maps([TINY], [rows])
    d = pool.draw(torch.arange(3000), torch.zeros(3000, dtype=torch.int64))
    counts = torch.bincount(d.row, minlength=3).tolist()
    assert sum((c - 1000) ** 2 / 1000 for c in counts) < 13.8  # chi2(2) 99.9 %
    W = 4
    for r, (s, g) in enumerate(rows):
        sel = d.row == r
        assert (d.start[sel] == s[1] * W + s[0]).all() and (d.goal[sel] == g[1] * W + g[0]).all()
    seq = MapFilePool.from_maps([TINY], [rows], pick="seed").draw(torch.arange(5), torch.full((5,), 7))
    assert seq.row.tolist() == [0, 1, 2, 0, 1]


# ----------------------------------------------------------------------------- parse_pool
def test_parse_pool_specs_and_errors(tmp_path):
    p = parse_pool("random:16x12:0.2", n_actions=4)
    assert (p.height, p.width, p.density, p.n_actions) == (16, 12, 0.2, 4)
    for bad in ("random:16x16", "random:0x4:0.1", "random:4x4:1.0", "random:ax4:0.1", "random:4x4x4:0.1",
                "random:4x4:-0.1"):
        with pytest.raises(ValueError, match="expected random:HxW:DENSITY"):
            parse_pool(bad)
    with pytest.raises(ValueError, match="not a .map file"):
        parse_pool("maps.txt")
    with pytest.raises(FileNotFoundError, match="no map file"):
        parse_pool(str(tmp_path / "x.map"))
    with pytest.raises(ValueError, match="no .map files"):
        parse_pool(str(tmp_path))
    with pytest.raises(TypeError, match="pool spec"):
        parse_pool(3)
    for name in ("empty-8-8.map", "empty-8-8-even-1.scen"):
        shutil.copy(shipped_path(name), tmp_path / name)
    folder = parse_pool(str(tmp_path))
    assert folder.names == ("empty-8-8",) and folder.rows.shape[1] == 3
    listed = parse_pool(f"{tmp_path / 'empty-8-8.map'},{shipped_path('empty-16-16.map')}", pad=True)
    assert listed.names == ("empty-8-8", "empty-16-16") and listed.obstacles.shape == (2, 16, 16)
    with pytest.raises(ValueError, match="pad=True"):
        parse_pool(f"{tmp_path / 'empty-8-8.map'},{shipped_path('empty-16-16.map')}")
    (tmp_path / "lone.map").write_text((tmp_path / "empty-8-8.map").read_text())
    with pytest.raises(FileNotFoundError, match="no .scen file beside it"):
        parse_pool(str(tmp_path / "lone.map"))


def test_pool_env_pickles_and_rolls_out_with_auto_resets():
    import pickle

    def replay(actions):
        it = iter(actions)
        return lambda td: td.set("action", next(it))

    env = MapPoolEnv("random:6x6:0.2", batch_size=3, seed=4, max_steps=5)
    copy = pickle.loads(pickle.dumps(env))
    actions = [torch.tensor([k % 8, (3 * k) % 8, (5 * k + 1) % 8]) for k in range(12)]
    a = env.rollout(12, replay(actions), break_when_any_done=False)
    b = copy.rollout(12, replay(actions), break_when_any_done=False)
    assert torch.equal(a["next", "map"], b["next", "map"]) and torch.equal(a["next", "reward"], b["next", "reward"])
    assert int(a["next", "done"].sum()) >= 6  # truncated every 5 steps at the latest: reset, new maps drawn
    assert len({tuple(m.flatten().tolist()) for m in a["map"][0, :, 0]}) >= 2


def test_map_observation_transform_on_fixed_map_envs():
    from torchrl.envs import TransformedEnv

    from iql_torch.rl import MapObservation

    maps = torch.zeros(2, 3, 4, dtype=torch.bool)
    maps[0, 1, 1] = True
    maps[1, 0, 2] = True
    base = GridWorldEnv(maps, starts=[(0, 0), (0, 2)], goals=[(3, 2), (3, 0)])
    env = TransformedEnv(base, MapObservation.for_env(base))
    check_env_specs(env)
    td = env.rollout(10, break_when_any_done=False)
    for t in range(10):
        for key in ("map",):
            got = td["next", key][:, t]
            want = map_channels(maps, base.xy_to_cell(td["next", "goal"][:, t]), base.xy_to_cell(td["next", "position"][:, t]))
            assert torch.equal(got, want)
    assert torch.equal(td["map"][:, 0, 0], maps)
    pairs_env = GridWorldEnv(maps[0], pairs=[[(0, 0), (3, 2)], [(3, 0), (0, 2)]], batch_size=3)
    tr = MapObservation.for_env(pairs_env)
    assert torch.equal(tr.obstacles, maps[0].expand(3, 3, 4))
    with pytest.raises(ValueError, match="emits its map channels itself"):
        MapObservation.for_env(MapPoolEnv("random:3x3:0.1"))


def test_pool_env_runs_in_the_pipeline_with_a_map_network():
    from iql_torch.rl import VINQ, make_pipeline

    env = MapPoolEnv("random:6x6:0.2", batch_size=4, seed=0, max_steps=8)
    pipe = make_pipeline(env, "iql", q_module=VINQ(8, k=6))
    td = pipe.env.rollout(24, pipe.policy, break_when_any_done=False)
    chains = pipe.backtracking(td)
    assert chains.shape[0] > 0 and chains["map"].shape[1:] == (3, 6, 6)
    # every recorded transition carries the map it was taken on, with the agent where the chain says
    pos = chains["position"]
    n = torch.arange(chains.shape[0])
    assert chains["map"][n, 2, pos[:, 1], pos[:, 0]].all() and (chains["map"][:, 2].sum((1, 2)) == 1).all()
    assert not chains["map"][n, 0, pos[:, 1], pos[:, 0]].any()  # never on an obstacle

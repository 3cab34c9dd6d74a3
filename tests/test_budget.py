"""Training budgets other than episodes: ``max_env_steps`` (per env, exact) and ``time_limit`` (per batch)."""

import math
import re

import pytest
import torch

from iql_torch.learn import ALGOS
from iql_torch.rl import GridWorldEnv, train_torchrl
from iql_torch.train import Checkpoint, NativeLoop, TorchLoop, TrainSettings, native_available, train_tabular
from iql_torch.world import GridProblem

from helpers import MAZE, assert_same_result as assert_same

torch.set_num_threads(1)
native = pytest.mark.skipif(not native_available(), reason="the native trainer is not available")


def _drivers(env, algos, s, seed, torchrl=True):
    """The result of every driver: torch host, torch sync-free, native (if available), TorchRL (if asked)."""
    p = env.problem
    out = {"host": TorchLoop(p, algos, s, seed=seed, sync_every=0).run(),
           "sync-free": TorchLoop(p, algos, s, seed=seed, sync_every=3).run()}
    if torchrl:  # TorchRL steps in Python (~1 ms a step): small runs only
        out["torchrl"] = train_torchrl(env, algos, s, seed=seed)
    if native_available():
        out["native"] = train_tabular(p, algos, s, seed=seed, backend="native")
    return out


def test_a_step_budget_cuts_the_third_episode_of_a_capped_corridor_by_hand():
    # goal 19 cells away, step cap 3: every episode lasts exactly 3 steps (the goal is out of
    # reach), so a budget of 7 steps gives episodes of 3, 3 and 1 steps, the last truncated
    p = GridProblem.build(torch.zeros(1, 20, dtype=torch.bool), starts=(0, 0), goals=(19, 0), max_steps=3)
    s = TrainSettings(max_episodes=50, max_env_steps=7)
    for sync in (0, 2):
        t = TorchLoop(p, "cql", s, seed=4, sync_every=sync)
        r = t.run()
        m = r.metrics
        assert m["episodes"].tolist() == [3] and m["total_steps"].tolist() == [7]
        assert m["steps_history"].tolist() == [[3, 3, 1]] and m["success_history"].tolist() == [[False] * 3]
        assert m["successes"].tolist() == [0] and m["converged"].tolist() == [False] and t.done
    # Q-learning bootstraps a truncation like any step: the Q-table is that of 7 unbudgeted steps
    free = TorchLoop(p, "cql", TrainSettings(max_episodes=50), seed=4, sync_every=0)
    free.run(max_steps=7)
    assert torch.equal(r.q, free.q) and not torch.equal(r.q, torch.zeros_like(r.q))


@pytest.mark.parametrize("algos", [["cql", "cql"], ["iql", "iql"]])
def test_a_budget_that_cuts_mid_episode_gives_the_same_numbers_on_every_driver(algos):
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2])
    s = TrainSettings(max_episodes=40, repeat=2, stop_on_converge=False, max_env_steps=97)
    res = _drivers(env, algos, s, seed=[3, 8])
    ref = res.pop("host")
    for name, r in res.items():
        assert_same(r, ref), name
    m = ref.metrics
    assert m["total_steps"].tolist() == [97, 97]  # the budget, exactly
    assert (m["steps_history"].sum(1) == 97).all()
    last = m["episodes"] - 1
    assert not bool(m["success_history"][torch.arange(2), last].any())  # the last episode was cut
    free = TorchLoop(env.problem, algos, TrainSettings(max_episodes=40, repeat=2, stop_on_converge=False),
                        seed=[3, 8]).run()
    assert bool((free.metrics["total_steps"] > 97).all())  # the budget did bind


@pytest.mark.slow  # a second check of what the default tests cover (CI runs it)
def test_sarsa_and_a_converged_env_under_a_budget_on_every_driver():
    # SARSA bootstraps a truncation on the expected value: the cut step must be a truncation
    # everywhere; with repeat=1 an env converges at its first success (stop_on_converge off)
    # and keeps its flag when the budget ends it
    env = GridWorldEnv(torch.zeros(4, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 3), batch_size=[3])
    s = TrainSettings(max_episodes=300, repeat=1, stop_on_converge=False, max_env_steps=161)
    res = _drivers(env, ["sarsa", "iql", ALGOS["sarsa"].replace(update="expected_sarsa")], s, seed=5)
    ref = res.pop("host")
    for name, r in res.items():
        assert_same(r, ref), name
    m = ref.metrics
    assert m["total_steps"].tolist() == [161] * 3 and m["converged"].tolist() == [True] * 3
    assert bool(((0 < m["converged_episode"]) & (m["converged_episode"] < m["episodes"])).all())


@pytest.mark.parametrize("episodes, torchrl", [(12, False), (2, True)])
@pytest.mark.slow  # a second check of what the default tests cover (CI runs it)
def test_a_budget_larger_than_needed_gives_exactly_todays_results(episodes, torchrl):
    env = GridWorldEnv(torch.zeros(4, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 3), batch_size=[3])
    algos, base = ["cql", "iql", "sarsa"], dict(max_episodes=episodes, repeat=3)
    free = _drivers(env, algos, TrainSettings(**base), seed=2, torchrl=torchrl)
    need = int(free["host"].metrics["total_steps"].max())
    cap = _drivers(env, algos, TrainSettings(**base, max_env_steps=need), seed=2, torchrl=torchrl)  # exactly enough
    for name in free:
        assert_same(cap[name], free[name], settings=False), name
        assert cap[name].settings["max_env_steps"] == need


def _slow(b=2):
    return GridProblem.build(torch.zeros(12, 12, dtype=torch.bool), starts=(0, 0), goals=(11, 11), batch_size=b)


def test_a_tiny_time_limit_stops_the_torch_loop_and_reports_the_envs():
    s = TrainSettings(max_episodes=3000, stop_on_converge=False, time_limit=1e-3)
    for sync in (0, 4):
        r = TorchLoop(_slow(), ["cql", "iql"], s, seed=0, sync_every=sync).run()
        assert r.time_cut and r.metrics["time_limited"].tolist() == [True, True]
        assert bool((r.metrics["episodes"] < 3000).all())
        assert r.greedy.cells.shape[0] == 2  # the greedy rollouts are evaluated as usual


@native
def test_a_tiny_time_limit_stops_the_native_run_between_chunks():
    s = TrainSettings(max_episodes=200000, stop_on_converge=False, time_limit=1e-3)
    r = train_tabular(_slow(), ["cql", "iql"], s, seed=0, backend="native")
    assert r.time_cut and r.metrics["time_limited"].tolist() == [True, True]
    assert bool((r.metrics["episodes"] < 200000).all()) and r.metrics["episodes"].tolist()[0] >= 8
    # a batch in sub-batches shares one limit: the later ones get no time left
    b = train_tabular(_slow(3), ["cql", "iql", "sarsa"], s, seed=0, backend="native", groups=[[0], [1], [2]])
    assert b.time_cut and b.metrics["time_limited"].tolist() == [True] * 3


def test_a_tiny_time_limit_stops_the_torchrl_pipeline():
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2])
    r = train_torchrl(env, ["cql", "iql"], TrainSettings(max_episodes=3000, time_limit=1e-3), seed=0)
    assert r.time_cut and r.metrics["time_limited"].tolist() == [True, True]
    assert bool((r.metrics["episodes"] < 3000).all())


@pytest.mark.slow  # a second check of what the default tests cover (CI runs it)
def test_a_generous_time_limit_gives_todays_results_and_no_time_limited_env():
    env = GridWorldEnv(torch.zeros(4, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 3), batch_size=[2])
    base = dict(max_episodes=2, repeat=3)
    free = _drivers(env, ["cql", "iql"], TrainSettings(**base), seed=6)
    lim = _drivers(env, ["cql", "iql"], TrainSettings(**base, time_limit=1e6), seed=6)
    for name in free:
        r = lim[name]
        assert not r.time_cut and r.metrics.pop("time_limited").tolist() == [False, False], name
        assert_same(r, free[name], settings=False), name
        assert "time_limited" not in free[name].metrics


@pytest.mark.parametrize("kw, msg", [
    (dict(max_env_steps=0), "max_env_steps must be None or an integer in [1, 2**62], got"),
    (dict(max_env_steps=-3), "max_env_steps must be None or an integer in [1, 2**62], got"),
    (dict(max_env_steps=2.5), "max_env_steps must be None or an integer in [1, 2**62], got"),
    (dict(max_env_steps=True), "max_env_steps must be None or an integer in [1, 2**62], got"),
    (dict(max_env_steps="7"), "max_env_steps must be None or an integer in [1, 2**62], got"),
    (dict(time_limit=0), "time_limit must be None or a number > 0, got"),
    (dict(time_limit=-1.0), "time_limit must be None or a number > 0, got"),
    (dict(time_limit=math.inf), "time_limit must be None or a number > 0, got"),
    (dict(time_limit=math.nan), "time_limit must be None or a number > 0, got"),
    (dict(time_limit=True), "time_limit must be None or a number > 0, got"),
    (dict(time_limit="1"), "time_limit must be None or a number > 0, got"),
])
def test_bad_budgets_are_rejected_with_clear_messages(kw, msg):
    with pytest.raises(ValueError, match=re.escape(msg)):
        TrainSettings(**kw)


def test_good_budgets_are_normalised():
    s = TrainSettings(max_env_steps=torch.tensor(5).item(), time_limit=2)
    assert s.max_env_steps == 5 and isinstance(s.time_limit, float) and s.time_limit == 2.0


def test_resume_under_a_step_budget_is_exact():
    p = GridProblem.build(MAZE, starts=(0, 0), goals=(5, 4), batch_size=2)
    s = TrainSettings(max_episodes=40, repeat=2, stop_on_converge=False, max_env_steps=120)
    algos = ["sarsa", "iql"]
    whole = TorchLoop(p, algos, s, seed=1).run()
    for sync in (0, 5):
        a = TorchLoop(p, algos, s, seed=1, sync_every=sync)
        a.run(max_steps=57)
        b = TorchLoop(p, algos, s, seed=1, sync_every=sync)
        b.load_state_dict(a.state_dict())
        r = b.run()
        assert_same(r, whole)
    if native_available():
        a = NativeLoop(p, algos, s, seed=1)
        a.advance(3)
        b = NativeLoop(p, algos, s, seed=1)
        b.load_state_dict(a.state_dict())
        assert_same(b.run(), whole)


@pytest.mark.parametrize("backend, budget", [("torch", 150), ("native", 900)])  # native: past its first chunk
def test_checkpoint_files_resume_a_step_budget_exactly_and_honour_a_time_limit(tmp_path, backend, budget):
    if backend == "native" and not native_available():
        pytest.skip("the native trainer is not available")
    p = GridProblem.build(MAZE, starts=(0, 0), goals=(5, 4), batch_size=2)
    s = TrainSettings(max_episodes=40, repeat=2, stop_on_converge=False, max_env_steps=budget)
    ck, algos = tmp_path / "ck.pt", ["sarsa", "iql"]
    whole = train_tabular(p, algos, s, seed=1, backend=backend)  # the same numbers on both (tests above)
    assert whole.metrics["total_steps"].tolist() == [budget, budget]
    r0 = train_tabular(p, algos, s, seed=1, checkpoint=Checkpoint(ck, every=50, stop_after=60), backend=backend)
    r1 = train_tabular(p, algos, s, seed=1, checkpoint=Checkpoint(ck, every=50, resume=True), backend=backend)
    assert r0.stopped and not r1.stopped
    assert_same(r1, whole, settings=False)
    cut = TrainSettings(max_episodes=3000, stop_on_converge=False, time_limit=1e-3)
    r = train_tabular(_slow(), ["cql", "iql"], cut, seed=0, checkpoint=Checkpoint(tmp_path / "t.pt", every=10**6),
                      backend=backend)
    assert r.time_cut and r.metrics["time_limited"].tolist() == [True, True] and not r.stopped


def test_a_goal_reached_on_the_budgets_last_step_is_a_success_and_is_swept():
    env = GridWorldEnv(torch.zeros(4, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 3), batch_size=[1])
    one = TorchLoop(env.problem, "iql", TrainSettings(max_episodes=1), seed=3).run()
    n = int(one.metrics["total_steps"][0])
    assert one.metrics["successes"].tolist() == [1]  # episode 1 reaches the goal in n steps
    res = _drivers(env, "iql", TrainSettings(max_episodes=50, max_env_steps=n), seed=3)
    for name, r in res.items():  # the budget ends the run exactly where max_episodes=1 did: swept, a success
        assert_same(r, one, settings=False), name


def test_progress_counts_the_share_of_the_step_budget_where_it_is_more():
    p = GridProblem.build(torch.zeros(1, 20, dtype=torch.bool), starts=(0, 0), goals=(19, 0), max_steps=3)
    s = TrainSettings(max_episodes=1000, max_env_steps=30)  # 10 episodes of 3 steps
    if native_available():
        run = NativeLoop(p, "cql", s, seed=0)
        run.advance(4)  # 4 episodes: 4 / 1000 of the episodes, 12 / 30 of the steps
        assert run.progress()[0] == pytest.approx(0.4)
    seen = []
    env = GridWorldEnv(torch.zeros(1, 20, dtype=torch.bool), starts=(0, 0), goals=(19, 0), max_steps=3)
    train_torchrl(env, "cql", s, seed=0, progress=lambda f, text: seen.append(f), progress_every=3)
    # every 3 steps: 3 / 30 of the budget (not 1 / 1000 of the episodes), ..., 27 / 30, then done
    assert seen == pytest.approx([0.0] + [k / 10 for k in range(1, 10)] + [1.0])

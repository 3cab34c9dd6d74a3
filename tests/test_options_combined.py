"""The options of larger maps together: shaping, Watkins traces, planning, a heuristic Q0 and
an env-step budget in one batch give the same numbers on every driver (each option alone is
checked in its own test file; here their code paths meet: a trace and a planning update in one
step, the model learning shaped rewards, the budget cutting a traced episode)."""

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.learn import ALGOS  # noqa: E402
from iql_torch.train import TorchLoop, TrainSettings, native, train_tabular  # noqa: E402
from iql_torch.world import GridProblem  # noqa: E402

from helpers import MAZE, assert_same_result  # noqa: E402

IQL, CQL, SARSA = ALGOS["iql"], ALGOS["cql"], ALGOS["sarsa"]
CONFIGS = [
    IQL.replace(shaping="octile", trace_lambda=0.8, planning_steps=3),
    CQL.replace(shaping="exact", trace_lambda=0.5, planning_steps=2, planning="random"),
    IQL.replace(q_init="octile", planning_steps=4, gamma=1.0, alpha=1.0),
    SARSA.replace(shaping="octile", planning_steps=2),
    IQL.replace(trace_lambda=0.9, q_init="exact"),
    IQL,  # nothing new: untouched by its neighbours' options
]
GOALS = [(5, 4), (5, 0), (0, 4), (5, 4), (3, 0), (5, 4)]
SETTINGS = TrainSettings(max_episodes=12, repeat=3, max_env_steps=300)


def _env():
    from iql_torch.rl import GridWorldEnv

    return GridWorldEnv(MAZE, starts=(0, 0), goals=GOALS, batch_size=[len(GOALS)], max_steps=40)


def _host():
    return TorchLoop(_env().problem, CONFIGS, SETTINGS, seed=5).run()


def test_every_option_at_once_native_equals_torch():
    host = _host()
    if native.available():
        assert_same_result(train_tabular(_env().problem, CONFIGS, SETTINGS, seed=5, backend="native"), host)
    # the plain IQL env is today's IQL, whatever its batch holds
    one = GridProblem.build(MAZE, starts=(0, 0), goals=GOALS[5], max_steps=40)
    alone = TorchLoop(one, [IQL], SETTINGS, seed=10).run()  # env 5 of seed 5: seed 10
    assert torch.equal(alone.q[0], host.q[5])
    assert int(host.metrics["total_steps"].max()) == 300  # some env spent the budget


@pytest.mark.slow  # the TorchRL pipeline steps one collected batch at a time: seconds
def test_every_option_at_once_in_the_sync_free_mode_and_the_torchrl_pipeline():
    from iql_torch.rl import train_torchrl

    host = _host()
    env = _env()
    assert_same_result(TorchLoop(env.problem, CONFIGS, SETTINGS, seed=5, sync_every=3).run(), host)
    assert_same_result(train_torchrl(env, CONFIGS, SETTINGS, seed=5), host)


@pytest.mark.skipif(not native.available(), reason="native trainer unavailable")
def test_a_combined_run_resumes_exactly_in_native_chunks():
    env = _env()
    whole = native.NativeLoop(env.problem, CONFIGS, SETTINGS, 5)
    whole.advance(12)
    part = native.NativeLoop(env.problem, CONFIGS, SETTINGS, 5)
    part.advance(7)
    again = native.NativeLoop(env.problem, CONFIGS, SETTINGS, 5)
    again.load_state_dict(part.state_dict())
    again.advance(5)
    assert_same_result(again.result(), whole.result())


def test_the_memory_estimate_counts_the_planning_model_and_the_traces():
    from iql_torch.learn import MemoryLimitError
    from iql_torch.train import check_memory, estimate_memory

    p = GridProblem.build(MAZE, starts=(0, 0), goals=(5, 4), batch_size=2, max_steps=40)
    s, a = p.n_cells, p.n_actions
    plain = estimate_memory(p, SETTINGS, "torch", configs=[IQL, IQL])
    assert "model" not in plain and "traces" not in plain
    est = estimate_memory(p, SETTINGS, "torch", configs=[IQL.replace(planning_steps=2, trace_lambda=0.5), IQL])
    assert est["model"] == 2 * s * a * 25  # next, visited (int64), reward, priority (float32), terminal (bool)
    window = 10  # the smallest k with (0.99 * 0.5) ** k < 1e-3
    assert 0.495 ** window < 1e-3 <= 0.495 ** (window - 1)
    assert est["traces"] == 2 * (window * 24 + s * 8)
    assert est["total"] == plain["total"] + est["model"] + est["traces"]
    with pytest.raises(MemoryLimitError, match="lower --seeds, the map's size or --planning-steps 0"):
        check_memory(p, SETTINGS, "torch", limit=plain["total"] + 1, configs=[IQL.replace(planning_steps=2)] * 2)

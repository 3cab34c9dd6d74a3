"""train_neural on map pools: settings, a tiny run, exact resume, evaluate on its checkpoint."""

from __future__ import annotations

import json
import math

import pytest
import torch

from iql_torch.experiments import evaluate_policy, load_policy, save_policy
from iql_torch.rl import (EVAL_SEED_OFFSET, MapPoolEnv, NeuralSettings, VINQ, evaluate_pool_greedy, masked_q_actor,
                          path_gaps, pool_optimum, random_policy, train_neural)
from iql_torch.train import DQN, Collection, ConvNet, Evaluation, MLPNet, NeuralIQL, PoolTask, VINNet
from iql_torch.world import shortest_path_lengths

POOL = "random:8x8:0.2"
TINY = dict(pool=POOL, frames=256, envs=4, frames_per_batch=32, n_eval=16, eval_every=128, max_steps=16,
            conv_channels=(8,), vin_k=6, vin_hidden=4)


def _tiny(**kw) -> NeuralSettings:
    """Tiny pool settings from train-neural's options (their CLI names)."""
    kw = {**TINY, **kw}
    kw.setdefault("net", "vin")
    kw.setdefault("batch_size", 8 if kw.get("algo", "dqn") == "dqn" else 2)
    return NeuralSettings.from_options(kw)


def _ck(path):
    return torch.load(path / "checkpoint.pt", map_location="cpu", weights_only=True)


def _same_curve(a, b) -> bool:
    return len(a) == len(b) and all(
        fa == fb and sa == sb and (ga == gb or (math.isnan(ga) and math.isnan(gb))) for (fa, sa, ga), (fb, sb, gb) in
        zip(a, b))


# ---------------------------------------------------------------------- settings

@pytest.mark.parametrize("kw, words", [
    (dict(pool=POOL, net="mlp"), ["'mlp'", POOL, "conv", "vin"]),
    (dict(pool=POOL, net="onehot"), ["'onehot'", POOL]),
    (dict(net="conv"), ["'conv'", "pool"]),
    (dict(net="vin"), ["'vin'", "pool"]),
    (dict(pool="", net="vin"), ["PoolTask.spec", "''"]),
    (dict(pool=3, net="vin"), ["PoolTask.spec", "3"]),
    (dict(pool=POOL, net="conv", conv_channels=()), ["ConvNet.channels"]),
    (dict(pool=POOL, net="vin", vin_k=0), ["VINNet.k"]),
    (dict(pool=POOL, net="vin", vin_hidden=0), ["VINNet.hidden"]),
])
def test_settings_refuse_pool_and_net_mismatches_naming_both(kw, words):
    with pytest.raises(ValueError) as e:
        NeuralSettings.from_options(kw)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_a_bad_pool_spec_fails_at_the_start_naming_it():
    with pytest.raises(ValueError, match="random:8x8"):
        train_neural(_tiny(pool="random:8x8"))


# ---------------------------------------------------------------------- the one gap rule

def test_path_gaps_by_hand():
    length, gap = path_gaps([3, 0, 1], [0, 2, 1], [3.0, 2 * math.sqrt(2), 2.0])
    assert length.tolist() == [3.0, 2 * math.sqrt(2), 1 + math.sqrt(2)]
    assert gap.tolist()[:2] == [0.0, 0.0] and gap[2].item() == pytest.approx((1 + math.sqrt(2)) / 2 - 1)


def test_held_out_draws_the_planner_solves_and_evaluate_policy_agrees():
    # the exact planner (VIN with hand-set weights) on the held-out draws: success 1, gap 0, by both evaluators
    seed = 3 + EVAL_SEED_OFFSET
    planner = VINQ.planner(8, k=40)
    ev = evaluate_pool_greedy(POOL, masked_q_actor(planner), episodes=12, seed=seed, max_steps=40)
    res = evaluate_policy(planner, POOL, episodes=12, seed=seed, max_steps=40)
    assert (ev.success, ev.gap) == (1.0, 0.0) == (res["overall"]["success_rate"], res["overall"]["mean_gap"])
    assert ev.length.tolist() == [r["octile"] for r in res["rows"]]  # the same rule: the same float64 lengths
    assert ev.length.tolist() == pytest.approx(ev.optimum.tolist(), rel=1e-12)
    # optimum: the planner's shortest paths on each env's own map, start and goal
    env = MapPoolEnv(POOL, 12, seed=seed)
    obs, cell, goal = env.problem.obstacles, env.state.cell, env.state.goal
    want = [float(shortest_path_lengths(obs[i], [(int(cell[i]) % 8, int(cell[i]) // 8)],
                                        [(int(goal[i]) % 8, int(goal[i]) // 8)])[0]) for i in range(12)]
    assert pool_optimum(POOL, episodes=12, seed=seed).tolist() == want
    # a random policy does worse on the same draws
    rnd = evaluate_pool_greedy(POOL, random_policy(0), episodes=12, seed=seed, max_steps=40)
    assert rnd.success < 1.0 or rnd.gap > 0.0


def test_held_out_seeds_are_no_training_stream():
    # training env b: seed + b; held-out env i: seed + 2**40 + i (map counter 0): no (seed, counter) in common
    s = _tiny(envs=4)
    train_seeds = set(range(s.seed, s.seed + s.collection.num_envs))
    eval_seeds = set(range(s.seed + EVAL_SEED_OFFSET, s.seed + EVAL_SEED_OFFSET + s.evaluation.n_eval))
    assert not train_seeds & eval_seeds
    a = MapPoolEnv(POOL, 4, seed=s.seed).reset()["map"]
    b = MapPoolEnv(POOL, 4, seed=s.seed + EVAL_SEED_OFFSET).reset()["map"]
    assert not any(torch.equal(a[i], b[j]) for i in range(4) for j in range(4))


# ---------------------------------------------------------------------- a tiny run

@pytest.mark.parametrize("net, algo", [("vin", "iql"), ("conv", "dqn")])
def test_tiny_pool_run_writes_held_out_results(tmp_path, net, algo):
    r = train_neural(_tiny(net=net, algo=algo), tmp_path)
    data = json.loads((tmp_path / "results.json").read_text())
    assert [f for f, _, _ in data["curve"]] == [0, 128, 256] and data["frames"] == 256
    assert data["settings"]["task"] == {"kind": "pool", "spec": POOL} and data["settings"]["net"]["kind"] == net
    assert 0.0 <= data["final_success"] <= 1.0 and data["final_success"] == r.final_success
    assert 0.0 < r.random_success < 1.0 and r.updates > 0
    ck = _ck(tmp_path)
    assert ck["map_counter"].shape == (4,) and int(ck["map_counter"].max()) >= 1  # maps were redrawn
    assert set(ck["net"]) == set(load_policy(tmp_path / "checkpoint.pt").state_dict())


@pytest.mark.parametrize("algo", ["dqn", "ebu"])
def test_exact_resume_on_a_pool(tmp_path, algo):
    s = _tiny(algo=algo, net="conv")
    a = train_neural(s, tmp_path / "a")
    part = train_neural(s, tmp_path / "b", stop_after=100)  # the first batch boundary past it: 128
    assert part.frames == 128
    b = train_neural(s, tmp_path / "b", resume=True)
    assert b.frames == a.frames == 256 and b.updates == a.updates and _same_curve(a.curve, b.curve)
    ca, cb = _ck(tmp_path / "a"), _ck(tmp_path / "b")
    for k, v in ca["learner"]["loss"].items():
        assert torch.equal(v, cb["learner"]["loss"][k]), k
    for k, v in ca["env_state"].items():
        assert torch.equal(v, cb["env_state"][k]), k
    assert torch.equal(ca["map_counter"], cb["map_counter"])


def test_restore_redraws_each_envs_map():
    env = MapPoolEnv(POOL, 3, seed=7, max_steps=5)
    td = env.reset()
    for _ in range(23):  # several episodes: new maps at counters > 0
        td = env.step_and_maybe_reset(td.set("action", td["action_mask"].float().argmax(-1)))[1]
    assert int(env.map_counter.min()) >= 1
    fresh = MapPoolEnv(POOL, 3, seed=7, max_steps=5)
    fresh.restore(env.state, map_counter=env.map_counter)
    back = fresh.reset()
    assert torch.equal(back["map"], td["map"]) and torch.equal(fresh.problem.tables.next_cell,
                                                               env.problem.tables.next_cell)
    with pytest.raises(ValueError, match="map_counter"):
        fresh.restore(env.state, map_counter=[0, 0])


# ---------------------------------------------------------------------- evaluate on a train-neural checkpoint

def test_evaluate_on_a_checkpoint_equals_the_runs_own_evaluation(tmp_path, capsys):
    from iql_torch.cli import main

    s = _tiny(net="vin", algo="iql", seed=1)
    r = train_neural(s, tmp_path / "run")
    net = load_policy(tmp_path / "run" / "checkpoint.pt")
    assert type(net) is VINQ and net.config["k"] == s.net.k == 6
    seed, steps, n_eval = s.seed + EVAL_SEED_OFFSET, s.collection.max_steps, s.evaluation.n_eval
    ev = evaluate_pool_greedy(POOL, masked_q_actor(net), episodes=n_eval, seed=seed, max_steps=steps)
    assert ev.reached.any() and not ev.reached.all()  # a comparison with both outcomes in it
    assert (ev.success, ev.gap) == (r.final_success, r.final_gap) or (math.isnan(ev.gap) and math.isnan(r.final_gap))
    # evaluate (the command's function) on the checkpoint and on the same net as a save_policy file
    for ck in (tmp_path / "run" / "checkpoint.pt", save_policy(net, tmp_path / "net.pt")):
        res = evaluate_policy(load_policy(ck), POOL, episodes=n_eval, seed=seed, max_steps=steps)
        assert [row["reached"] for row in res["rows"]] == ev.reached.tolist()
        assert res["overall"]["success_rate"] == r.final_success
        if ev.reached.any():
            assert res["overall"]["mean_gap"] == pytest.approx(r.final_gap, rel=1e-12, abs=1e-15)
        out = tmp_path / f"{ck.stem}.json"
        assert main(["evaluate", "--checkpoint", str(ck), "--pool", POOL, "--episodes", str(n_eval), "--seed",
                     str(seed), "--max-steps", str(steps), "--vin-k", str(s.net.k), "--json", str(out)]) == 0
        assert json.loads(out.read_text())["overall"]["success_rate"] == r.final_success
    capsys.readouterr()


def test_a_fixed_map_checkpoint_loads_for_its_map_and_needs_that_map(tmp_path):
    from iql_torch.experiments import policy_map_size
    from iql_torch.rl import GoalMLP

    s = NeuralSettings(net=MLPNet(hidden=(8,)), algo=DQN(batch_size=8), evaluation=Evaluation(n_eval=4),
                       collection=Collection(frames=64, num_envs=4, frames_per_batch=32, max_steps=8))
    train_neural(s, tmp_path)
    net = load_policy(tmp_path / "checkpoint.pt")
    assert isinstance(net, GoalMLP) and policy_map_size(net) == (8, 8) and s.task.map == "empty-8-8"
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    ck["settings"]["task"]["map"] = str(tmp_path / "gone.map")
    torch.save(ck, tmp_path / "moved.pt")
    with pytest.raises(ValueError, match="trained on the map .*gone.map.*cannot be read here"):
        load_policy(tmp_path / "moved.pt")


def test_cli_train_neural_on_a_pool(tmp_path, capsys):
    from iql_torch.cli import main

    out = tmp_path / "o"
    argv = ["train-neural", "--pool", POOL, "--net", "conv", "--conv-channels", "8", "--algo", "dqn", "--frames", "64",
            "--envs", "4", "--frames-per-batch", "32", "--n-eval", "4", "--batch-size", "8", "--max-steps", "8",
            "--out", str(out), "--quiet"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert f"pool {POOL}: dqn" in text and "4 held-out maps" in text
    data = json.loads((out / "results.json").read_text())
    assert data["settings"]["task"]["spec"] == POOL and data["settings"]["net"] == {"kind": "conv", "channels": [8]}
    assert main(["train-neural", "--pool", POOL, "--net", "mlp", "--out", str(tmp_path / "x")]) == 2
    assert "'mlp'" in capsys.readouterr().err


# ---------------------------------------------------------------------- learning (slow)

@pytest.mark.slow
def test_a_short_conv_run_beats_a_random_policy_on_held_out_maps():
    """DQN with the conv net on random 8x8 pools (20 000 frames, about 50 s on the 2-core shared VM):
    greedy success on 64 held-out maps beats a random policy's (4 episodes per map) by 3 binomial SE.

    Measured: 0.625 against 0.402 (the margin asks for > 0.494).
    """
    r = train_neural(NeuralSettings(task=PoolTask(POOL), net=ConvNet(), collection=Collection(frames=20_000), seed=0,
                                    evaluation=Evaluation(every=5_000)))
    rand, n = r.random_success, 64 * 4
    assert r.final_success > rand + 3 * math.sqrt(rand * (1 - rand) / n), (r.final_success, rand)


def test_a_replay_that_cannot_fit_is_refused_before_training(monkeypatch, tmp_path):
    """20 000 episodes of 256 steps of 32x32 maps (~33 GB) under a 1 GB limit: a clear error naming capacity."""
    from iql_torch.learn import MemoryLimitError
    from iql_torch.rl import NeuralSettings, train_neural
    from iql_torch.rl.driver import check_replay_memory, replay_bytes

    monkeypatch.setenv("IQL_TORCH_MAX_MEMORY", "1G")
    s = NeuralSettings(task=PoolTask("random:32x32:0.2"), net=VINNet(k=2), algo=NeuralIQL(capacity=20_000),
                       collection=Collection(max_steps=256, frames=64))
    with pytest.raises(MemoryLimitError, match=r"capacity 20000 episodes of up to 256 steps.*--capacity"):
        train_neural(s, tmp_path / "o")
    assert not (tmp_path / "o" / "checkpoint.pt").exists()
    # the estimate by hand: 20000 * 256 * (6 * 32 * 32 + 256) bytes; DQN counts transitions
    assert replay_bytes(s, 32, 32, 256) == 20_000 * 256 * 6400
    dqn = NeuralSettings(task=PoolTask("random:32x32:0.2"), net=VINNet(), algo=DQN(capacity=1000))
    assert replay_bytes(dqn, 32, 32, 256) == 1000 * 6400
    assert check_replay_memory(dqn, 32, 32, 256) == 6_400_000  # 19 MB (three times with checkpoints) fits 1 GB

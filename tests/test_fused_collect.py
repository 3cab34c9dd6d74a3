"""FusedCollector against TorchRL's Collector: the same blocks key by key, and train_neural's same runs."""

import dataclasses

import pytest
import torch
from torchrl.collectors import Collector

from iql_torch.rl import GridWorldEnv, MapPoolEnv, make_pipeline, train_neural
from iql_torch.rl.exploration import FrameEpsilon
from iql_torch.rl.fused_collect import FusedCollector, fused_unsupported
from iql_torch.train import (DQN, EBU, Collection, ConvNet, Evaluation, MapTask, MLPNet, NeuralSettings, PoolTask,
                             TrainSettings)

torch.set_num_threads(1)


def _blocks(collector, n):
    it = iter(collector)
    out = [next(it) for _ in range(n)]
    collector.shutdown()
    return out


def _assert_same(fused, stock):
    assert fused.shape == stock.shape
    assert sorted(map(str, fused.keys(True, True))) == sorted(map(str, stock.keys(True, True)))
    for k in stock.keys(True, True):
        assert fused[k].dtype == stock[k].dtype, k
        assert torch.equal(fused[k], stock[k]), k


def _pair(make, fpb, n):
    a, b = make(), make()
    col = Collector(b.env, b.policy, frames_per_batch=fpb, total_frames=-1, auto_register_policy_transforms=False,
                    track_traj_ids=False)
    if isinstance(b.exploration, FrameEpsilon):
        b.exploration.frames = 0  # the Collector's set-up called the policy once (train_neural resets it too)
    stock = _blocks(col, n)
    fused = _blocks(FusedCollector(a, fpb), n)
    return a, b, fused, stock


def test_blocks_equal_on_a_map_with_slip_pairs_and_staged_exploration():
    # 5x5 map with a wall, random pairs, slip: episodes end (goal and step cap) inside and across blocks
    grid = torch.zeros(5, 5, dtype=torch.bool)
    grid[2, 1:4] = True

    def make():
        env = GridWorldEnv(grid, batch_size=3, max_steps=7, slip_prob=0.2, seed=11)
        net = torch.nn.Embedding(25, 8)
        torch.nn.init.normal_(net.weight, generator=torch.Generator().manual_seed(0))
        from tensordict.nn import TensorDictModule
        q = TensorDictModule(net, in_keys=["observation"], out_keys=["action_value"])
        ex = FrameEpsilon(1.0, 0.1, decay_steps=40, staged=True, heuristic_episodes=2, batch=3, width=5)
        return make_pipeline(env, "iql", TrainSettings(max_episodes=2**40), q_module=q, exploration=ex,
                             backtracking=True)

    a, b, fused, stock = _pair(make, 12, 6)
    for f, s in zip(fused, stock):
        _assert_same(f, s)
    done = torch.stack([s["next", "done"] for s in stock])
    assert bool(done.any()) and not bool(done.all())  # the test covers resets
    assert a.exploration.frames == b.exploration.frames == 24
    assert torch.equal(a.env.base_env.state.rng_counter, b.env.base_env.state.rng_counter)
    assert torch.equal(a.tracking.tracker.episode, b.tracking.tracker.episode)


def test_blocks_equal_with_a_step_budget_cut_and_finished_envs():
    # max_env_steps: EpisodeTracking truncates the step that spends an env's budget; finished envs keep stepping
    def make():
        env = GridWorldEnv(torch.zeros(4, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 3), batch_size=2, seed=3)
        return make_pipeline(env, ["cql", "iql"], TrainSettings(max_episodes=3, max_env_steps=9))

    _, _, fused, stock = _pair(make, 8, 5)
    for f, s in zip(fused, stock):
        _assert_same(f, s)
    assert not bool(stock[-1]["next", "learning"][:, -1].any())  # both envs finished inside the test


def test_blocks_equal_on_a_map_pool_with_a_conv_net():
    from iql_torch.rl import ConvQ

    def make():
        env = MapPoolEnv("random:6x6:0.25", batch_size=2, max_steps=10, seed=5)
        torch.manual_seed(0)
        q = ConvQ(8, channels=(4,))
        ex = FrameEpsilon(0.9, 0.2, decay_steps=30, batch=2, width=6)
        return make_pipeline(env, "cql", TrainSettings(max_episodes=2**40), q_module=q, exploration=ex,
                             backtracking=True)

    _, _, fused, stock = _pair(make, 8, 4)
    for f, s in zip(fused, stock):
        _assert_same(f, s)
    assert bool(torch.stack([s["next", "done"] for s in stock]).any())


@pytest.mark.parametrize("batch,fpb", [(1, 1), (3, 3)], ids=["one-env", "one-step-blocks"])
def test_blocks_equal_on_a_map_pool_with_staged_exploration_one_step_a_block(batch, fpb):
    # T = 1: every episode ends at a block's end and the next starts in the next block; B = 1: every reset is whole
    from iql_torch.rl import ConvQ

    def make():
        env = MapPoolEnv("random:5x5:0.2", batch_size=batch, max_steps=4, seed=7)
        torch.manual_seed(1)
        ex = FrameEpsilon(1.0, 0.1, decay_steps=20, staged=True, heuristic_episodes=1, batch=batch, width=5)
        return make_pipeline(env, "iql", TrainSettings(max_episodes=2**40), q_module=ConvQ(8, channels=(4,)),
                             exploration=ex, backtracking=True)

    a, b, fused, stock = _pair(make, fpb, 14)
    for f, s in zip(fused, stock):
        _assert_same(f, s)
    assert sum(int(s["next", "done"].sum()) for s in stock) >= 3  # several episodes, each ended inside the test
    assert torch.equal(a.tracking.tracker.episode, b.tracking.tracker.episode)
    assert a.exploration.frames == b.exploration.frames == 14  # one lockstep step a block


def test_other_pipelines_fall_back_to_the_collector():
    from torchrl.modules import EGreedyModule

    env = GridWorldEnv(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1), batch_size=2)
    pipe = make_pipeline(env, "cql", exploration=EGreedyModule(env.full_action_spec))
    assert "EGreedyModule" in fused_unsupported(pipe)
    assert type(pipe.collector(4)).__name__ == "Collector"
    with pytest.raises(ValueError, match="FusedCollector: the exploration module is a EGreedyModule"):
        FusedCollector(pipe, 4)
    plain = make_pipeline(env, "cql")
    assert type(plain.collector(4)).__name__ == "FusedCollector"
    assert type(plain.collector(4, "torchrl")).__name__ == "Collector"
    with pytest.raises(ValueError, match="must be a multiple of the 2 envs"):
        FusedCollector(plain, 5)
    with pytest.raises(ValueError, match="kind must be 'fused' or 'torchrl'"):
        plain.collector(4, "fast")
    for bad in (8.0, "8", True, 0):
        with pytest.raises(ValueError, match="frames_per_batch must be a positive int"):
            FusedCollector(plain, bad)
        with pytest.raises(ValueError, match="Pipeline.collector: frames_per_batch must be a positive int"):
            plain.collector(bad, "torchrl")


def _curve(result):
    return [(f, s, None if g != g else g) for f, s, g in result.curve]  # nan as None: equal to itself


def _runs(s, monkeypatch):
    """train_neural with the fused path and with TorchRL's Collector: (fused, stock, [fused net, stock net])."""
    from iql_torch.rl import driver

    nets, real = [], driver._Run.result

    def keep(run):
        nets.append({k: v.clone() for k, v in run.net.state_dict().items()})
        return real(run)

    monkeypatch.setattr(driver._Run, "result", keep)
    blocks, collect = [], FusedCollector.collect
    monkeypatch.setattr(FusedCollector, "collect", lambda self: blocks.append(1) or collect(self))
    out = []
    for kind in ("fused", "torchrl"):
        out.append(train_neural(dataclasses.replace(s, collection=dataclasses.replace(s.collection, collector=kind))))
        assert len(blocks) == out[0].frames // s.collection.frames_per_batch  # the fused run's blocks only
    assert nets[0].keys() == nets[1].keys()
    assert all(torch.equal(nets[0][k], nets[1][k]) for k in nets[0])
    return out


@pytest.mark.parametrize("algo", [DQN(batch_size=8, target_update=3), EBU(batch_size=2)], ids=["dqn", "ebu"])
def test_train_neural_same_curve_and_weights_fused_or_torchrl(algo, monkeypatch):
    s = NeuralSettings(task=MapTask("random-32-32-10"), net=MLPNet(hidden=(16,)), algo=algo,
                       collection=Collection(frames=384, num_envs=4, frames_per_batch=32, max_steps=24),
                       evaluation=Evaluation(n_eval=4, every=128), seed=2)
    fused, stock = _runs(s, monkeypatch)
    assert _curve(fused) == _curve(stock) and fused.updates == stock.updates > 0
    assert (fused.settings["collection"]["collector"], stock.settings["collection"]["collector"]) == ("fused", "torchrl")


def test_train_neural_same_run_on_a_pool(monkeypatch):
    s = NeuralSettings(task=PoolTask("random:6x6:0.2"), net=ConvNet(channels=(4,)), algo=DQN(batch_size=8),
                       collection=Collection(frames=192, num_envs=2, frames_per_batch=16, max_steps=12),
                       evaluation=Evaluation(n_eval=4, every=96), seed=1)
    fused, stock = _runs(s, monkeypatch)
    assert _curve(fused) == _curve(stock) and fused.updates == stock.updates > 0

"""VINQNet's structural prior (init="shifts") and its read-out cell, against plain sequential references."""

import pytest
import torch

torch.set_num_threads(1)

from tensordict import TensorDict  # noqa: E402

from iql_torch.core.grid import action_deltas  # noqa: E402
from iql_torch.rl import NeuralSettings, VINQ, VINQNet  # noqa: E402
from iql_torch.rl.driver import make_net  # noqa: E402


def _reference_plan(reward: torch.Tensor, k: int, pad: float, n_actions: int):
    """Value iteration with the shift kernel, cell by cell: Q_a(s) = R0(s) + V(s + d_a), Q_stay(s) = R1(s)."""
    H, W = reward.shape[-2:]
    dr, dc = action_deltas(n_actions)
    v = [[pad] * W for _ in range(H)]
    for _ in range(k + 1):
        q = [[[0.0] * W for _ in range(H)] for _ in range(n_actions + 1)]
        for y in range(H):
            for x in range(W):
                for a in range(n_actions):
                    ty, tx = y + int(dr[a]), x + int(dc[a])
                    nv = v[ty][tx] if 0 <= ty < H and 0 <= tx < W else pad
                    q[a][y][x] = float(reward[0, y, x]) + nv
                q[n_actions][y][x] = float(reward[1, y, x])
        v = [[max(q[c][y][x] for c in range(n_actions + 1)) for x in range(W)] for y in range(H)]
    return torch.tensor(q), torch.tensor(v)


@pytest.mark.parametrize("n_actions", [4, 8])
def test_shifts_init_is_value_iteration_over_the_learned_reward(n_actions):
    torch.manual_seed(3)
    net = VINQNet(n_actions, k=4, hidden=5, init="shifts")
    grid = (torch.rand(1, 3, 5, 7) < 0.3).float()
    with torch.no_grad():
        q, v = net.plan(grid)
        reward = net.reward(grid)[0]
    q_ref, v_ref = _reference_plan(reward, 4, -10.0, n_actions)
    torch.testing.assert_close(q[0], q_ref, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(v[0], v_ref, rtol=1e-5, atol=1e-4)
    # the head starts as the identity: action_value[a] = Q_a at the agent's cell (x=6, y=1)
    with torch.no_grad():
        out = net(grid, torch.tensor([[6, 1]]))
    torch.testing.assert_close(out[0], q_ref[:n_actions, 1, 6], rtol=1e-5, atol=1e-4)


def test_shifts_init_leaves_the_reward_net_as_the_default_draws_it():
    torch.manual_seed(0)
    a = VINQNet(8, k=2, hidden=4)
    torch.manual_seed(0)
    b = VINQNet(8, k=2, hidden=4, init="shifts")
    for pa, pb in zip(a.reward.parameters(), b.reward.parameters()):
        assert torch.equal(pa, pb)
    assert not torch.equal(a.q.weight, b.q.weight)
    assert all(p.requires_grad for p in b.parameters())
    assert b.config["init"] == "shifts" and "init" not in a.config  # the default's config is as before


def test_bad_init_and_too_few_q_channels_are_refused():
    with pytest.raises(ValueError, match="init must be one of"):
        VINQNet(8, init="planner")
    with pytest.raises(ValueError, match="q_channels >= n_actions"):
        VINQNet(8, q_channels=4, init="shifts")
    with pytest.raises(ValueError, match="vin_init"):
        NeuralSettings(pool="random:8x8:0.2", net="vin", vin_init="zeros")


def test_settings_vin_init_reaches_the_net():
    s = NeuralSettings(pool="random:8x8:0.2", net="vin", vin_k=3, vin_hidden=4, vin_init="shifts", frames=64)
    net = make_net(s, 8, 8)
    assert isinstance(net, VINQ) and net.config["init"] == "shifts"
    assert torch.equal(net.module.head.weight[:, :8], torch.eye(8))


def test_read_out_cell_is_the_agents_x_y_on_a_non_square_map():
    """action_value is the head of Q at row y, column x (position is (x, y)), for every cell of a 3x5 map."""
    torch.manual_seed(1)
    vin = VINQ(4, k=2, hidden=4)
    grid = torch.rand(15, 3, 3, 5)
    pos = torch.tensor([[x, y] for y in range(3) for x in range(5)])
    out = vin(TensorDict({"map": grid, "position": pos}, [15]))["action_value"]
    with torch.no_grad():
        q, _ = vin.module.plan(grid)
        for i, (x, y) in enumerate(pos.tolist()):
            torch.testing.assert_close(out[i], vin.module.head(q[i, :, y, x]))


def test_the_envs_position_is_the_agents_channel_cell():
    """MapPoolEnv's (x, y) position marks map[:, 2, y, x] (the cell the VIN reads out); goal (x, y) map[:, 1, y, x]."""
    from iql_torch.rl import MapPoolEnv

    env = MapPoolEnv("random:6x9:0.2", batch_size=4, seed=0)
    td = env.reset()
    moved = 0
    for _ in range(4):
        for b in range(4):
            (x, y), (gx, gy) = td["position"][b].tolist(), td["goal"][b].tolist()
            assert int(td["map"][b, 2].sum()) == 1 and bool(td["map"][b, 2, y, x])
            assert int(td["map"][b, 1].sum()) == 1 and bool(td["map"][b, 1, gy, gx])
        before = td["position"].clone()
        td = env.step(td.set("action", env.action_spec.rand()))["next"]
        moved += int((td["position"] != before).any(-1).sum())
    assert moved > 0  # the agent channel followed real moves


@pytest.mark.slow
def test_a_short_vin_run_with_the_prior_beats_a_random_policy_on_held_out_maps():
    """4096 frames of VIN + DQN with init="shifts" on random 8x8 pools: well above the random policy (0.58 vs 0.40
    when measured; the default init was at 0.06-0.28 in the same budget)."""
    from iql_torch.rl import train_neural

    r = train_neural(NeuralSettings(pool="random:8x8:0.2", net="vin", algo="dqn", vin_k=16, vin_init="shifts",
                                    frames=4096, updates_per_batch=16, eval_every=2048, n_eval=64))
    assert r.final_success > r.random_success + 0.1


def test_the_command_line_takes_the_vin_prior(tmp_path, capsys):
    import json

    from iql_torch.cli import main

    out = tmp_path / "o"
    argv = ["train-neural", "--pool", "random:6x6:0.2", "--net", "vin", "--vin-k", "6", "--vin-init", "shifts",
            "--algo", "dqn", "--frames", "64", "--envs", "4", "--frames-per-batch", "32", "--n-eval", "4",
            "--batch-size", "8", "--max-steps", "8", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    assert json.loads((out / "results.json").read_text())["settings"]["vin_init"] == "shifts"
    capsys.readouterr()
    assert main([*argv[:-3], "--vin-init", "zeros", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "--vin-init" in capsys.readouterr().err

"""VINQNet's structural prior (init="shifts") and its read-out cell, against plain sequential references."""

import pytest
import torch

torch.set_num_threads(1)

from tensordict import TensorDict  # noqa: E402

from iql_torch.core.grid import action_deltas  # noqa: E402
from iql_torch.rl import NeuralSettings, VINQ, VINQNet, make_net  # noqa: E402
from iql_torch.train import DQN, Collection, Evaluation, PoolTask, VINNet  # noqa: E402


def _reference_plan(reward: torch.Tensor, k: int, pad: float, n_actions: int, replicate: bool = False,
                    goal=None, discount: float = 1.0):
    """Value iteration with the shift kernel, cell by cell: Q_a(s) = R0(s) + V(s + d_a), Q_stay(s) = R1(s).

    Off the grid V is ``pad`` or, with ``replicate``, V of the nearest cell; with ``goal`` ([H, W]
    bool) the stay channel enters V at the goal only; ``discount`` multiplies V.
    """
    H, W = reward.shape[-2:]
    dr, dc = action_deltas(n_actions)
    v = [[pad] * W for _ in range(H)]
    for _ in range(k + 1):
        q = [[[0.0] * W for _ in range(H)] for _ in range(n_actions + 1)]
        for y in range(H):
            for x in range(W):
                for a in range(n_actions):
                    ty, tx = y + int(dr[a]), x + int(dc[a])
                    if 0 <= ty < H and 0 <= tx < W:
                        nv = v[ty][tx]
                    else:
                        nv = v[min(max(ty, 0), H - 1)][min(max(tx, 0), W - 1)] if replicate else pad
                    q[a][y][x] = float(reward[0, y, x]) + discount * nv
                q[n_actions][y][x] = float(reward[1, y, x])
        n_in = lambda y, x: n_actions + 1 if goal is None or bool(goal[y, x]) else n_actions  # noqa: E731
        v = [[max(q[c][y][x] for c in range(n_in(y, x))) for x in range(W)] for y in range(H)]
    return torch.tensor(q), torch.tensor(v)


def _frame(grid: torch.Tensor) -> torch.Tensor:
    """[1, 3, H, W] -> [1, 3, H + 2, W + 2] with a ring of blocked cells (written out by hand)."""
    H, W = grid.shape[-2:]
    out = torch.zeros(1, 3, H + 2, W + 2)
    out[:, :, 1:-1, 1:-1] = grid
    for y in range(H + 2):
        for x in range(W + 2):
            if y in (0, H + 1) or x in (0, W + 1):
                out[0, 0, y, x] = 1.0
    return out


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


@pytest.mark.parametrize("boundary,terminal", [("frame", "learned"), ("pad", "goal"), ("frame", "goal")])
def test_frame_and_goal_terminal_against_the_reference(boundary, terminal):
    torch.manual_seed(4)
    net = VINQNet(8, k=5, hidden=5, init="shifts", boundary=boundary, terminal=terminal)
    grid = (torch.rand(1, 3, 5, 7) < 0.3).float()
    grid[0, 1] = 0.0
    grid[0, 1, 3, 2] = 1.0  # the goal at (x, y) = (2, 3)
    framed = _frame(grid) if boundary == "frame" else grid
    with torch.no_grad():
        q, v = net.plan(grid)
        reward = net.reward(framed)[0]
    goal = framed[0, 1] > 0.5 if terminal == "goal" else None
    q_ref, v_ref = _reference_plan(reward, 5, -10.0, 8, replicate=boundary == "frame", goal=goal)
    if boundary == "frame":  # plan() returns the map's cells
        q_ref, v_ref = q_ref[:, 1:-1, 1:-1], v_ref[1:-1, 1:-1]
    assert q.shape == (1, 9, 5, 7) and v.shape == (1, 5, 7)
    torch.testing.assert_close(q[0], q_ref, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(v[0], v_ref, rtol=1e-5, atol=1e-4)
    with torch.no_grad():
        out = net(grid, torch.tensor([[6, 1]]))
    torch.testing.assert_close(out[0], q_ref[:8, 1, 6], rtol=1e-5, atol=1e-4)
    assert net.config["boundary"] == boundary if boundary != "pad" else "boundary" not in net.config
    assert net.config["terminal"] == terminal if terminal != "learned" else "terminal" not in net.config


@pytest.mark.parametrize("kernel", ["learned", "fixed"])
def test_discounted_passes_against_the_reference(kernel):
    torch.manual_seed(5)
    net = VINQNet(8, k=6, hidden=5, init="shifts", boundary="frame", terminal="goal", kernel=kernel, discount=0.9)
    grid = (torch.rand(1, 3, 6, 5) < 0.25).float()
    grid[0, 1] = 0.0
    grid[0, 1, 4, 1] = 1.0
    with torch.no_grad():
        q, v = net.plan(grid)
        framed = _frame(grid)
        reward = net.reward(framed)[0]
    q_ref, v_ref = _reference_plan(reward, 6, -10.0, 8, replicate=True, goal=framed[0, 1] > 0.5, discount=0.9)
    torch.testing.assert_close(v[0], v_ref[1:-1, 1:-1], rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(q[0], q_ref[:, 1:-1, 1:-1], rtol=1e-5, atol=1e-4)
    assert net.config["discount"] == 0.9 and (net.config.get("kernel", "learned") == kernel)


def test_a_fixed_kernel_stays_fixed_under_training():
    torch.manual_seed(6)
    net = VINQNet(8, k=4, hidden=4, init="shifts", boundary="frame", terminal="goal", kernel="fixed", discount=0.99)
    v_part = net.q.weight[:, -1:].detach().clone()
    r_part = net.q.weight[:, :-1].detach().clone()
    opt = torch.optim.Adam(net.parameters(), lr=0.1)
    grid = (torch.rand(4, 3, 6, 6) < 0.3).float()
    for _ in range(3):
        opt.zero_grad()
        net(grid, torch.zeros(4, 2, dtype=torch.long)).square().sum().backward()
        assert float(net.q.weight.grad[:, -1:].abs().max()) == 0.0
        opt.step()
    assert torch.equal(net.q.weight[:, -1:], v_part) and torch.equal(net.fixed_v_kernel, v_part)
    assert not torch.equal(net.q.weight[:, :-1], r_part)  # the rest learns
    # the kernel is value iteration's moves times the discount: channel a reads V at s + d_a
    dr, dc = action_deltas(8)
    for a in range(8):
        expect = torch.zeros(3, 3)
        expect[1 + int(dr[a]), 1 + int(dc[a])] = 0.99
        assert torch.equal(v_part[a, 0], expect)
    assert float(v_part[8].abs().sum()) == 0.0  # the stay channel reads no V
    with pytest.raises(ValueError, match="discount"):
        VINQNet(8, k=2, discount=0.0)
    with pytest.raises(ValueError, match="kernel"):
        VINQNet(8, k=2, kernel="frozen")


@pytest.mark.parametrize("boundary", ["pad", "frame"])
@pytest.mark.parametrize("q_channels", [8, 9, 10])
def test_the_fixed_kernel_pass_equals_the_convolution_it_replaces(boundary, q_channels):
    """The fixed kernel's V term is shifted slices, R's part computed once: the same plan and the same
    gradients as a learned-kernel net holding the same weights (one convolution over [R, V] per pass)."""
    torch.manual_seed(7)
    fixed = VINQNet(8, k=5, hidden=4, q_channels=q_channels, boundary=boundary, terminal="goal",
                    kernel="fixed", discount=0.9)
    learned = VINQNet(8, k=5, hidden=4, q_channels=q_channels, boundary=boundary, terminal="goal")
    learned.load_state_dict(fixed.state_dict())  # q.weight[:, -1:] holds the fixed kernel
    grid = (torch.rand(3, 3, 6, 7) < 0.3).float()
    grid[:, 1] = 0.0
    grid[torch.arange(3), 1, torch.tensor([0, 2, 5]), torch.tensor([6, 3, 0])] = 1.0
    vp = torch.randn(3, 1, 8, 9)
    torch.testing.assert_close(fixed._fixed_v_term(vp, fixed._move_targets(),
                                                   torch.zeros(3, q_channels - 8, 6, 7) if q_channels > 8 else None),
                               torch.nn.functional.conv2d(vp, fixed.fixed_v_kernel), rtol=0, atol=1e-6)
    weights = torch.linspace(-1, 1, 7)  # a loss that weighs the columns apart
    out = {}  # net -> (Q, V, gradients by parameter; of q.weight the reward part only)
    for name, net in (("fixed", fixed), ("learned", learned)):
        net.zero_grad()
        q, v = net.plan(grid)
        ((q.sum(1) * weights).sum() + v.sum()).backward()
        grads = {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None and n != "q.weight"}
        grads["q.weight[:, :-1]"] = net.q.weight.grad[:, :-1].clone()
        out[name] = (q.detach(), v.detach(), grads)
    torch.testing.assert_close(out["fixed"][0], out["learned"][0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out["fixed"][1], out["learned"][1], rtol=1e-5, atol=1e-5)
    assert out["fixed"][2].keys() == out["learned"][2].keys() and len(out["fixed"][2]) == 6
    for name, g in out["fixed"][2].items():
        torch.testing.assert_close(g, out["learned"][2][name], rtol=1e-4, atol=1e-4, msg=name)
    assert float(fixed.q.weight.grad[:, -1:].abs().max()) == 0.0  # the kernel itself gets none


@pytest.mark.parametrize("boundary,terminal", [("pad", "learned"), ("frame", "learned"), ("pad", "goal"),
                                               ("frame", "goal")])
def test_floors_under_v_and_their_removal(boundary, terminal):
    """A constant reward (R0 = -1 per move, stay channel R1 = -5) on an empty 12x12 map, goal (0, 0).

    Value iteration gives V(s) = -5 - (moves to the goal) = -5 - max(x, y). The stay channel
    everywhere floors V at -5 (``learned``); the pad floors V near the edge at -1 - 10
    (``pad``); ``frame`` + ``goal`` leave the exact values.
    """
    net = VINQNet(8, k=30, hidden=2, init="shifts", boundary=boundary, terminal=terminal)
    with torch.no_grad():
        for p in net.reward.parameters():
            p.zero_()
        net.reward[2].bias.copy_(torch.tensor([-1.0, -5.0]))
        grid = torch.zeros(1, 3, 12, 12)
        grid[0, 1, 0, 0] = 1.0
        _, v = net.plan(grid)
    y, x = torch.meshgrid(torch.arange(12), torch.arange(12), indexing="ij")
    exact = -5.0 - torch.maximum(x, y).float()
    if terminal == "learned":
        expected = torch.full((12, 12), -5.0)  # the stay channel is the floor and also the best value
    elif boundary == "pad":
        # the edge cells bump off the map: -1 + pad; a cell d steps from the edge: -11 - d
        edge = torch.minimum(torch.minimum(x, y), torch.minimum(11 - x, 11 - y)).float()
        expected = torch.maximum(exact, -11.0 - edge)
    else:
        expected = exact
    torch.testing.assert_close(v[0], expected)
    assert bool((expected != exact).any()) == ((boundary, terminal) != ("frame", "goal"))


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
    with pytest.raises(ValueError, match="VINNet.init must be one of default, shifts"):
        VINNet(init="zeros")
    for field, bad in (("boundary", "wrap"), ("terminal", "none"), ("kernel", "frozen"), ("discount", 0.0),
                       ("discount", 1.5)):
        with pytest.raises(ValueError, match=f"VINNet.{field} must be"):
            VINNet(**{field: bad})


def test_settings_vin_init_reaches_the_net():
    pool = PoolTask("random:8x8:0.2")
    s = NeuralSettings(task=pool, net=VINNet(k=3, hidden=4, init="shifts"))
    net = make_net(s, 8, 8)
    assert isinstance(net, VINQ) and net.config["init"] == "shifts"
    assert torch.equal(net.module.head.weight[:, :8], torch.eye(8))
    s = NeuralSettings(task=pool, net=VINNet(k=3, hidden=4, init="shifts", boundary="frame", terminal="goal",
                                             kernel="fixed", discount=0.99))
    net = make_net(s, 8, 8)
    assert {k: net.config[k] for k in ("boundary", "terminal", "kernel", "discount")} == {
        "boundary": "frame", "terminal": "goal", "kernel": "fixed", "discount": 0.99}
    assert float(net.module.fixed_v_kernel.max()) == pytest.approx(0.99)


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

    r = train_neural(NeuralSettings(task=PoolTask("random:8x8:0.2"), net=VINNet(k=16, init="shifts"),
                                    algo=DQN(updates_per_batch=16), collection=Collection(frames=4096),
                                    evaluation=Evaluation(every=2048, n_eval=64)))
    assert r.final_success > r.random_success + 0.1


def test_the_command_line_takes_the_vin_prior(tmp_path, capsys):
    import json

    from iql_torch.cli import main

    out = tmp_path / "o"
    argv = ["train-neural", "--pool", "random:6x6:0.2", "--net", "vin", "--vin-k", "6", "--vin-init", "shifts",
            "--algo", "dqn", "--frames", "64", "--envs", "4", "--frames-per-batch", "32", "--n-eval", "4",
            "--batch-size", "8", "--max-steps", "8", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    assert json.loads((out / "results.json").read_text())["settings"]["net"]["init"] == "shifts"
    capsys.readouterr()
    assert main([*argv[:-3], "--vin-init", "zeros", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "--vin-init" in capsys.readouterr().err
    # the VIN-Bellman shape from the command line, and a policy file of it loads as that net
    out2 = tmp_path / "b"
    assert main([*argv[:-3], "--vin-boundary", "frame", "--vin-terminal", "goal", "--vin-kernel", "fixed",
                 "--vin-discount", "0.99", "--out", str(out2), "--quiet"]) == 0
    net = json.loads((out2 / "results.json").read_text())["settings"]["net"]
    assert (net["kind"], net["boundary"], net["terminal"], net["kernel"], net["discount"]) == (
        "vin", "frame", "goal", "fixed", 0.99)
    from iql_torch.experiments import load_policy, save_policy

    pol = load_policy(out2 / "checkpoint.pt")
    again = load_policy(save_policy(pol, tmp_path / "p.pt"))
    assert again.config == pol.config and again.config["kernel"] == "fixed"
    grid = torch.zeros(1, 3, 6, 6)
    grid[0, 1, 5, 5] = 1.0
    with torch.no_grad():
        torch.testing.assert_close(again.module.plan(grid)[1], pol.module.plan(grid)[1])
    assert main([*argv[:-3], "--vin-kernel", "frozen", "--out", str(tmp_path / "y"), "--quiet"]) == 2
    assert "--vin-kernel" in capsys.readouterr().err

"""GPPNQ (gated passes) and DilatedConvQ (a conv net with a global view): shapes, reach, training, files, refusals."""

import pytest
import torch
from tensordict import TensorDict

from iql_torch.cli import main
from iql_torch.core.files import FileRefused
from iql_torch.core.schema import SettingError
from iql_torch.experiments import load_policy, save_policy
from iql_torch.rl import DilatedConvQ, DilatedConvQNet, GPPNQ, GPPNQNet, check_net_config, make_net
from iql_torch.train import DilatedConvNet, GPPNNet, NeuralSettings, PoolTask

torch.set_num_threads(1)


def _maps(n, h, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    grid = torch.zeros(n, 3, h, w)
    grid[:, 0] = (torch.rand(n, h, w, generator=g) < 0.2).float()
    pos = torch.stack([torch.randint(0, w, (n,), generator=g), torch.randint(0, h, (n,), generator=g)], 1)
    grid[torch.arange(n), 1, pos[:, 1].flip(0), pos[:, 0].flip(0)] = 1.0
    return grid, pos


NETS = [lambda: GPPNQNet(8, k=3, hidden=4, kernel=5), lambda: DilatedConvQNet(8, channels=(4, 4, 4)),
        lambda: DilatedConvQNet(4, channels=(4, 4), dilations=(1, 3), pool="none")]


@pytest.mark.parametrize("make", NETS)
@pytest.mark.parametrize("hw", [(5, 4), (8, 8), (13, 7)])
def test_shapes_on_any_map_size_and_leading_dims(make, hw):
    torch.manual_seed(0)
    net = make()
    grid, pos = _maps(6, *hw)
    out = net(grid.reshape(2, 3, 3, *hw), pos.reshape(2, 3, 2))
    assert out.shape == (2, 3, net.config["n_actions"])
    assert torch.allclose(out.reshape(6, -1), net(grid, pos), atol=1e-6)


@pytest.mark.parametrize("make", NETS)
def test_repeated_maps_planned_once_give_each_rows_own_values(make):
    """A batch whose rows share maps (an episode's steps) gives what each row alone gives; the agent
    channel is not read (the agent enters as the cell read)."""
    torch.manual_seed(0)
    net = make()
    grid, pos = _maps(3, 7, 6)
    rows = torch.tensor([0, 1, 0, 2, 1, 0])
    g, p = grid[rows].clone(), torch.tensor([[0, 0], [5, 6], [3, 2], [1, 4], [2, 2], [5, 0]])
    g[torch.arange(6), 2, p[:, 1], p[:, 0]] = 1.0  # the agent channel, as the env sets it
    batch = net(g, p)
    alone = torch.cat([net(g[i:i + 1] * torch.tensor([1.0, 1.0, 0.0]).view(3, 1, 1), p[i:i + 1]) for i in range(6)])
    assert torch.allclose(batch, alone, atol=1e-6)


def _changed(net, far):
    """Whether an obstacle at (far, far) changes the values at cell (0, 0) of an empty 16x16 map."""
    grid = torch.zeros(1, 3, 16, 16)
    grid[0, 1, 15, 0] = 1.0
    pos = torch.zeros(1, 2, dtype=torch.long)
    other = grid.clone()
    other[0, 0, far, far] = 1.0
    return not torch.equal(net(grid, pos), net(other, pos))


def test_reach_of_a_gppn_is_its_passes_times_half_its_kernel():
    """The reward net and the head reach one cell each, a pass kernel // 2: 2 + k * (kernel // 2) cells."""
    torch.manual_seed(0)
    net = GPPNQNet(8, k=2, hidden=4, kernel=5)
    assert _changed(net, 6) and not _changed(net, 7)
    net.k = 3  # one more pass reaches two cells further
    assert _changed(net, 8) and not _changed(net, 9)


def test_reach_of_dilated_layers_and_the_global_branch():
    torch.manual_seed(0)
    local = DilatedConvQNet(8, channels=(4, 4), dilations=(1, 2), pool="none")  # reach 1 + 2 cells
    assert local.receptive_field == 7 and _changed(local, 3) and not _changed(local, 4)
    assert DilatedConvQNet(8, channels=(4,) * 5).receptive_field == 63  # dilations 1..16 cover a 32x32 map
    pooled = DilatedConvQNet(8, channels=(4, 4), dilations=(1, 2), pool="max")
    assert _changed(pooled, 12)


@pytest.mark.parametrize("make", NETS[:2])
def test_the_net_fits_a_fixed_batch(make):
    torch.manual_seed(0)
    net = make()
    grid, pos = _maps(16, 8, 8, seed=3)
    target = -torch.rand(16, 8) * 5
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    losses = []
    for _ in range(60):
        loss = ((net(grid, pos) - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.3 * losses[0]


@pytest.mark.parametrize("module", [lambda: GPPNQ(8, k=3, hidden=4, kernel=3),
                                    lambda: DilatedConvQ(8, channels=(4, 6), dilations=(1, 3), pool="none")])
def test_policy_file_round_trip_gives_equal_outputs(module, tmp_path):
    torch.manual_seed(0)
    net = module()
    grid, pos = _maps(4, 9, 11)
    td = TensorDict({"map": grid, "position": pos}, [4])
    back = load_policy(save_policy(net, tmp_path / "p.pt"))
    assert type(back) is type(net) and back.config == net.config
    assert torch.equal(back(td.clone())["action_value"], net(td.clone())["action_value"])


def test_gppn_with_k_changes_the_passes_only():
    torch.manual_seed(0)
    net = GPPNQ(8, k=2, hidden=4)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    assert net.with_k(9).module.k == 9 and net.config["k"] == 9
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
    with pytest.raises(ValueError, match="k must be an int >= 1, got 0"):
        net.with_k(0)


def test_make_net_builds_the_settings_nets():
    torch.manual_seed(0)
    g = make_net(NeuralSettings(task=PoolTask("random:8x8:0.2"), net=GPPNNet(k=4, hidden=8, kernel=3)), 8, 8)
    d = make_net(NeuralSettings(task=PoolTask("random:8x8:0.2"), net=DilatedConvNet(channels=(4, 4))), 8, 8)
    assert (type(g), g.config) == (GPPNQ, {"n_actions": 8, "k": 4, "hidden": 8, "r_channels": 4, "kernel": 3})
    assert (type(d), d.config["dilations"], d.config["pool"]) == (DilatedConvQ, [1, 2], "max")


def test_bad_settings_are_refused_in_one_line(capsys):
    with pytest.raises(SettingError, match="GPPNNet.kernel must be odd"):
        GPPNNet(kernel=6)
    with pytest.raises(SettingError, match="DilatedConvNet.dilations must hold one dilation per layer"):
        DilatedConvNet(channels=(4, 4), dilations=(1, 2, 4))
    with pytest.raises(ValueError, match="GPPNQNet: hidden must be an int >= 1, got 0"):
        GPPNQNet(hidden=0)
    with pytest.raises(ValueError, match="DilatedConvQNet: pool must be one of"):
        DilatedConvQNet(pool="mean")
    for bad in ({"channels": 32}, {"channels": "32"}, {"channels": (4,), "dilations": 2}):
        with pytest.raises(ValueError, match="DilatedConvQNet: (channels|dilations) must be a sequence of ints"):
            DilatedConvQNet(**bad)
    with pytest.raises(FileRefused, match="config kernel is 99: past the limit 15"):
        check_net_config("gppn", {"n_actions": 8, "k": 4, "kernel": 99}, "p.pt")
    with pytest.raises(FileRefused, match=r"config dilations\[1\] is 0, not an int >= 1"):
        check_net_config("dilated", {"n_actions": 8, "channels": [4, 4], "dilations": [1, 0]}, "p.pt")
    capsys.readouterr()
    assert main(["train-neural", "--pool", "random:8x8:0.2", "--net", "gppn", "--gppn-kernel", "4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["iql-torch: error: GPPNNet.kernel must be odd (a centred kernel), got 4"]


@pytest.mark.slow
def test_train_neural_checkpoint_of_each_net_plays_in_evaluate(tmp_path, capsys):
    for net, flags in (("gppn", ["--gppn-k", "2", "--gppn-hidden", "4"]),
                       ("dilated", ["--dilated-channels", "4,4", "--dilated-pool", "none"])):
        out = tmp_path / net
        assert main(["train-neural", "--pool", "random:6x6:0.2", "--net", net, *flags, "--algo", "dqn",
                     "--frames", "64", "--envs", "4", "--frames-per-batch", "16", "--n-eval", "4", "--quiet",
                     "--out", str(out)]) == 0
        q = load_policy(out / "checkpoint.pt")
        assert type(q) is {"gppn": GPPNQ, "dilated": DilatedConvQ}[net]
        assert main(["evaluate", "--checkpoint", str(out / "checkpoint.pt"), "--pool", "random:10x10:0.2",
                     "--episodes", "4", "--seed", "5", "--vin-k", "5"] if net == "gppn" else
                    ["evaluate", "--checkpoint", str(out / "checkpoint.pt"), "--pool", "random:10x10:0.2",
                     "--episodes", "4", "--seed", "5"]) == 0
    assert "success" in capsys.readouterr().out


@pytest.mark.parametrize("net", [GPPNNet(), DilatedConvNet()])
def test_the_work_estimate_counts_one_plan_per_map_of_an_update(net):
    from iql_torch.train import Collection, Evaluation, NeuralIQL
    from iql_torch.train.neural_limits import check_neural_run, net_cost

    def work(updates):  # the recipe planner's 8x8 stage with this net: 512 batches of 64 frames
        s = NeuralSettings(task=PoolTask("random:8x8:0.2"), net=net, algo=NeuralIQL(updates_per_batch=updates),
                           collection=Collection(frames=32768, num_envs=16, frames_per_batch=64),
                           evaluation=Evaluation(n_eval=200, every=8192))
        return check_neural_run(s, 8, 8, 64, 64, capacity=1000)["work"], net_cost(s, 8, 8)[0]

    (w16, fwd), (w8, _) = work(16), work(8)
    # 8 more updates a batch: 512 batches x 8 updates x 4 episodes (one map each) x 3 forwards, not x 64 steps
    assert w16 - w8 == 512 * 8 * 4 * 3 * fwd


def test_evaluate_passes_of_a_gppn_policy_are_its_gated_passes():
    from iql_torch.cli.neural import vin_passes

    net = GPPNQ(8, k=3, hidden=4)
    opts = {"vin_k": 7, "vin_tol": None, "vin_max_k": None, "checkpoint": "g.pt"}
    assert vin_passes(net, opts)(None) == {"rule": "fixed", "k": 7} and net.module.k == net.config["k"] == 7
    assert vin_passes(net, {**opts, "vin_k": None}) is None and net.module.k == 7  # no --vin-k: as it is
    with pytest.raises(ValueError, match="--vin-tol and --vin-max-k apply to a VIN policy; g.pt holds a GPPNQ"):
        vin_passes(net, {**opts, "vin_k": None, "vin_tol": 0.01})
    with pytest.raises(ValueError, match="--vin-legal applies to a VIN policy; g.pt holds a GPPNQ"):
        vin_passes(net, {**opts, "vin_legal": True})
    with pytest.raises(ValueError, match="--vin-k applies to a VIN or GPPN policy; g.pt holds a DilatedConvQ"):
        vin_passes(DilatedConvQ(8, channels=(4,)), opts)

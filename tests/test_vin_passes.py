"""The fixed-kernel VIN passes (iql_torch.rl.vin_passes) against the previous implementation, kept here as the
reference: every pass's Q channels materialised as shifted copies of V, ``max`` over them, autograd's backward.
Plans bit for bit (values and signed zeros), gradients to float rounding, on random maps with obstacles and ties."""

import pytest
import torch
import torch.nn.functional as F

from iql_torch.rl.planners import VINQNet, _at, _framed
from iql_torch.rl.vin_passes import conv1x1, fixed_passes

torch.set_num_threads(1)


def reference_plan(net: VINQNet, grid: torch.Tensor):
    """The fixed-kernel plan as it was: k + 1 passes, each ``q_r + cat(shifted V) * discount``, then the max."""
    grid = grid.to(net.q.weight.dtype)
    if net.boundary == "frame":
        grid = _framed(grid)
    N, _, H, W = grid.shape
    if net.boundary == "frame":
        r = F.pad(net.reward(grid), (1, 1, 1, 1), mode="replicate")
    else:
        r = F.pad(net.reward(grid), (1, 1, 1, 1))
        inside = F.pad(torch.ones(H, W, dtype=torch.bool), (1, 1, 1, 1))
    stay = None
    if net.terminal == "goal":
        A = net.head.out_features
        stay = (torch.arange(net.q.out_channels) >= A).view(1, -1, 1, 1) & (grid[:, 1:2] <= 0.5)
    v = net.pad_value.expand(N, H, W)
    q_r = F.conv2d(r, net.q.weight[:, :-1], net.q.bias)
    targets = net._move_targets()
    n_rest = net.q.out_channels - len(targets)
    rest = q_r.new_zeros(N, n_rest, H, W) if n_rest else None
    for _ in range(net.k + 1):
        if net.boundary == "frame":
            vp = F.pad(v.unsqueeze(1), (1, 1, 1, 1), mode="replicate")
        else:
            vp = torch.where(inside, F.pad(v, (1, 1, 1, 1)), net.pad_value).unsqueeze(1)
        parts = [vp[:, :, i:i + H, j:j + W] for i, j in targets]
        q = q_r + torch.cat(parts if rest is None else parts + [rest], 1) * net.discount
        v = (q if stay is None else q.masked_fill(stay, float("-inf"))).max(1).values
    if net.boundary == "frame":
        return q[..., 1:-1, 1:-1], v[..., 1:-1, 1:-1]
    return q, v


def _maps(n, h, w, seed):
    g = torch.Generator().manual_seed(seed)
    grid = torch.zeros(n, 3, h, w)
    grid[:, 0] = (torch.rand(n, h, w, generator=g) < 0.3).float()
    rows = torch.arange(n)
    grid[rows, 1, torch.randint(0, h, (n,), generator=g), torch.randint(0, w, (n,), generator=g)] = 1.0
    pos = torch.stack([torch.randint(0, w, (n,), generator=g), torch.randint(0, h, (n,), generator=g)], 1)
    grid[rows, 2, pos[:, 1], pos[:, 0]] = 1.0
    return grid, pos


def _bits(t):
    return t.contiguous().view(torch.int32 if t.dtype == torch.float32 else torch.int64)


def _net(seed, ties, init="shifts", **kw):
    torch.manual_seed(seed)
    net = VINQNet(init=init, kernel="fixed", **kw)
    if ties:  # weights on a coarse grid: equal candidates in many cells, and zeros of both signs
        with torch.no_grad():
            for p in net.reward.parameters():
                p.copy_((p * 4).round() / 4)
            net.q.weight[:, :-1].copy_((net.q.weight[:, :-1] * 2).round() / 2)
            net.q.bias.copy_((net.q.bias * 2).round() / 2)
    return net


CASES = [dict(n_actions=8, k=9, boundary="frame", terminal="goal", discount=0.99),
         dict(n_actions=8, k=7, boundary="pad", terminal="learned", discount=1.0),
         dict(n_actions=4, k=6, boundary="pad", terminal="goal", q_channels=6, discount=0.9),
         dict(n_actions=8, k=5, boundary="frame", terminal="learned", q_channels=8, pad_value=-3.0),
         dict(n_actions=4, k=3, boundary="frame", terminal="goal", q_channels=3, init="default")]


@pytest.mark.parametrize("ties", [False, True])
@pytest.mark.parametrize("case", range(len(CASES)))
def test_fixed_passes_plan_bit_for_bit_and_gradients_as_the_materialised_passes(case, ties):
    kw = CASES[case]
    grid, pos = _maps(6, 5 + case % 2, 6, seed=case)
    net = _net(case, ties, hidden=4, **kw)
    q_new, v_new = net.plan(grid)
    q_old, v_old = reference_plan(net, grid)
    assert torch.equal(_bits(q_new), _bits(q_old)) and torch.equal(_bits(v_new), _bits(v_old))
    w = torch.randn(6, kw["n_actions"], generator=torch.Generator().manual_seed(7))
    grads = []
    for planner in (net.plan, lambda g: reference_plan(net, g)):
        net.zero_grad()
        q, v = planner(grid)
        ((net.head(_at(q, pos)) * w).sum() + 0.1 * v.sum()).backward()
        grads.append([p.grad.clone() for p in net.parameters()])
    for new, old in zip(*grads):
        assert torch.allclose(new, old, rtol=1e-4, atol=1e-4 * max(1.0, float(old.abs().max())))
    if ties:  # the coarse weights did make ties: in some cell the best value is shared by two channels
        assert bool(((q_old == q_old.max(1, keepdim=True).values).sum(1) > 1).any())


@pytest.mark.parametrize("case", range(len(CASES)))
def test_forward_reads_the_plans_q_at_the_agents_cell_bit_for_bit(case):
    # forward runs the last pass at the agents' cells only: the head sees the plan's Q there to the bit
    grid, pos = _maps(7, 6, 5 + case % 2, seed=20 + case)
    net = _net(case, True, hidden=4, **CASES[case])
    q, _ = reference_plan(net, grid)
    assert torch.equal(_bits(net(grid, pos)), _bits(net.head(_at(q, pos))))
    # and the gradients agree with the whole plan's
    w = torch.randn(7, CASES[case]["n_actions"], generator=torch.Generator().manual_seed(3))
    grads = []
    for read in (lambda: net(grid, pos), lambda: net.head(_at(reference_plan(net, grid)[0], pos))):
        net.zero_grad()
        (read() * w).sum().backward()
        grads.append([p.grad.clone() for p in net.parameters()])
    for new, old in zip(*grads):
        assert torch.allclose(new, old, rtol=1e-4, atol=1e-4 * max(1.0, float(old.abs().max())))


def test_conv1x1_gives_the_convolutions_values_and_gradients():
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(5, 3, 1)
    x = torch.randn(4, 5, 6, 7, requires_grad=True)
    g = torch.randn(4, 3, 6, 7)
    out = conv1x1(x, conv)
    assert torch.equal(out, conv(x))
    grads = torch.autograd.grad(out, (x, conv.weight, conv.bias), g)
    for new, old in zip(grads, torch.autograd.grad(conv(x), (x, conv.weight, conv.bias), g)):
        torch.testing.assert_close(new, old, rtol=1e-5, atol=1e-5)


def test_fixed_passes_route_each_cell_to_its_first_best_move_by_hand():
    # 1x3 row, channels west and east, pad -1: pass 1 all west (ties go to the lowest channel), V = [-1, -1, 4];
    # pass 2: west [-1, -1, 4], east [-1, 4, -1] -> V = [-1, 4, 4] from west, east, west
    q_r = torch.tensor([[[[0.0, 0.0, 5.0]], [[0.0, 0.0, 0.0]]]], requires_grad=True)
    v = fixed_passes(q_r, 2, [(1, 0), (1, 2)], 1.0, "pad", torch.tensor(-1.0))
    assert v.tolist() == [[[-1.0, 4.0, 4.0]]]
    v.sum().backward()
    # pass 2's winners take one each; their V cells (ring, 2, 1) pass it on to pass 1, which picked west
    assert q_r.grad.tolist() == [[[[1.0, 1.0, 2.0]], [[0.0, 1.0, 0.0]]]]


def test_fixed_passes_without_grad_keep_nothing_and_give_the_same_values():
    net = _net(3, False, n_actions=8, k=6, hidden=4, boundary="frame", terminal="goal", discount=0.99)
    grid, _ = _maps(4, 6, 6, seed=3)
    with torch.no_grad():
        q, v = net.plan(grid)
    q_old, v_old = reference_plan(net, grid)
    assert torch.equal(_bits(q), _bits(q_old)) and torch.equal(_bits(v), _bits(v_old)) and q.grad_fn is None


def test_non_finite_values_take_the_plain_max_and_agree_with_the_reference():
    # an infinite pad makes every first-pass candidate infinite (and some NaN): the passes fall back to torch.max
    for pad in (float("-inf"), float("inf")):
        net = _net(5, False, n_actions=8, k=4, hidden=4, boundary="pad", terminal="goal", pad_value=pad)
        grid, _ = _maps(3, 5, 5, seed=5)
        for new, old in zip(net.plan(grid), reference_plan(net, grid)):
            torch.testing.assert_close(new, old, rtol=0, atol=0, equal_nan=True)
    # with pad -inf the goal's value spreads as a wave (no NaN): the plain max's indices carry the same gradient
    net = _net(6, False, n_actions=8, k=5, hidden=4, boundary="frame", terminal="goal", pad_value=float("-inf"))
    grid, _ = _maps(3, 5, 5, seed=6)
    grads = []
    for planner in (net.plan, lambda g: reference_plan(net, g)):
        net.zero_grad()
        _, v = planner(grid)
        v.clamp(min=-1e3).sum().backward()  # the cells the wave did not reach: no gradient
        grads.append([p.grad.clone() for p in net.parameters() if p.grad is not None])
    assert len(grads[0]) == len(grads[1]) >= 4  # the reward net and the pass's weights on R
    assert all(bool(torch.isfinite(g).all()) for g in grads[0]) and any(float(g.abs().sum()) > 0 for g in grads[0])
    for new, old in zip(*grads):
        torch.testing.assert_close(new, old, rtol=1e-4, atol=1e-4)


def test_the_benchmark_times_both_passes_on_equal_plans():
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parent.parent / "benchmarks" / "vin_bellman.py"
    spec = importlib.util.spec_from_file_location("vin_bellman", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    row = bench.measure(4, 3, 2)
    assert row["plans_equal"] and (row["size"], row["k"], row["batch"]) == (4, 8, 3)
    assert row["materialised_ms"] > 0 and row["kept_argmax_ms"] > 0
    assert row["speedup"] == row["materialised_ms"] / row["kept_argmax_ms"]
    # the reference net is the test's reference: the same plan bit for bit on other maps too
    grid, _ = _maps(2, 4, 4, seed=9)
    torch.manual_seed(0)
    old = bench.MaterialisedVIN(8, k=8, init="shifts", **bench.SHAPE)
    assert all(torch.equal(a, b) for a, b in zip(old.plan(grid), reference_plan(old, grid)))

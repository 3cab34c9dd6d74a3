"""PlainDQN against TorchRL's DQNLoss: the same losses, gradients, updates and train_neural runs, to the bit."""

import dataclasses

import pytest
import torch
from tensordict import TensorDict

from iql_torch.rl import GoalMLP, train_neural
from iql_torch.rl.dqn_plain import PlainDQN, plain_dqn_unsupported
from iql_torch.rl.losses import dqn_loss
from iql_torch.rl.neural import NeuralLearner
from iql_torch.train import DQN, Collection, Evaluation, MapTask, MLPNet, NeuralSettings

torch.set_num_threads(1)


def _transitions(n=600, size=6, seed=1):
    g = torch.Generator().manual_seed(seed)
    pos, goal, nxt = (torch.randint(0, size, (n, 2), generator=g) for _ in range(3))
    mask, next_mask = (torch.rand(n, 8, generator=g) < 0.7 for _ in range(2))
    mask[:, 0] = next_mask[:, 0] = True
    action = torch.multinomial(mask.float(), 1, generator=g).squeeze(-1)  # a legal action, as explored
    term = torch.rand(n, 1, generator=g) < 0.2
    return TensorDict({"position": pos, "goal": goal, "action": action, "action_mask": mask,
                       "episode_id": torch.zeros(n, dtype=torch.long), "chain_step": torch.arange(n),
                       "next": {"position": nxt, "goal": goal, "action_mask": next_mask, "terminated": term,
                                "done": term, "reward": -torch.rand(n, 1, generator=g)}}, [n])


def _learner(reduction=None):
    torch.manual_seed(3)
    ln = NeuralLearner(GoalMLP(6, 6, 8, hidden=(16, 16)), algo="dqn", gamma=0.9, batch_size=32, target_update=4,
                       reduction=reduction, seed=5)
    ln.extend(_transitions())
    return ln


@pytest.mark.parametrize("reduction", ["mean", "sum"])
def test_updates_equal_dqnloss_to_the_bit(reduction):
    plain, stock = _learner(reduction), _learner(reduction)
    stock.plain = None
    assert isinstance(plain.plain, PlainDQN)
    losses = [(plain.update(), stock.update()) for _ in range(25)]  # 6 target copies among them
    assert all(a == b for a, b in losses) and len({a for a, _ in losses}) > 1
    for a, b in zip(plain.net.parameters(), stock.net.parameters()):
        assert torch.equal(a, b)
    for a, b in zip(plain.loss.target_value_network_params.values(True, True),
                    stock.loss.target_value_network_params.values(True, True)):
        assert torch.equal(a, b)
    assert not torch.equal(plain.loss.target_value_network_params["module", "0", "module", "mlp", "0", "weight"],
                           plain.net.module.mlp[0].weight)  # the target lags: a real target net


def test_loss_and_gradients_equal_dqnloss_with_terminal_and_masked_next_states():
    torch.manual_seed(0)
    net = GoalMLP(6, 6, 8, hidden=(8,))
    loss = dqn_loss(net, 0.95)
    with torch.no_grad():  # a target net unlike the online one
        for v in loss.target_value_network_params.values(True, True):
            v.mul_(-0.5)
    batch = _transitions(64)
    mine = PlainDQN(loss, net).loss(batch)
    mine_grads = torch.autograd.grad(mine, list(net.parameters()))
    theirs = loss(batch.clone())["loss"]
    their_grads = torch.autograd.grad(theirs, list(net.parameters()))
    assert torch.equal(mine, theirs)
    assert all(torch.equal(a, b) for a, b in zip(mine_grads, their_grads))


def test_other_losses_keep_dqnloss():
    net = GoalMLP(4, 4, 8, hidden=(8,))
    assert plain_dqn_unsupported(dqn_loss(net, 0.9, double_dqn=True), net) == "double DQN"
    assert NeuralLearner(net, algo="dqn", double_dqn=True).plain is None
    assert NeuralLearner(net, algo="dqn", prioritized=(0.6, 0.4)).plain is None
    assert NeuralLearner(net, algo="ebu", max_len=4).plain is None
    with pytest.raises(ValueError, match="PlainDQN: double DQN; use the DQNLoss itself"):
        PlainDQN(dqn_loss(net, 0.9, double_dqn=True), net)


def test_train_neural_same_curve_and_weights_with_dqnloss(monkeypatch):
    from iql_torch.rl import driver, neural

    s = NeuralSettings(task=MapTask("random-32-32-10"), net=MLPNet(hidden=(16,)), algo=DQN(batch_size=16, target_update=3),
                       collection=Collection(frames=512, num_envs=4, frames_per_batch=32, max_steps=24),
                       evaluation=Evaluation(n_eval=4, every=128), seed=1)
    nets, real = [], driver._Run.result
    monkeypatch.setattr(driver._Run, "result", lambda run: nets.append(
        {k: v.clone() for k, v in run.net.state_dict().items()}) or real(run))
    calls, plain_loss = [], PlainDQN.loss
    monkeypatch.setattr(PlainDQN, "loss", lambda self, batch: calls.append(1) or plain_loss(self, batch))
    fast = train_neural(s)
    assert len(calls) == fast.updates
    monkeypatch.setattr(neural, "plain_dqn_unsupported", lambda loss, net: "off")
    stock = train_neural(dataclasses.replace(s))
    assert len(calls) == fast.updates  # the second run: DQNLoss
    nan = lambda c: [(f, x, None if g != g else g) for f, x, g in c]  # noqa: E731
    assert nan(fast.curve) == nan(stock.curve) and fast.updates == stock.updates > 0
    assert all(torch.equal(nets[0][k], nets[1][k]) for k in nets[0])

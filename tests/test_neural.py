"""Neural learning parts: the EBU recursion, chains padding, nets, losses, learner."""

import io
import pickle

import pytest
import torch
from tensordict import TensorDict

from iql_torch.core.backtrack import ChainMemory, reverse_sweep
from iql_torch.core.ebu import ebu_targets
from iql_torch.core.td import q_learning_target
from iql_torch.rl import GridWorldEnv
from iql_torch.rl.episodes import pad_chains, split_chains
from iql_torch.rl.losses import EBULoss, dqn_loss, masked_q_actor
from iql_torch.rl.neural import NeuralLearner
from iql_torch.rl.nets import GoalMLP, OneHotQ


# ---------------------------------------------------------------- the EBU recursion by hand

def _hand_batch():
    """Two episodes, A = 2, gamma = 0.5, padded to L = 4.

    Episode 0 (4 steps, ends at the goal): values at the next states s1..s4
    Q(s1) = [0, -4], Q(s2) = [1, 5] with only action 0 legal, Q(s3) = [0, 6], Q(s4) junk (terminal);
    actions a0..a3 = 0, 0, 0, 1 (so a1 = 0 at s1, a2 = 0 at s2, a3 = 1 at s3); rewards -1, -2, -1, 10.
    Episode 1 (2 steps, truncated: the last one bootstraps): Q(s1) = [1, 1], Q(s2) = [2, 8],
    actions 0, 1, rewards -1, -1; positions 2, 3 are padding filled with junk.
    """
    next_q = torch.tensor([[[0.0, -4.0], [1.0, 5.0], [0.0, 6.0], [100.0, 100.0]],
                           [[1.0, 1.0], [2.0, 8.0], [99.0, 99.0], [99.0, 99.0]]])
    action = torch.tensor([[0, 0, 0, 1], [0, 1, 1, 1]])
    reward = torch.tensor([[-1.0, -2.0, -1.0, 10.0], [-1.0, -1.0, 7.0, 7.0]])
    legal = torch.ones(2, 4, 2, dtype=torch.bool)
    legal[0, 1, 1] = False
    term = torch.tensor([[False, False, False, True], [False, False, True, True]])
    mask = torch.tensor([[True, True, True, True], [True, True, False, False]])
    return next_q, action, reward, legal, term, mask


# Episode 0, from the end (Q~(s, a) <- Q + beta (y - Q) at the next step's own action):
#   y3 = 10 (terminal)
#   beta = 0:   y2 = -1 + .5 max(0, 6) = 2;  y1 = -2 + .5 * 1 (legal: action 0 only) = -1.5;  y0 = -1 + .5 max(0, -4) = -1
#   beta = 0.5: Q~(s3,1) = 6 + .5 (10 - 6) = 8,  y2 = -1 + .5 * 8 = 3
#               Q~(s2,0) = 1 + .5 (3 - 1) = 2,   y1 = -2 + .5 * 2 = -1 (the illegal 5 is ignored)
#               Q~(s1,0) = 0 + .5 (-1 - 0) = -.5, y0 = -1 + .5 max(-.5, -4) = -1.25
#   beta = 1:   Q~(s3,1) = 10, y2 = 4;  Q~(s2,0) = 4, y1 = 0;  Q~(s1,0) = 0, y0 = -1
# Episode 1 (truncated): y1 = -1 + .5 max(2, 8) = 3; Q~(s1,1) = 1 + beta (3 - 1) = 1 + 2 beta
#   y0 = -1 + .5 max(1, 1 + 2 beta): beta = 0: -0.5, beta = 0.5: 0, beta = 1: 0.5. Padding: 0.
HAND = {
    0.0: [[-1.0, -1.5, 2.0, 10.0], [-0.5, 3.0, 0.0, 0.0]],
    0.5: [[-1.25, -1.0, 3.0, 10.0], [0.0, 3.0, 0.0, 0.0]],
    1.0: [[-1.0, 0.0, 4.0, 10.0], [0.5, 3.0, 0.0, 0.0]],
}


@pytest.mark.parametrize("beta", [0.0, 0.5, 1.0])
def test_ebu_targets_by_hand(beta):
    y = ebu_targets(*_hand_batch(), gamma=0.5, beta=beta)
    assert y.tolist() == HAND[beta]


def test_ebu_per_episode_beta_and_gamma():
    y = ebu_targets(*_hand_batch(), gamma=torch.tensor([0.5, 0.5]), beta=torch.tensor([1.0, 0.0]))
    assert y.tolist() == [HAND[1.0][0], HAND[0.0][1]]
    with pytest.raises(ValueError, match="beta"):
        ebu_targets(*_hand_batch(), gamma=0.5, beta=torch.tensor([0.5, 0.5, 0.5]))
    with pytest.raises(ValueError, match="next_legal"):
        q, a, r, legal, t, m = _hand_batch()
        ebu_targets(q, a, r, legal.float(), t, m, 0.5, 0.5)


def test_beta_zero_is_one_step_targets():
    g = torch.Generator().manual_seed(3)
    e, length, n = 5, 7, 4
    q = torch.randn(e, length, n, generator=g)
    legal = torch.rand(e, length, n, generator=g) > 0.3
    a = torch.randint(0, n, (e, length), generator=g)
    r = torch.randn(e, length, generator=g)
    term = torch.rand(e, length, generator=g) > 0.7
    lengths = torch.tensor([7, 1, 3, 5, 2])
    mask = torch.arange(length) < lengths.unsqueeze(1)
    y = ebu_targets(q, a, r, legal, term, mask, gamma=0.9, beta=0.0)
    one = q_learning_target(r.flatten(), q.reshape(-1, n), legal.reshape(-1, n), torch.full((e * length,), 0.9),
                            term.flatten()).view(e, length)
    torch.testing.assert_close(y, torch.where(mask, one, torch.zeros_like(one)), rtol=0, atol=0)


# ---------------------------------------------------------------- chains from the env

def _env():
    return GridWorldEnv(torch.zeros(3, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 2), seed=0)


def _episode(env, actions, episode_id):
    """The env's rollout of a fixed action sequence as a chains TensorDict (the contract's keys added)."""
    it = iter(actions)

    def policy(td):
        td["action"] = torch.full(td.batch_size, next(it), dtype=torch.long)
        return td

    td = env.rollout(len(actions), policy, break_when_any_done=True)[0]
    n = td.batch_size[0]
    td["episode_id"] = torch.full((n,), episode_id, dtype=torch.long)
    td["env_index"] = torch.zeros(n, dtype=torch.long)
    td["chain_step"] = torch.arange(n)
    return td


# (0,0) -E-> (1,0) -E-> (2,0) -SE-> (3,1) -S-> (3,2) = the goal: no cell twice
PATH = [0, 0, 7, 6]


def test_one_hot_ebu_pass_is_the_tabular_reverse_sweep():
    env = _env()
    chains = _episode(env, PATH, 0)
    assert chains["next", "terminated"][-1].item() and chains.batch_size[0] == 4
    s_cells, n_actions = env.n_cells, env.n_actions
    alpha, gamma = 0.3, 0.9
    table = torch.randn(s_cells, n_actions, generator=torch.Generator().manual_seed(1))
    # the tabular sweep
    mem = ChainMemory.empty(1, 8)
    for k in range(4):
        mem.append(torch.tensor([True]), chains["observation"][k:k + 1], chains["action"][k:k + 1],
                   chains["next", "reward"][k].view(1))
    q = table.clone().unsqueeze(0)
    reverse_sweep(q, mem, torch.tensor([0]), env.problem.tables.legal, env.problem.map_index, alpha, gamma)
    # one EBU pass: one-hot linear net, target = online, beta = alpha, 0.5 * summed squares, SGD lr = alpha
    net = OneHotQ(s_cells, n_actions, init=None)
    net.module.weight.data.copy_(table)
    loss = EBULoss(net, gamma=gamma, beta=alpha, delay_value=False, reduction="sum")
    opt = torch.optim.SGD(loss.parameters(), lr=alpha)
    loss(pad_chains(chains))["loss"].backward()
    opt.step()
    assert not torch.equal(q[0], table)  # the sweep did change something
    torch.testing.assert_close(net.module.weight.detach(), q[0], rtol=1e-6, atol=1e-7)


def test_pad_split_roundtrip():
    env = _env()
    parts = [_episode(env, PATH, 5), _episode(env, [0, 7, 0, 6], 9), _episode(env, [7, 7, 0], 2)]
    chains = torch.cat(parts)
    split = split_chains(chains)
    assert [p.batch_size[0] for p in split] == [4, 4, 3]
    for a, b in zip(split, parts):
        assert (a == b).all()
    padded = pad_chains(chains)
    assert padded.batch_size == (3, 4)
    assert padded["mask"].tolist() == [[True] * 4, [True] * 4, [True, True, True, False]]
    assert padded["next", "reward"][2, 3].item() == 0.0 and padded["episode_id"][:, 0].tolist() == [5, 9, 2]
    back = torch.cat([padded[i][padded["mask"][i]] for i in range(3)]).exclude("mask")
    assert (back == chains).all()
    assert pad_chains(chains, length=6).batch_size == (3, 6)
    assert pad_chains(chains[:0]).batch_size == (0, 0) and split_chains(chains[:0]) == []
    with pytest.raises(ValueError, match="length=3"):
        pad_chains(chains, length=3)
    bad = chains.clone()
    bad["chain_step"][1] = 3
    with pytest.raises(ValueError, match="chain_step"):
        split_chains(bad)


# ---------------------------------------------------------------- DQNLoss over legal actions

def _dqn_batch():
    return TensorDict({
        "observation": torch.tensor([0, 1]), "action": torch.tensor([2, 1]),
        "action_mask": torch.ones(2, 3, dtype=torch.bool),
        "next": {"observation": torch.tensor([1, 2]), "reward": torch.tensor([[-1.0], [5.0]]),
                 "action_mask": torch.tensor([[False, True, True], [True, True, True]]),
                 "terminated": torch.tensor([[False], [True]]), "done": torch.tensor([[False], [True]]),
                 "truncated": torch.tensor([[False], [False]])}}, batch_size=[2])


def _dqn_net():
    net = OneHotQ(3, 3, init=None)
    net.module.weight.data.copy_(torch.tensor([[1.0, 2.0, 3.0], [10.0, 4.0, -1.0], [0.0, 0.0, 0.0]]))
    return net


@pytest.mark.parametrize("double", [False, True])
def test_dqn_loss_takes_the_legal_max(double):
    loss = dqn_loss(_dqn_net(), gamma=0.5, double_dqn=double, reduction="sum")
    target = list(loss.target_value_network_params.values(True, True))
    assert len(target) == 1
    target[0].data[1] = torch.tensor([12.0, 7.0, 11.0])  # the target net differs at s' = 1 only
    td = _dqn_batch()
    out = loss(td)
    # transition 0: Q(0, 2) = 3, s' = 1, legal {1, 2}, target net row [12, 7, 11] (12 is illegal):
    #   plain:  y = -1 + .5 * max(7, 11) = 4.5,  (3 - 4.5)^2 = 2.25  (an unmasked max: y = 5, 4)
    #   double: online argmax over legal of [10, 4, -1] is action 1 -> y = -1 + .5 * 7 = 2.5, (3 - 2.5)^2 = .25
    #           (unmasked: argmax 0 -> y = -1 + .5 * 12 = 5)
    # transition 1: Q(1, 1) = 4, terminal, y = 5: (4 - 5)^2 = 1
    expected = [0.25, 1.0] if double else [2.25, 1.0]
    assert td["td_error"].flatten().tolist() == expected
    assert out["loss"].item() == sum(expected)


# ---------------------------------------------------------------- pickling

def test_every_module_pickles():
    td = TensorDict({"observation": torch.tensor([0, 5]), "position": torch.tensor([[0, 0], [1, 1]]),
                     "goal": torch.tensor([[3, 2], [3, 2]]), "action_mask": torch.ones(2, 8, dtype=torch.bool)}, [2])
    mods = [GoalMLP(3, 4, 8, hidden=(8,)), OneHotQ(12, 8, init=None), OneHotQ(12, 8, goal_width=4, bias=True),
            masked_q_actor(OneHotQ(12, 8, init=None))]
    for m in mods:
        m2 = pickle.loads(pickle.dumps(m))
        torch.testing.assert_close(m2(td.clone())["action_value"], m(td.clone())["action_value"], rtol=0, atol=0)
    for loss in (EBULoss(GoalMLP(3, 4, 8, hidden=(8,)), 0.9, 0.5), dqn_loss(OneHotQ(12, 8, init=None), 0.9)):
        loss2 = pickle.loads(pickle.dumps(loss))
        for a, b in zip(loss.state_dict().values(), loss2.state_dict().values()):
            assert torch.equal(a, b)
    ln = pickle.loads(pickle.dumps(NeuralLearner(OneHotQ(12, 8), algo="ebu", max_len=4)))
    assert ln.algo == "ebu"


def test_nets_shapes_and_keys():
    net = GoalMLP(3, 4, 8, hidden=(5, 6), scale="symmetric", out_keys=["q"])
    td = TensorDict({"position": torch.zeros(2, 3, 2, dtype=torch.long), "goal": torch.ones(2, 3, 2, dtype=torch.long)},
                    [2, 3])
    assert net(td)["q"].shape == (2, 3, 8)
    oh = OneHotQ(12, 8, goal_width=4)
    oh.module.weight.data[5 * 12 + 2 * 4 + 3] = 1.0  # cell 5, goal (3, 2) = cell 11
    out = oh(TensorDict({"observation": torch.tensor([[5, 4]]), "goal": torch.tensor([[[3, 2], [3, 2]]])}, [1, 2]))
    assert out["action_value"][0, :, 0].tolist() == [1.0, 0.0]
    with pytest.raises(ValueError, match="in_keys"):
        GoalMLP(3, 4, 8, in_keys=["position"])


# ---------------------------------------------------------------- exact resume

def _chains_for_learning():
    env = _env()
    seqs = [PATH, [0, 7, 0, 6], [7, 7, 0], [7, 0, 0, 6], [6, 0, 0, 0, 2, 7]]
    return [_episode(env, s, i) for i, s in enumerate(seqs)]


@pytest.mark.parametrize("algo,target", [("ebu", 4), ("dqn", 0.2)])
def test_learner_resume_is_exact(algo, target):
    torch.manual_seed(0)
    eps = _chains_for_learning()

    def make(seed):
        torch.manual_seed(seed)
        return NeuralLearner(GoalMLP(3, 4, 8, hidden=(16,)), algo=algo, gamma=0.9, beta=0.5, lr=0.01,
                             batch_size=2, capacity=50, max_len=8, target_update=target, seed=7)

    def feed(ln, i):
        ln.extend(eps[i])

    a = make(0)
    for i in range(3):
        feed(a, i)
    for _ in range(3):
        a.update()
    feed(a, 3)
    for _ in range(3):
        a.update()
    # the same with a checkpoint after 3 updates, restored into a learner of another init
    b = make(0)
    for i in range(3):
        feed(b, i)
    for _ in range(3):
        b.update()
    f = io.BytesIO()
    torch.save(b.state_dict(), f)
    f.seek(0)
    c = make(1)
    c.load_state_dict(torch.load(f, weights_only=False))
    feed(c, 3)
    for _ in range(3):
        c.update()
    sa, sc = a.loss.state_dict(), c.loss.state_dict()
    assert sa.keys() == sc.keys() and any("target" in k for k in sa)
    for k in sa:
        assert torch.equal(sa[k], sc[k]), k
    assert a.updates == c.updates == 6
    assert c.buffer._rng is c.generator  # still sampling from the learner's own generator
    assert torch.equal(a.generator.get_state(), c.generator.get_state())
    weights = [k for k in sa if k.endswith("weight") and "target" not in k]
    assert weights and not any(torch.equal(sa[k], make(0).loss.state_dict()[k]) for k in weights)  # it learned


def test_hard_target_update_every_n_updates():
    ln = NeuralLearner(OneHotQ(12, 8), algo="ebu", gamma=0.9, beta=0.5, lr=0.1, optimizer="sgd", batch_size=1,
                       capacity=4, max_len=8, target_update=2, seed=0)
    ln.extend(_episode(_env(), PATH, 0))
    online = lambda: list(ln.loss.value_network_params.values(True, True))[0]  # noqa: E731
    target = lambda: list(ln.loss.target_value_network_params.values(True, True))[0]  # noqa: E731
    seen = []
    for _ in range(4):
        ln.update()
        seen.append(torch.equal(online(), target()))
    assert seen == [False, True, False, True]


def test_learner_stores_what_the_loss_reads():
    ln = NeuralLearner(GoalMLP(3, 4, 8, hidden=(4,)), algo="dqn", batch_size=1)
    chains = _episode(_env(), PATH, 0)
    ln.extend(chains)
    stored = set(ln.buffer.sample().keys(True, True))
    assert ("next", "reward") in stored and "position" in stored and "rng" not in stored and "observation" not in stored
    with pytest.raises(KeyError, match="goal"):
        ln.extend(chains.exclude("goal"))

"""The masked DQN loss on plain tensors: :class:`PlainDQN`, what :func:`~iql_torch.rl.losses.dqn_loss` computes.

``DQNLoss`` over :func:`~iql_torch.rl.losses.masked_q_actor` clones the sampled TensorDict,
swaps the online and then the target parameters into the actor (``to_module``), runs
``QValueModule`` and ``step_mdp`` and builds its output TensorDict: about 2 ms of
TensorDict work per update on the CPU around a few microseconds of network. :class:`PlainDQN`
makes the same tensor operations, in the same order, on the sampled tensors: the online net's
values masked to the legal actions and gathered at the action taken, the target net's values
at ``"next"`` (``torch.func.functional_call`` over the loss's target parameters) masked, their
arg-max's value, ``reward + gamma * (not terminated) * value`` and the squared error, reduced.
The loss, its gradients and so every update are the same to the bit
(``tests/test_dqn_plain.py``). :class:`~iql_torch.rl.NeuralLearner` uses it for its own DQN
loss (no double DQN, no prioritized replay) over a plain ``TensorDictModule``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule

__all__ = ["PlainDQN", "plain_dqn_unsupported"]

_PREFIX = ("module", "0", "module")  # the net's parameters inside masked_q_actor's TensorDictSequential


def plain_dqn_unsupported(loss, net) -> str | None:
    """Why :class:`PlainDQN` cannot compute ``loss`` (a :func:`~iql_torch.rl.losses.dqn_loss` over ``net``); None if it can.

    Example:
        >>> from iql_torch.rl import GoalMLP
        >>> from iql_torch.rl.losses import dqn_loss
        >>> net = GoalMLP(4, 4, 8, hidden=(8,))
        >>> plain_dqn_unsupported(dqn_loss(net, 0.9), net) is None
        True
        >>> plain_dqn_unsupported(dqn_loss(net, 0.9, double_dqn=True), net)
        'double DQN'
    """
    if loss.double_dqn:
        return "double DQN"
    if not loss.delay_value or loss.loss_function != "l2" or loss.reduction not in ("mean", "sum"):
        return "a loss other than dqn_loss's (delay_value, l2, mean or sum)"
    if not isinstance(net, TensorDictModule) or type(net).forward is not TensorDictModule.forward \
            or list(net.out_keys) != ["action_value"] or not all(isinstance(k, str) for k in net.in_keys):
        return f"the net is a {type(net).__name__}, not a TensorDictModule writing 'action_value' alone"
    keys = loss.tensor_keys
    if (keys.action, keys.reward, keys.terminated) != ("action", "reward", "terminated"):
        return "the loss's keys are renamed"
    if not all(k[:3] == _PREFIX for k in loss.target_value_network_params.keys(True, True)):
        return "the loss's actor is not masked_q_actor(net)"
    return None


class PlainDQN:
    """:func:`~iql_torch.rl.losses.dqn_loss`'s loss of a sampled batch on its tensors (see the module docstring).

    Raises ``ValueError`` (saying why) for a loss it does not compute (:func:`plain_dqn_unsupported`).

    Example:
        >>> from tensordict import TensorDict
        >>> from iql_torch.rl import GoalMLP
        >>> from iql_torch.rl.losses import dqn_loss
        >>> _ = torch.manual_seed(0); net = GoalMLP(3, 3, 4, hidden=(8,)); loss = dqn_loss(net, 0.9)
        >>> xy = torch.tensor([[0, 0], [1, 2]]); mask = torch.ones(2, 4, dtype=torch.bool)
        >>> td = TensorDict({"position": xy, "goal": xy, "action": torch.tensor([1, 3]), "action_mask": mask,
        ...                  "next": {"position": xy.flip(0), "goal": xy, "action_mask": mask,
        ...                           "reward": -torch.ones(2, 1), "terminated": torch.tensor([[False], [True]]),
        ...                           "done": torch.tensor([[False], [True]])}}, [2])
        >>> torch.equal(PlainDQN(loss, net).loss(td), loss(td.clone())["loss"])
        True
    """

    def __init__(self, loss, net):
        why = plain_dqn_unsupported(loss, net)
        if why is not None:
            raise ValueError(f"PlainDQN: {why}; use the DQNLoss itself")
        self.dqn, self.module, self.in_keys = loss, net.module, list(net.in_keys)
        self.mask_key = loss.value_network[1].action_mask_key

    def loss(self, batch: TensorDictBase) -> torch.Tensor:
        """The loss of ``batch`` (a replay sample [N]): the squared TD(0) errors' mean (or sum, by the loss's reduction).

        Example:
            >>> from tensordict import TensorDict
            >>> from iql_torch.rl import GoalMLP
            >>> from iql_torch.rl.losses import dqn_loss
            >>> net = GoalMLP(3, 3, 4, hidden=(8,))
            >>> xy, legal = torch.tensor([[0, 0]]), torch.ones(1, 4, dtype=torch.bool)
            >>> td = TensorDict({"position": xy, "goal": xy, "action": torch.tensor([2]), "action_mask": legal,
            ...                  "next": {"position": xy, "goal": xy, "action_mask": legal, "reward": torch.zeros(1, 1),
            ...                           "terminated": torch.tensor([[True]])}}, [1])
            >>> q = net.module(xy, xy)[0, 2]
            >>> torch.equal(PlainDQN(dqn_loss(net, 0.9), net).loss(td), (q - 0.0) ** 2)  # the terminal step's target: 0
            True
        """
        nxt = batch.get("next")
        return self.loss_tensors([batch.get(k) for k in self.in_keys], batch.get(self.mask_key), batch.get("action"),
                                 [nxt.get(k) for k in self.in_keys], nxt.get(self.mask_key), nxt.get("reward"),
                                 nxt.get("terminated"))

    def loss_tensors(self, inputs: list, mask, action, next_inputs: list, next_mask, reward, terminated) -> torch.Tensor:
        """:meth:`loss` from the batch's tensors (the net's inputs and the legal actions, now and at ``"next"``).

        Example:
            >>> from iql_torch.rl import GoalMLP
            >>> from iql_torch.rl.losses import dqn_loss
            >>> net = GoalMLP(3, 3, 4, hidden=(8,)); xy = torch.tensor([[0, 0]]); legal = torch.ones(1, 4, dtype=torch.bool)
            >>> PlainDQN(dqn_loss(net, 0.9), net).loss_tensors([xy, xy], legal, torch.tensor([2]), [xy, xy], legal,
            ...                                                 torch.zeros(1, 1), torch.tensor([[True]])).shape
            torch.Size([])
        """
        q = self.module(*inputs)
        q = torch.where(mask, q, torch.finfo(q.dtype).min)
        if action.ndim != q.ndim:
            action = action.unsqueeze(-1)
        pred = torch.gather(q, -1, index=action).squeeze(-1)
        with torch.no_grad():
            params = {".".join(k[3:]): v for k, v in self.dqn.target_value_network_params.items(True, True)}
            nq = torch.func.functional_call(self.module, params, tuple(next_inputs))
            nq = torch.where(next_mask, nq, torch.finfo(nq.dtype).min)
            next_value = nq.gather(-1, torch.argmax(nq, dim=-1).to(torch.long).unsqueeze(-1))  # as QValueModule
            target = (reward + self.dqn.value_estimator.gamma * (~terminated).int() * next_value).squeeze(-1)
        err = F.mse_loss(pred, target, reduction="none")
        return err.mean() if self.dqn.reduction == "mean" else err.sum()

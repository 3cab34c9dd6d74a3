"""Neural losses with TorchRL's parts: masked DQN (:func:`dqn_loss`), :class:`EBULoss`, replay buffers.

* :func:`masked_q_actor` wraps a network writing ``"action_value"`` with TorchRL's
  ``QValueModule(action_mask_key="action_mask")``: illegal actions' values become
  ``finfo.min`` before the argmax and the ``"chosen_action_value"`` max. ``DQNLoss``'s
  one-step target reads ``"chosen_action_value"`` of the target net at ``"next"`` (its own
  max is unmasked), so through this wrapper the target is a max over the **legal** actions
  at the next state, like :func:`iql_torch.core.td.masked_max` (and double DQN's online
  argmax too). A state with no legal action would get ``finfo.min``: the env never yields
  one (every free cell on a path to the goal has a legal move).
* :func:`dqn_loss`: ``torchrl.objectives.DQNLoss`` over that actor (categorical actions,
  a target net, optional double DQN, TD(0) with ``gamma``).
* :class:`EBULoss`: the Episodic Backward Update over padded episodes
  (:func:`iql_torch.core.ebu.ebu_targets`), a ``LossModule`` with the same target-net
  machinery (``delay_value``; update it with ``SoftUpdate`` / ``HardUpdate``).
* :func:`transition_buffer` / :func:`episode_buffer`: ``ReplayBuffer`` s over
  ``LazyTensorStorage`` sampled with a ``torch.Generator`` you own.

Example:
    >>> import torch
    >>> from torchrl.objectives import HardUpdate
    >>> from iql_torch.rl.nets import OneHotQ
    >>> loss = EBULoss(OneHotQ(4, 2), gamma=0.9, beta=0.5)
    >>> updater = HardUpdate(loss, value_network_update_interval=10)
    >>> loss.in_keys[:3]
    ['observation', ('next', 'observation'), 'action']
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictParams, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import PrioritizedSampler, RandomSampler, Sampler
from torchrl.modules import QValueModule
from torchrl.objectives import DQNLoss, LossModule

from iql_torch.core.ebu import ebu_targets

__all__ = ["masked_q_actor", "dqn_loss", "EBULoss", "transition_buffer", "episode_buffer", "TorchPrioritizedSampler",
           "prioritized_sampler"]


def masked_q_actor(net: TensorDictModuleBase, action_value_key: NestedKey = "action_value",
                   action_mask_key: NestedKey = "action_mask", action_key: NestedKey = "action") -> TensorDictSequential:
    """``net`` followed by a masked ``QValueModule``: writes masked values, the greedy legal action and its value.

    Example:
        >>> from tensordict import TensorDict
        >>> from iql_torch.rl.nets import OneHotQ
        >>> net = OneHotQ(2, 3, init=None); net.module.weight.data[:] = torch.tensor([[5.0, 1.0, 2.0], [0.0, 0.0, 0.0]])
        >>> td = masked_q_actor(net)(TensorDict({"observation": torch.tensor([0]),
        ...                                         "action_mask": torch.tensor([[False, True, True]])}, [1]))
        >>> td["action"].tolist(), td["chosen_action_value"].flatten().tolist()
        ([2], [2.0])
    """
    qv = QValueModule(action_space="categorical", action_value_key=action_value_key,
                      action_mask_key=action_mask_key, out_keys=[action_key, action_value_key, "chosen_action_value"])
    return TensorDictSequential(net, qv)


def dqn_loss(net: TensorDictModuleBase, gamma: float, double_dqn: bool = False,
             delay_value: bool = True, loss_function: str = "l2", reduction: str = "mean",
             action_mask_key: NestedKey = "action_mask") -> DQNLoss:
    """``DQNLoss`` over :func:`masked_q_actor` (``net``): one-step targets with a max over legal actions.

    Example:
        >>> from iql_torch.rl.nets import OneHotQ
        >>> loss = dqn_loss(OneHotQ(4, 2), gamma=0.5)
        >>> loss.action_space, loss.double_dqn
        ('categorical', False)
    """
    actor = masked_q_actor(net, action_mask_key=action_mask_key)
    loss = DQNLoss(actor, loss_function=loss_function, delay_value=delay_value, double_dqn=double_dqn,
                   action_space="categorical", reduction=reduction)
    loss.make_value_estimator(gamma=gamma)
    return loss


class EBULoss(LossModule):
    """Episodic Backward Update loss over padded episodes [E, L] (:func:`iql_torch.rl.pad_chains`).

    The online net's ``Q(s_k, a_k)`` is pulled towards the EBU target ``y_k``
    (:func:`iql_torch.core.ebu.ebu_targets`) computed from the target net's values at
    ``("next", ...)``, the legal moves ``("next", "action_mask")``, ``("next",
    "terminated")`` and the rewards. The loss is ``0.5 * sum (Q - y)^2`` over real
    transitions (``reduction="sum"``, the default: with a one-hot net and SGD at lr = alpha
    this is the tabular update) or, with ``reduction="mean"``, the mean of ``(Q - y)^2``
    over real transitions (no factor 0.5).

    Args:
        value_network: a module writing ``"action_value"`` [E, L, A] (e.g.
            :class:`~iql_torch.rl.nets.GoalMLP`).
        gamma, beta: discount and the EBU diffusion factor (0 = one-step DQN targets).
        delay_value: keep a separate target net (update it with ``SoftUpdate`` /
            ``HardUpdate``); False: the target is the online net, detached.
        reduction: ``"sum"`` or ``"mean"``.

    Keys (``set_keys``): ``action_value``, ``action``, ``reward``, ``terminated``,
    ``action_mask``, ``mask`` (the last four are read under ``"next"`` except ``mask``).

    Example:
        >>> from tensordict import TensorDict
        >>> from iql_torch.rl.nets import OneHotQ
        >>> td = TensorDict({"observation": torch.tensor([[0, 1]]), "action": torch.tensor([[0, 0]]),
        ...     "mask": torch.tensor([[True, True]]),
        ...     "next": {"observation": torch.tensor([[1, 2]]), "reward": -torch.ones(1, 2, 1),
        ...              "terminated": torch.tensor([[[False], [True]]]), "action_mask": torch.ones(1, 2, 1, dtype=torch.bool)}},
        ...     batch_size=[1, 2])
        >>> EBULoss(OneHotQ(3, 1), gamma=1.0, beta=1.0)(td)["loss"].item()   # 0.5 * ((0 - -2)^2 + (0 - -1)^2)
        2.5
    """

    @dataclass
    class _AcceptedKeys:
        action_value: NestedKey = "action_value"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"
        action_mask: NestedKey = "action_mask"
        mask: NestedKey = "mask"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    value_network: TensorDictModuleBase
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    def __init__(self, value_network: TensorDictModuleBase, gamma: float, beta: float, delay_value: bool = True,
                 reduction: str = "sum"):
        super().__init__()
        if reduction not in ("sum", "mean"):
            raise ValueError(f"EBULoss: reduction must be 'sum' or 'mean', got {reduction!r}")
        if not 0.0 <= float(beta) <= 1.0:
            raise ValueError(f"EBULoss: beta must lie in [0, 1], got {beta}")
        self.delay_value = delay_value
        self.convert_to_functional(value_network, "value_network", create_target_params=delay_value)
        self.value_network_in_keys = list(value_network.in_keys)
        self.gamma, self.beta, self.reduction = float(gamma), float(beta), reduction

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self):
        k = self.tensor_keys
        return [*self.value_network_in_keys, *[("next", x) for x in self.value_network_in_keys], k.action, k.mask,
                ("next", k.reward), ("next", k.terminated), ("next", k.action_mask)]

    @property
    def out_keys(self):
        return ["loss"]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """``TensorDict(loss=...)`` for a padded batch of episodes [E, L]."""
        k = self.tensor_keys
        if tensordict.batch_dims != 2:
            raise ValueError(f"EBULoss needs padded episodes [E, L] (pad_chains), got batch size {tuple(tensordict.batch_size)}")
        mask = tensordict.get(k.mask)
        td = tensordict.select(*self.value_network_in_keys, strict=False).clone(False)
        with self.value_network_params.to_module(self.value_network):
            self.value_network(td)
        q = td.get(k.action_value)
        action = tensordict.get(k.action).long()
        q_sa = q.gather(-1, action.clamp(0, q.shape[-1] - 1).unsqueeze(-1)).squeeze(-1)
        nxt = tensordict.get("next")
        with torch.no_grad():
            ntd = nxt.select(*self.value_network_in_keys, strict=False).clone(False)
            with self.target_value_network_params.to_module(self.value_network):
                self.value_network(ntd)
            y = ebu_targets(ntd.get(k.action_value).detach(), action, nxt.get(k.reward).reshape(mask.shape),
                            nxt.get(k.action_mask), nxt.get(k.terminated).reshape(mask.shape), mask,
                            self.gamma, self.beta)
        err = torch.where(mask, q_sa - y, torch.zeros_like(q_sa)).pow(2)
        loss = 0.5 * err.sum() if self.reduction == "sum" else err.sum() / mask.sum().clamp_min(1)
        return TensorDict(loss=loss, target=y)


class TorchPrioritizedSampler(Sampler):
    """Proportional prioritized sampling in plain torch: TorchRL's ``PrioritizedSampler`` rules
    without its C++ segment tree (used when that extension does not load).

    An item is drawn with probability ``p_i / sum(p)``, ``p_i = (|priority_i| + eps) ** alpha``;
    new items get the largest priority seen so far (1 at first); the importance weight is
    ``(N P(i)) ** -beta`` over the largest one possible, ``(N min P) ** -beta``. Draws come from
    the buffer's generator (``torch.multinomial``); the priorities are in ``state_dict()``.

    Example:
        >>> sm = TorchPrioritizedSampler(4, alpha=1.0, beta=1.0)
        >>> sm.extend(torch.arange(4)); sm.update_priority(torch.tensor([0, 1, 2, 3]), torch.tensor([0., 0., 0., 3.]))
        >>> [round(p, 6) for p in sm.priorities.tolist()]
        [0.0, 0.0, 0.0, 3.0]
    """

    def __init__(self, max_capacity: int, alpha: float, beta: float, eps: float = 1e-8):
        self._alpha, self._beta, self._eps = float(alpha), float(beta), float(eps)
        self._p = torch.zeros(int(max_capacity), dtype=torch.float64)
        self._max = 1.0

    @property
    def priorities(self) -> torch.Tensor:
        """The stored ``p_i = (|priority| + eps) ** alpha`` of every slot (a copy; 0 for empty slots)."""
        return self._p.clone()

    def extend(self, index: torch.Tensor) -> None:
        self._p[torch.as_tensor(index).cpu().long().reshape(-1)] = self._max ** self._alpha

    def add(self, index: int) -> None:
        self.extend(torch.tensor([int(index)]))

    def update_priority(self, index, priority, *, storage=None) -> None:
        index = torch.as_tensor(index).cpu().long().reshape(-1)
        priority = torch.as_tensor(priority).detach().cpu().to(torch.float64).abs().reshape(-1) + self._eps
        self._p[index] = priority.expand(index.shape) ** self._alpha
        self._max = max(self._max, float(priority.max()))

    def sample(self, storage, batch_size: int):
        n = len(storage)
        p = self._p[:n]
        index = torch.multinomial(p, batch_size, replacement=True, generator=self._rng)
        prob = p / p.sum()
        weight = (n * prob[index]) ** -self._beta / (n * prob.min()) ** -self._beta
        return index, {"priority_weight": weight.to(torch.float32)}

    def state_dict(self) -> dict:
        return {"priority": self._p.clone(), "max_priority": self._max}

    def load_state_dict(self, state_dict: dict) -> None:
        self._p = state_dict["priority"].to(torch.float64).clone()
        self._max = float(state_dict["max_priority"])

    def _empty(self) -> None:
        self._p.zero_()
        self._max = 1.0

    def dumps(self, path) -> None:
        torch.save(self.state_dict(), f"{path}/sampler.pt")

    def loads(self, path) -> None:
        self.load_state_dict(torch.load(f"{path}/sampler.pt", weights_only=True))


def prioritized_sampler(capacity: int, alpha: float, beta: float) -> Sampler:
    """TorchRL's ``PrioritizedSampler``, or :class:`TorchPrioritizedSampler` where its C++ extension
    does not load (a TorchRL build for another torch).

    Example:
        >>> type(prioritized_sampler(8, 0.6, 0.4)).__name__ in ("PrioritizedSampler", "TorchPrioritizedSampler")
        True
    """
    try:
        return PrioritizedSampler(capacity, alpha=float(alpha), beta=float(beta))
    except RuntimeError:  # "SumSegmentTreeFp32 is not available"
        return TorchPrioritizedSampler(capacity, alpha, beta)


def transition_buffer(capacity: int, batch_size: int, generator: torch.Generator | None = None,
                      device=None, prioritized: tuple[float, float] | None = None) -> ReplayBuffer:
    """A ``ReplayBuffer`` of single transitions (``LazyTensorStorage``, uniform sampling with ``generator``).

    ``extend`` it with a chains TensorDict [N]; ``sample()`` returns [batch_size].
    ``prioritized=(alpha, beta)``: TorchRL's ``PrioritizedSampler`` instead (new items get
    the largest priority so far; ``sample(return_info=True)`` gives their ``"index"`` and
    ``"priority_weight"``, ``update_priority(index, td_error)`` sets them).

    Example:
        >>> from tensordict import TensorDict
        >>> rb = transition_buffer(100, 4, torch.Generator().manual_seed(0))
        >>> _ = rb.extend(TensorDict({"x": torch.arange(10)}, [10]))
        >>> rb.sample().batch_size
        torch.Size([4])
        >>> per = transition_buffer(100, 4, torch.Generator().manual_seed(0), prioritized=(0.6, 0.4))
        >>> _ = per.extend(TensorDict({"x": torch.arange(10)}, [10]))
        >>> batch, info = per.sample(return_info=True)
        >>> sorted(info), info["index"].shape
        (['index', 'priority_weight'], torch.Size([4]))
    """
    if capacity < 1 or batch_size < 1:
        raise ValueError(f"transition_buffer: capacity and batch_size must be >= 1, got {capacity}, {batch_size}")
    if prioritized is None:
        sampler = RandomSampler()
    else:
        sampler = prioritized_sampler(capacity, *prioritized)
    return ReplayBuffer(storage=LazyTensorStorage(capacity, device=device or "cpu"), sampler=sampler,
                        batch_size=batch_size, generator=generator)


def episode_buffer(capacity: int, batch_size: int, generator: torch.Generator | None = None,
                   device=None) -> ReplayBuffer:
    """A ``ReplayBuffer`` whose items are whole padded episodes [L] (``extend`` with ``pad_chains(chains, L)``).

    Every item has the same length L (pad to a fixed L, e.g. the env's step cap); a
    sample [batch_size, L] keeps ``"mask"``. (TorchRL's ``SliceSampler`` samples
    fixed-length slices of a transition storage; EBU needs whole episodes, so one storage
    slot per episode is simpler and exact.)

    Example:
        >>> from tensordict import TensorDict
        >>> rb = episode_buffer(10, 2, torch.Generator().manual_seed(0))
        >>> _ = rb.extend(TensorDict({"x": torch.zeros(3, 5), "mask": torch.ones(3, 5, dtype=torch.bool)}, [3, 5]))
        >>> rb.sample().batch_size
        torch.Size([2, 5])
    """
    if capacity < 1 or batch_size < 1:
        raise ValueError(f"episode_buffer: capacity and batch_size must be >= 1, got {capacity}, {batch_size}")
    return ReplayBuffer(storage=LazyTensorStorage(capacity, device=device or "cpu", ndim=1), sampler=RandomSampler(),
                        batch_size=batch_size, generator=generator)

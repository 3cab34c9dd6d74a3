"""A neural Q-learner over the chains layout: :class:`NeuralLearner` (``algo="dqn"`` or ``"ebu"``).

The intended loop (:func:`iql_torch.rl.train_neural` is this driver, with evaluation and checkpoints)::

    env = TransformedEnv(GridWorldEnv(...), EpisodeTracking(...))
    bt = Backtracking(batch=B, capacity=int(env.base_env.problem.max_steps.max()))  # not an env transform
    net = GoalMLP(env.base_env.height, env.base_env.width, env.base_env.n_actions)
    learner = NeuralLearner(net, algo="ebu", gamma=0.99, beta=0.5, seed=0)
    policy = TensorDictSequential(net, EpsilonGreedy(...))      # or masked_q_actor(net) + exploration
    for td in Collector(env, policy, frames_per_batch=..., total_frames=...):
        learner.extend(bt(td))              # the episodes that ended in this batch (chains)
        if learner.ready():
            for _ in range(updates_per_batch):
                learner.update()            # sample, one optimizer step, target-net update
    torch.save(learner.state_dict(), path)  # exact resume: learner.load_state_dict(torch.load(path))

``"dqn"`` stores single transitions (:func:`~iql_torch.rl.losses.transition_buffer`) and
learns with ``DQNLoss`` over the legal-action max (:func:`~iql_torch.rl.losses.dqn_loss`);
``"ebu"`` stores whole episodes padded to ``max_len`` (:func:`~iql_torch.rl.losses.episode_buffer`)
and learns with :class:`~iql_torch.rl.losses.EBULoss`. The target net follows
``HardUpdate`` (every ``target_update`` steps, an int) or ``SoftUpdate`` (``tau``, a float
in (0, 1)).

Exactly resumable (:meth:`NeuralLearner.state_dict`): the online and target parameters,
the optimizer's state, the replay storage, writer and sampler, the sampling generator's
state, the hard update's counter and the update count: ``k`` updates equal ``k / 2`` +
save/load + ``k / 2`` to the bit on the same device. Not covered: the global torch RNG
(nothing here draws from it after construction).

Example:
    >>> import torch
    >>> from iql_torch.rl.nets import OneHotQ
    >>> learner = NeuralLearner(OneHotQ(4, 2), algo="ebu", gamma=0.9, beta=1.0, lr=0.5,
    ...                         batch_size=1, max_len=3, seed=0)
    >>> learner.ready()
    False
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import HardUpdate, SoftUpdate

from .dqn_plain import PlainDQN, plain_dqn_unsupported
from .episodes import pad_chains
from .losses import EBULoss, dqn_loss, episode_buffer, transition_buffer

__all__ = ["NeuralLearner", "DivergedError"]


class DivergedError(ValueError):
    """The loss of an update became NaN or infinite (a learning rate too large for the net): training stops.

    A ValueError, so the command line prints it as one line.

    Example:
        >>> str(DivergedError("the loss became nan at update 3"))
        'the loss became nan at update 3'
    """

#: the replay capacity when none is given: transitions for ``"dqn"``, whole episodes for ``"ebu"``
DEFAULT_CAPACITY = {"dqn": 100_000, "ebu": 1_000}

_CHAIN_KEYS = ("episode_id", "env_index", "chain_step")


def _has_target(loss) -> bool:
    """Whether a loss module keeps target parameters (what a target update moves)."""
    return any(name.startswith("target_") for name in loss._modules)


class NeuralLearner:
    """DQN or EBU learning from chains TensorDicts: :meth:`extend` then :meth:`update`.

    Args:
        net: a module writing ``"action_value"`` (:mod:`iql_torch.rl.nets`).
        algo: ``"dqn"`` or ``"ebu"``.
        gamma, beta: discount; EBU's diffusion factor (``"ebu"`` only).
        lr: learning rate; ``optimizer``: ``"sgd"`` (plain, no momentum) or ``"adam"``.
        batch_size: transitions (dqn) or episodes (ebu) per update.
        capacity: replay capacity, in the same units (default: 100000 transitions for dqn,
            1000 episodes for ebu; the storage is allocated whole on the first ``extend``).
        max_len: the episode length items are padded to (ebu; e.g. the env's step cap).
        target_update: int n = the target net becomes a copy of the online net after every
            n-th update (``HardUpdate``); a float in (0, 1) = a soft update after every update,
            ``target <- (1 - tau) target + tau online`` (``SoftUpdate(tau=...)``).
        double_dqn: DQN's double-Q target (dqn only).
        reduction: ``"mean"`` (DQNLoss's squared error mean; default for dqn) or, for ebu,
            ``"sum"`` (default: ``0.5 * sum``) / ``"mean"``.
        seed: the sampling generator's seed.
        loss: a TorchRL ``LossModule`` of your own over ``net`` instead of the algo's
            (``algo`` still picks the replay); its ``"loss"`` output (else the sum of its
            ``"loss_*"`` entries) is minimised; with target parameters it follows
            ``target_update``, without none is kept.
        prioritized: ``(alpha, beta)`` for prioritized replay (dqn only: TorchRL's
            ``PrioritizedSampler``); after every update the sampled transitions' priorities
            become the loss's ``"td_error"``, and the loss weighs them by ``"priority_weight"``.
        store_keys: the keys kept in the buffer: ``"loss"`` (default: what the loss reads,
            plus ``episode_id`` and ``chain_step``, and ``env_index`` where present; chains
            lacking one are an error naming it), ``None`` (every key of the chains, e.g. ``"visits"`` [N, S]
            too: large) or a list of keys.

    The built-in DQN loss (no double DQN, no prioritized replay) over a plain
    ``TensorDictModule`` is computed on the sampled tensors by :class:`~iql_torch.rl.dqn_plain.PlainDQN`
    (:attr:`plain`; set it to None to run ``DQNLoss`` itself): the same updates to the bit.

    Example:
        >>> from iql_torch.rl.nets import OneHotQ
        >>> ln = NeuralLearner(OneHotQ(4, 2), algo="dqn", gamma=0.9)
        >>> ln.algo, type(ln.plain).__name__
        ('dqn', 'PlainDQN')
    """

    def __init__(self, net: TensorDictModuleBase, algo: str = "ebu", gamma: float = 0.99,
                 beta: float = 0.5, lr: float = 1e-3, optimizer: str = "adam", batch_size: int = 32,
                 capacity: int | None = None, max_len: int | None = None, target_update: float = 100,
                 double_dqn: bool = False, reduction: str | None = None, seed: int = 0, device=None,
                 store_keys="loss", loss=None, prioritized: tuple[float, float] | None = None):
        if algo not in ("dqn", "ebu"):
            raise ValueError(f"NeuralLearner: algo must be 'dqn' or 'ebu', got {algo!r}")
        if algo == "ebu" and (max_len is None or max_len < 1):
            raise ValueError(f"NeuralLearner: algo='ebu' needs max_len >= 1 (the padded episode length), got {max_len}")
        if double_dqn and algo != "dqn":
            raise ValueError("NeuralLearner: double_dqn applies to algo='dqn' only")
        if prioritized is not None and algo != "dqn":
            raise ValueError("NeuralLearner: prioritized replay applies to algo='dqn' only")
        self.prioritized = prioritized
        self.algo, self.net, self.max_len, self.batch_size, self.updates = algo, net, max_len, batch_size, 0
        if capacity is None:
            capacity = DEFAULT_CAPACITY[algo]
        self.generator = torch.Generator(device="cpu").manual_seed(int(seed))
        if loss is not None:
            self.loss = loss
        elif algo == "dqn":
            self.loss = dqn_loss(net, gamma, double_dqn=double_dqn, reduction=reduction or "mean")
        else:
            self.loss = EBULoss(net, gamma, beta, reduction=reduction or "sum")
        if algo == "dqn":
            self.buffer = transition_buffer(capacity, batch_size, self.generator, device, prioritized=prioritized)
        else:
            self.buffer = episode_buffer(capacity, batch_size, self.generator, device)
        if isinstance(target_update, bool) or target_update <= 0:
            raise ValueError(f"NeuralLearner: target_update must be an int >= 1 or a float in (0, 1), got {target_update}")
        if loss is not None and not _has_target(loss):
            self.target = None
        elif isinstance(target_update, int):
            # TorchRL's HardUpdate copies on the call after its counter reaches the interval
            self.target = HardUpdate(self.loss, value_network_update_interval=target_update - 1)
        elif target_update < 1:
            self.target = SoftUpdate(self.loss, tau=float(target_update))
        else:
            raise ValueError(f"NeuralLearner: target_update must be an int >= 1 or a float in (0, 1), got {target_update}")
        # its own DQN loss on the sampled tensors: the same updates, without DQNLoss's TensorDict work (made once
        # the target updater exists: reading the target parameters before that makes TorchRL warn)
        self.plain = None
        if loss is None and algo == "dqn" and prioritized is None and plain_dqn_unsupported(self.loss, net) is None:
            self.plain = PlainDQN(self.loss, net)
        if isinstance(store_keys, str) and store_keys == "loss":
            store_keys = [k for k in self.loss.in_keys if k != "mask"] + ["episode_id", "chain_step"]
        self.store_keys = None if store_keys is None else list(dict.fromkeys(store_keys))
        if hasattr(self.loss, "value_network_params"):
            params = list(self.loss.value_network_params.values(True, True))
        else:
            params = list(self.loss.parameters())
        if optimizer == "sgd":
            self.optimizer = torch.optim.SGD(params, lr=lr)
        elif optimizer == "adam":
            self.optimizer = torch.optim.Adam(params, lr=lr)
        else:
            raise ValueError(f"NeuralLearner: optimizer must be 'sgd' or 'adam', got {optimizer!r}")

    def extend(self, chains: TensorDictBase) -> None:
        """Store the transitions (dqn) or episodes (ebu) of a chains TensorDict [N].

        Example:
            >>> from iql_torch.rl.nets import OneHotQ
            >>> from tensordict import TensorDict
            >>> ln = NeuralLearner(OneHotQ(4, 1), algo="dqn", batch_size=2, store_keys=None)
            >>> ln.extend(TensorDict({"observation": torch.tensor([0, 1]), "episode_id": torch.tensor([0, 0]),
            ...                       "chain_step": torch.tensor([0, 1])}, [2])); len(ln.buffer)
            2
        """
        if chains.batch_dims != 1:
            raise ValueError(f"NeuralLearner.extend needs chains [N], got batch size {tuple(chains.batch_size)}")
        if chains.batch_size[0] == 0:
            return
        if self.store_keys is not None:
            missing = [k for k in self.store_keys if k not in chains.keys(True)]
            if missing:
                raise KeyError(f"NeuralLearner.extend: the chains lack the keys {missing} (store_keys)")
            chains = chains.select(*self.store_keys, *(k for k in _CHAIN_KEYS if k in chains.keys()))
        if self.algo == "ebu":
            self.buffer.extend(pad_chains(chains, self.max_len))
        else:
            self.buffer.extend(chains)

    def ready(self) -> bool:
        """Whether the buffer holds at least one batch."""
        return len(self.buffer) >= self.batch_size

    def update(self) -> float:
        """One step: sample a batch, one optimizer step on the loss, then the target update; the loss value.

        Example:
            >>> from iql_torch.rl.nets import OneHotQ
            >>> from tensordict import TensorDict
            >>> ln = NeuralLearner(OneHotQ(3, 1), algo="ebu", gamma=1.0, beta=1.0, lr=1.0,
            ...                    optimizer="sgd", batch_size=1, max_len=2)
            >>> ln.extend(TensorDict({"observation": torch.tensor([0, 1]), "action": torch.tensor([0, 0]),
            ...     "episode_id": torch.tensor([0, 0]), "chain_step": torch.tensor([0, 1]),
            ...     "next": {"observation": torch.tensor([1, 2]), "reward": -torch.ones(2, 1),
            ...              "terminated": torch.tensor([[False], [True]]),
            ...              "action_mask": torch.ones(2, 1, dtype=torch.bool)}}, [2]))
            >>> ln.update(), ln.net.module.weight.flatten().tolist()
            (2.5, [-2.0, -1.0, 0.0])
        """
        if not self.ready():
            raise RuntimeError(f"NeuralLearner.update: the buffer holds {len(self.buffer)} items, fewer than a batch")
        if self.prioritized is not None:
            batch, info = self.buffer.sample(return_info=True)
            batch.set("priority_weight", info["priority_weight"].to(batch.device, torch.float32))
        else:
            batch = self.buffer.sample()
        if self.algo == "ebu":
            used = int(batch.get("mask").any(0).nonzero().max()) + 1  # drop the all-padding tail
            batch = batch[:, :used]
        if self.plain is not None:
            loss = self.plain.loss(batch)
        else:
            out = self.loss(batch)
            loss = out["loss"] if "loss" in out.keys() else sum(v for k, v in out.items() if k.startswith("loss_"))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        if self.target is not None:
            self.target.step()
        if self.prioritized is not None:
            td_error = batch.get("td_error", None)
            if td_error is None:
                raise ValueError(f"NeuralLearner: prioritized replay needs the loss to write 'td_error' "
                                 f"({type(self.loss).__name__} does not)")
            self.buffer.update_priority(info["index"], td_error.detach().reshape(-1))
        self.updates += 1
        value = float(loss.detach())  # the one host sync of an update, checked for free
        if not math.isfinite(value):
            group = self.optimizer.param_groups[0]
            raise DivergedError(f"the loss became {value} at update {self.updates} ({type(self.optimizer).__name__}, "
                                f"learning rate {group['lr']:g}): the training diverged; lower the learning rate (--lr)")
        return value

    def state_dict(self) -> dict:
        """Everything :meth:`load_state_dict` needs for an exact resume (see the module docstring)."""
        return {
            "format": "iql_torch.NeuralLearner/1",
            "algo": self.algo,
            "loss": self.loss.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "buffer": self.buffer.state_dict(),
            "generator": self.generator.get_state(),
            "target_counter": getattr(self.target, "counter", None),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict` (same algo and sizes); raises ``ValueError`` on a mismatch.

        Example:
            >>> from iql_torch.rl.nets import OneHotQ
            >>> a = NeuralLearner(OneHotQ(4, 2), algo="dqn", seed=1)
            >>> b = NeuralLearner(OneHotQ(4, 2, init=None), algo="dqn", seed=2)
            >>> b.load_state_dict(a.state_dict()); torch.equal(b.net.module.weight, a.net.module.weight)
            True
        """
        if not isinstance(state, dict) or state.get("format") != "iql_torch.NeuralLearner/1":
            raise ValueError("NeuralLearner.load_state_dict: not a NeuralLearner state_dict")
        if state["algo"] != self.algo:
            raise ValueError(f"NeuralLearner.load_state_dict: the state is for algo {state['algo']!r}, this is {self.algo!r}")
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.buffer.load_state_dict(state["buffer"])
        # ReplayBuffer.load_state_dict installs a new generator of its own: keep sampling from ours
        self.generator.set_state(state["generator"])
        self.buffer.set_rng(self.generator)
        if state["target_counter"] is not None:
            self.target.counter = state["target_counter"]
        self.updates = int(state["updates"])

"""TorchRL's ``QValueActor`` that takes the env's batched action spec as it is.

TorchRL's ``QValueActor(module, spec=env.action_spec)`` reads a leaf spec's last dim as
the action's own (one-hot) dim, so on a batched env with a categorical action (shape
``[B]``) it expects actions ``[B, B]`` and fails. :class:`QValueActor` wraps a leaf
categorical spec with all its dims as batch dims (what ``env.full_action_spec`` says), so
``spec=env.action_spec``, ``env.full_action_spec`` and ``env.action_spec_unbatched`` all work.
"""

from __future__ import annotations

from torchrl.data import Categorical, Composite
from torchrl.modules import QValueActor as _TorchRLQValueActor

__all__ = ["QValueActor"]


class QValueActor(_TorchRLQValueActor):
    """``torchrl.modules.QValueActor`` accepting a batched categorical leaf spec (``env.action_spec``).

    Example:
        >>> import torch
        >>> from iql_torch.rl import GridWorldEnv, TabularQ
        >>> env = GridWorldEnv(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1), batch_size=[2])
        >>> q = TabularQ.create("cql", n_cells=env.n_cells, n_actions=8, batch=2)
        >>> actor = QValueActor(q, spec=env.action_spec, action_space="categorical", action_mask_key="action_mask")
        >>> actor(env.reset())["action"].tolist()     # all ties: the lowest legal heading (east)
        [0, 0]
    """

    def __init__(self, module, *, spec=None, action_key=None, **kwargs):
        if isinstance(spec, Categorical):
            spec = Composite({action_key or "action": spec}, shape=spec.shape)
        super().__init__(module, spec=spec, action_key=action_key, **kwargs)

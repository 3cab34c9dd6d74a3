"""Q-networks as TensorDict modules writing ``"action_value"``: :class:`GoalMLP`, :class:`OneHotQ`.

Both read the keys :class:`~iql_torch.rl.GridWorldEnv` emits, take ``in_keys`` /
``out_keys`` like the rest of the room (:mod:`iql_torch.rl.keys`), work on [B] and [B, T]
(any leading) batches and pickle.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"position": torch.tensor([[0, 0], [3, 2]]), "goal": torch.tensor([[3, 2], [3, 2]]),
    ...                  "observation": torch.tensor([0, 11])}, batch_size=[2])
    >>> GoalMLP(height=3, width=4, n_actions=8, hidden=(16,))(td)["action_value"].shape
    torch.Size([2, 8])
    >>> OneHotQ(n_cells=12, n_actions=8, init=-1.0)(td)["action_value"][1, :2].tolist()
    [-1.0, -1.0]
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from .keys import resolve_keys

__all__ = ["GoalMLPNet", "GoalMLP", "OneHotQNet", "OneHotQ"]


class GoalMLPNet(nn.Module):
    """An MLP ``Q(position, goal, .)`` over (x, y) of the agent and the goal scaled by the grid size.

    Coordinates are scaled to [0, 1] (``x / (W - 1)``, ``y / (H - 1)``), or to [-1, 1] with
    ``scale="symmetric"``; the four numbers go through ``hidden`` layers with ``activation``
    to ``n_actions`` outputs.

    Example:
        >>> net = GoalMLPNet(5, 5, 4, hidden=(8, 8))
        >>> net(torch.zeros(2, 3, 2, dtype=torch.long), torch.ones(2, 3, 2, dtype=torch.long)).shape
        torch.Size([2, 3, 4])
    """

    def __init__(self, height: int, width: int, n_actions: int, hidden: Sequence[int] = (64, 64),
                 activation: type[nn.Module] = nn.ReLU, scale: str = "unit"):
        super().__init__()
        if height < 1 or width < 1 or n_actions < 1:
            raise ValueError(f"GoalMLPNet: height, width, n_actions must be >= 1, got {height}, {width}, {n_actions}")
        if scale not in ("unit", "symmetric"):
            raise ValueError(f"GoalMLPNet: scale must be 'unit' or 'symmetric', got {scale!r}")
        self.scale = scale
        self.register_buffer("extent", torch.tensor([max(width - 1, 1), max(height - 1, 1)], dtype=torch.float32))
        layers, d = [], 4
        for h in hidden:
            layers += [nn.Linear(d, int(h)), activation()]
            d = int(h)
        layers.append(nn.Linear(d, n_actions))
        self.mlp = nn.Sequential(*layers)

    def forward(self, position: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Action values [..., A] at ``position`` for ``goal`` (both int (x, y) [..., 2])."""
        if position.shape[-1:] != (2,) or goal.shape != position.shape:
            raise ValueError(f"GoalMLPNet: position and goal must be (x, y) [..., 2] of one shape, got "
                             f"{tuple(position.shape)} and {tuple(goal.shape)}")
        x = torch.cat([position, goal], -1).to(self.extent.dtype) / self.extent.repeat(2)
        if self.scale == "symmetric":
            x = 2.0 * x - 1.0
        return self.mlp(x)


class GoalMLP(TensorDictModule):
    """``(position, goal) -> action_value`` through a :class:`GoalMLPNet` (one map).

    Args:
        height, width, n_actions, hidden, activation, scale: see :class:`GoalMLPNet`.
        in_keys, out_keys: for the roles ``("position", "goal")`` and ``("action_value",)``.

    Example:
        >>> from tensordict import TensorDict
        >>> m = GoalMLP(4, 4, 8, hidden=(8,), in_keys={"goal": "target"})
        >>> m.in_keys, m(TensorDict({"position": torch.zeros(2, 5, 2, dtype=torch.long),
        ...                          "target": torch.ones(2, 5, 2, dtype=torch.long)}, [2, 5]))["action_value"].shape
        (['position', 'target'], torch.Size([2, 5, 8]))
    """

    def __init__(self, height: int, width: int, n_actions: int, hidden: Sequence[int] = (64, 64),
                 activation: type[nn.Module] = nn.ReLU, scale: str = "unit", in_keys=None, out_keys=None):
        super().__init__(GoalMLPNet(height, width, n_actions, hidden, activation, scale),
                         in_keys=resolve_keys(("position", "goal"), in_keys, "GoalMLP in_keys"),
                         out_keys=resolve_keys(("action_value",), out_keys, "GoalMLP out_keys"))


class OneHotQNet(nn.Module):
    """A linear layer over one-hot(cell) (or one-hot(cell) x one-hot(goal cell)): a Q-table with gradients.

    ``weight`` [D, A] (D = ``n_cells``, or ``n_cells ** 2`` with ``goal_width``) is the
    transposed weight of ``nn.Linear(D, A, bias=bias)`` applied to the one-hot input; the
    forward pass reads the selected row instead of multiplying by a one-hot vector (the
    same values and gradients). So ``weight`` *is* a Q-table [S, A], and with no bias,
    plain SGD at ``lr = alpha`` on ``0.5 * sum (Q(s, a) - y)^2`` is the tabular update
    ``Q(s, a) += alpha (y - Q(s, a))``.

    Args:
        n_cells, n_actions: table size.
        goal_width: the grid width W, to condition on the goal (goal cell = y * W + x);
            None (default): the cell alone.
        bias: add a learned bias per action (off by default: the tabular update needs none).
        init: the initial value of every entry (the tabular Q0), or None for
            ``nn.Linear``'s default initialisation.

    Example:
        >>> net = OneHotQNet(3, 2, init=0.0)
        >>> net.weight.data[2] = torch.tensor([1.0, 2.0])
        >>> net(torch.tensor([[2, 0]])).tolist()
        [[[1.0, 2.0], [0.0, 0.0]]]
    """

    def __init__(self, n_cells: int, n_actions: int, goal_width: int | None = None, bias: bool = False,
                 init: float | None = 0.0):
        super().__init__()
        if n_cells < 1 or n_actions < 1:
            raise ValueError(f"OneHotQNet: n_cells and n_actions must be >= 1, got {n_cells}, {n_actions}")
        if goal_width is not None and (isinstance(goal_width, bool) or not isinstance(goal_width, int)
                                       or goal_width < 1 or n_cells % goal_width):
            raise ValueError(f"OneHotQNet: goal_width must be the grid width, an int >= 1 dividing n_cells={n_cells}, "
                             f"got {goal_width!r}")
        self.n_cells, self.goal_width = n_cells, goal_width
        d = n_cells * n_cells if goal_width is not None else n_cells
        lin = nn.Linear(d, n_actions, bias=bias)
        weight = lin.weight.detach().t().contiguous()
        if init is not None:
            weight.fill_(float(init))
        self.weight = nn.Parameter(weight)
        self.bias = None
        if bias:
            self.bias = nn.Parameter(lin.bias.detach().clone() if init is None else torch.zeros(n_actions))

    def forward(self, observation: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        """Action values [..., A] at the cells ``observation`` (int64 [...]), for ``goal`` ((x, y) [..., 2])."""
        if observation.dtype != torch.int64:
            raise TypeError(f"OneHotQNet needs int64 cell indices, got {observation.dtype}")
        S, W = self.n_cells, self.goal_width
        off = (observation < 0) | (observation >= S)
        what = f"an observation (cell) outside [0, {S})"
        idx = observation
        if W is not None:
            if goal is None:
                raise ValueError("OneHotQNet with goal_width needs the goal (x, y)")
            if goal.shape != (*observation.shape, 2) or goal.is_floating_point():
                raise ValueError(f"OneHotQNet: goal must be integer (x, y) {(*observation.shape, 2)}, got "
                                 f"{goal.dtype} {tuple(goal.shape)}")
            gx, gy = goal[..., 0].long(), goal[..., 1].long()
            g = gy * W + gx
            off = off | (gx < 0) | (gx >= W) | (g < 0) | (g >= S)
            what += f" or a goal off the {W}-wide grid of {S} cells"
            idx = observation * S + g
        if observation.device.type == "cpu":  # a negative index would silently read another row
            if bool(off.any()):
                raise ValueError(f"OneHotQNet: {what}")
        else:  # no host sync on accelerators
            torch._assert_async(~off.any(), f"OneHotQNet: {what}")
        out = self.weight[idx]
        return out if self.bias is None else out + self.bias


class OneHotQ(TensorDictModule):
    """``observation [, goal] -> action_value`` through a :class:`OneHotQNet`.

    Args:
        n_cells, n_actions, goal_width, bias, init: see :class:`OneHotQNet`.
        in_keys, out_keys: for the roles ``("observation",)`` (``("observation", "goal")``
            with ``goal_width``) and ``("action_value",)``.

    Example:
        >>> from tensordict import TensorDict
        >>> m = OneHotQ(4, 2, goal_width=2)
        >>> m.in_keys, m(TensorDict({"observation": torch.tensor([3]), "goal": torch.tensor([[1, 1]])}, [1]))["action_value"].tolist()
        (['observation', 'goal'], [[0.0, 0.0]])
    """

    def __init__(self, n_cells: int, n_actions: int, goal_width: int | None = None, bias: bool = False,
                 init: float | None = 0.0, in_keys=None, out_keys=None):
        roles = ("observation", "goal") if goal_width is not None else ("observation",)
        super().__init__(OneHotQNet(n_cells, n_actions, goal_width, bias, init),
                         in_keys=resolve_keys(roles, in_keys, "OneHotQ in_keys"),
                         out_keys=resolve_keys(("action_value",), out_keys, "OneHotQ out_keys"))

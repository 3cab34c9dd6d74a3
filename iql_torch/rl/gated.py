"""Map-conditioned Q-networks with a long reach: :class:`GPPNQ` (gated passes) and :class:`DilatedConvQ`.

Both plan from the map's obstacle and goal channels (``"map"`` ``[..., 3, H, W]``, 0/1; the
agent channel is not read: the agent enters as the cell its action values are read at,
``"position"`` (x, y)), are fully convolutional over the map framed by one ring of blocked
cells, and plan each distinct map of a batch once (the rows of an episode share their map),
so a batch of whole episodes costs one plan per episode.

* :class:`GPPNQ`: a gated path-planning network (Lee et al., ICML 2018): a reward image
  ``R = f(map)``, then ``k`` passes of a convolutional LSTM cell whose gates are one
  ``kernel x kernel`` convolution of ``[R, h]`` (the hidden state ``h``, a memory ``c``), the
  same weights every pass, in place of a VIN's max over action channels; a 3x3 head from
  ``h`` around the agent's cell to the actions. A pass reaches ``kernel // 2`` cells.
* :class:`DilatedConvQ`: a stack of 3x3 convolutions with dilations 1, 2, 4, ... (a
  receptive field of ``1 + 2 * sum(dilations)`` cells) and, with ``pool="max"``, a global branch:
  each layer's features maxed over the map and added back to every cell; a 1x1 to the actions.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"map": torch.zeros(2, 3, 5, 4), "position": torch.tensor([[0, 0], [3, 4]])}, [2])
    >>> GPPNQ(n_actions=8, k=3, hidden=4)(td)["action_value"].shape
    torch.Size([2, 8])
    >>> DilatedConvQ(n_actions=4, channels=(4, 4))(td)["action_value"].shape
    torch.Size([2, 4])
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from .keys import resolve_keys
from .planners import _flatten, _framed

__all__ = ["GPPNQNet", "GPPNQ", "DilatedConvQNet", "DilatedConvQ", "DILATED_POOLS"]

#: :class:`DilatedConvQNet`'s ``pool`` choices: a global max branch in every layer, or none.
DILATED_POOLS = ("max", "none")


def _count(who: str, name: str, v, lo: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ValueError(f"{who}: {name} must be an int >= {lo}, got {v!r}")
    return v


def _counts(who: str, name: str, v) -> list[int]:
    if isinstance(v, (str, bytes)) or not isinstance(v, Sequence):
        raise ValueError(f"{who}: {name} must be a sequence of ints (one a layer), got {v!r}")
    return [_count(who, name, x) for x in v]


def _distinct_maps(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(maps [U, 3, H + 2, W + 2], index [N])``: the framed obstacle and goal channels (agent channel 0) of
    each distinct map of ``x`` [N, 3, H, W] (0/1, read as ``> 0.5``) and which one each row has."""
    N, _, H, W = x.shape
    keys = (x[:, :2] > 0.5).reshape(N, -1).to(torch.uint8)
    uniq, index = torch.unique(keys, dim=0, return_inverse=True)
    maps = torch.zeros(uniq.shape[0], 3, H, W, dtype=x.dtype, device=x.device)
    maps[:, :2] = uniq.reshape(-1, 2, H, W).to(x.dtype)
    return _framed(maps), index


class _MapPlanner(nn.Module):
    """The shared forward: distinct maps planned once (:meth:`plan`: ``[U, A, H + 2, W + 2]`` on framed maps),
    read at each row's cell."""

    def plan(self, framed: torch.Tensor) -> torch.Tensor:  # pragma: no cover - each net defines it
        raise NotImplementedError

    def forward(self, grid: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
        """Action values [..., A] at ``position`` ((x, y) [..., 2]) on ``grid`` [..., 3, H, W]."""
        lead, x, pos = _flatten(grid, position, type(self).__name__)
        maps, index = _distinct_maps(x.to(self.dtype))
        q = self.plan(maps)
        return q[index, :, pos[:, 1] + 1, pos[:, 0] + 1].reshape(*lead, -1)

    @property
    def dtype(self) -> torch.dtype:
        """The dtype of the weights."""
        return next(self.parameters()).dtype


class GPPNQNet(_MapPlanner):
    """A gated path-planning network ``Q(map, position, .)`` (see the module docstring).

    Args:
        n_actions: the actions of the head.
        k: passes of the LSTM cell (it reaches ``k * (kernel // 2)`` cells; another ``k`` plays, see :meth:`GPPNQ.with_k`).
        hidden: channels of the hidden state ``h`` and the memory ``c`` (and of the reward net's 3x3 layer).
        r_channels: channels of the reward image R.
        kernel: the gates' odd kernel size (3, 5, 7...).

    Example:
        >>> net = GPPNQNet(n_actions=8, k=2, hidden=4)
        >>> net(torch.zeros(2, 7, 3, 6, 5), torch.zeros(2, 7, 2, dtype=torch.long)).shape
        torch.Size([2, 7, 8])
        >>> GPPNQNet(kernel=4)
        Traceback (most recent call last):
        ...
        ValueError: GPPNQNet: kernel must be an odd int >= 1, got 4
    """

    def __init__(self, n_actions: int = 8, k: int = 12, hidden: int = 16, r_channels: int = 4, kernel: int = 5):
        super().__init__()
        for name, v in (("n_actions", n_actions), ("k", k), ("hidden", hidden), ("r_channels", r_channels)):
            _count("GPPNQNet", name, v)
        if isinstance(kernel, bool) or not isinstance(kernel, int) or kernel < 1 or kernel % 2 == 0:
            raise ValueError(f"GPPNQNet: kernel must be an odd int >= 1, got {kernel!r}")
        self.config = {"n_actions": n_actions, "k": k, "hidden": hidden, "r_channels": r_channels, "kernel": kernel}
        self.k = k
        self.reward = nn.Sequential(nn.Conv2d(2, hidden, 3, padding=1), nn.ReLU(), nn.Conv2d(hidden, r_channels, 1))
        self.gates = nn.Conv2d(r_channels + hidden, 4 * hidden, kernel, padding=kernel // 2)
        self.head = nn.Conv2d(hidden, n_actions, 3, padding=1)

    def plan(self, framed: torch.Tensor) -> torch.Tensor:
        """Action values at every cell [N, A, H', W'] of framed maps [N, 3, H', W'] after ``k`` passes.

        Example:
            >>> GPPNQNet(n_actions=8, k=2, hidden=4).plan(torch.zeros(3, 3, 6, 7)).shape
            torch.Size([3, 8, 6, 7])
        """
        r = self.reward(framed[:, :2])
        N, _, H, W = framed.shape
        h = r.new_zeros(N, self.head.in_channels, H, W)
        c = torch.zeros_like(h)
        for _ in range(self.k):
            i, f, o, g = self.gates(torch.cat((r, h), 1)).chunk(4, 1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
        return self.head(h)


class DilatedConvQNet(_MapPlanner):
    """Fully convolutional ``Q(map, position, .)`` with a global view: dilated 3x3 convolutions, a pooled branch.

    Args:
        n_actions: the actions of the 1x1 head.
        channels: the width of each 3x3 layer.
        dilations: each layer's dilation; None: 1, 2, 4, ... (one per layer).
        pool: ``"max"``: each layer's output also gets ``linear(its max over the map)`` added at every cell;
            ``"none"``: no global branch.

    Example:
        >>> net = DilatedConvQNet(n_actions=4, channels=(6, 6, 6))
        >>> net.config["dilations"], net.receptive_field
        ([1, 2, 4], 15)
        >>> net(torch.zeros(2, 3, 5, 5), torch.zeros(2, 2, dtype=torch.long)).shape
        torch.Size([2, 4])
    """

    def __init__(self, n_actions: int = 8, channels: Sequence[int] = (32, 32, 32, 32, 32),
                 dilations: Sequence[int] | None = None, pool: str = "max"):
        super().__init__()
        _count("DilatedConvQNet", "n_actions", n_actions)
        channels = _counts("DilatedConvQNet", "channels", channels)
        if not channels:
            raise ValueError("DilatedConvQNet: channels must hold at least one layer")
        dilations = [2 ** i for i in range(len(channels))] if dilations is None else \
            _counts("DilatedConvQNet", "dilations", dilations)
        if len(dilations) != len(channels):
            raise ValueError(f"DilatedConvQNet: one dilation per layer: {len(channels)} channels, {len(dilations)} "
                             f"dilations")
        if pool not in DILATED_POOLS:
            raise ValueError(f"DilatedConvQNet: pool must be one of {list(DILATED_POOLS)}, got {pool!r}")
        self.config = {"n_actions": n_actions, "channels": channels, "dilations": dilations, "pool": pool}
        self.receptive_field = 1 + 2 * sum(dilations)
        d, self.convs, self.pools = 2, nn.ModuleList(), nn.ModuleList()
        for c, dil in zip(channels, dilations):
            self.convs.append(nn.Conv2d(d, c, 3, padding=dil, dilation=dil))
            if pool == "max":
                self.pools.append(nn.Linear(c, c))
            d = c
        self.head = nn.Conv2d(d, n_actions, 1)

    def plan(self, framed: torch.Tensor) -> torch.Tensor:
        """Action values at every cell [N, A, H', W'] of framed maps [N, 3, H', W'].

        Example:
            >>> DilatedConvQNet(n_actions=4, channels=(4, 4)).plan(torch.zeros(2, 3, 5, 5)).shape
            torch.Size([2, 4, 5, 5])
        """
        x = framed[:, :2]
        for i, conv in enumerate(self.convs):
            x = conv(x)
            if self.pools:
                x = x + self.pools[i](x.amax((2, 3)))[:, :, None, None]
            x = torch.relu(x)
        return self.head(x)


class GPPNQ(TensorDictModule):
    """``(map, position) -> action_value`` through a :class:`GPPNQNet`.

    Args:
        n_actions, k, hidden, r_channels, kernel: see :class:`GPPNQNet`.
        in_keys, out_keys: for the roles ``("map", "position")`` and ``("action_value",)``.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"map": torch.zeros(1, 3, 4, 4), "position": torch.zeros(1, 2, dtype=torch.long)}, [1])
        >>> GPPNQ(8, k=2, hidden=4)(td)["action_value"].shape
        torch.Size([1, 8])
    """

    def __init__(self, n_actions: int = 8, k: int = 12, hidden: int = 16, r_channels: int = 4, kernel: int = 5,
                 in_keys=None, out_keys=None):
        super().__init__(GPPNQNet(n_actions, k, hidden, r_channels, kernel),
                         in_keys=resolve_keys(("map", "position"), in_keys, "GPPNQ in_keys"),
                         out_keys=resolve_keys(("action_value",), out_keys, "GPPNQ out_keys"))

    @property
    def config(self) -> dict:
        """The constructor keywords of the network."""
        return dict(self.module.config)

    def with_k(self, k: int) -> "GPPNQ":
        """Plan with ``k`` passes from now on (returns self; the weights stay, every pass shares them).

        Example:
            >>> GPPNQ(8, k=4, hidden=4).with_k(16).config["k"]
            16
        """
        _count("GPPNQ.with_k", "k", k)
        self.module.k = k
        self.module.config["k"] = k
        return self


class DilatedConvQ(TensorDictModule):
    """``(map, position) -> action_value`` through a :class:`DilatedConvQNet`.

    Args:
        n_actions, channels, dilations, pool: see :class:`DilatedConvQNet`.
        in_keys, out_keys: for the roles ``("map", "position")`` and ``("action_value",)``.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"map": torch.zeros(1, 3, 4, 4), "position": torch.zeros(1, 2, dtype=torch.long)}, [1])
        >>> DilatedConvQ(8, channels=(4, 4), pool="none")(td)["action_value"].shape
        torch.Size([1, 8])
    """

    def __init__(self, n_actions: int = 8, channels: Sequence[int] = (32, 32, 32, 32, 32),
                 dilations: Sequence[int] | None = None, pool: str = "max", in_keys=None, out_keys=None):
        super().__init__(DilatedConvQNet(n_actions, channels, dilations, pool),
                         in_keys=resolve_keys(("map", "position"), in_keys, "DilatedConvQ in_keys"),
                         out_keys=resolve_keys(("action_value",), out_keys, "DilatedConvQ out_keys"))

    @property
    def config(self) -> dict:
        """The constructor keywords of the network."""
        return dict(self.module.config)

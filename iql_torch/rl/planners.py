"""Map-conditioned Q-networks writing ``"action_value"``: :class:`ConvQ` and :class:`VINQ`.

Both read the map channels a :class:`~iql_torch.rl.MapPoolEnv` emits (``"map"``
bool ``[..., 3, H, W]``, or any 0/1 floats: obstacles, goal, agent) and the agent's ``"position"``
(x, y), are fully convolutional (any map size, the weights do not depend on H or W) and
read the action values out at the agent's cell. Leading batch dims ([B], [B, T]) are
flattened and restored. They pickle, and :attr:`config` gives the constructor keywords
(what ``save_policy`` stores beside the weights).

* :class:`ConvQ`: a stack of 3x3 convolutions (the map framed by blocked cells) and a
  1x1 convolution to ``n_actions`` channels.
* :class:`VINQ`: a value-iteration network (Tamar et al., NeurIPS 2016): a reward image
  ``R = f(map)``, a first ``Q = conv([R, V])``, ``V = max_q Q`` from ``V = pad_value``
  (what R alone gives; Tamar's ``q = conv(r)``), then ``k`` iterations of the same, with
  the same weights every time (``V`` is padded off the map with ``pad_value``), and a linear head from the ``Q`` channels at the agent's cell to the
  actions. :meth:`VINQ.planner` sets weights under which ``k`` iterations are exact value
  iteration of the env's cost model.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"map": torch.zeros(2, 3, 5, 4), "position": torch.tensor([[0, 0], [3, 4]])}, [2])
    >>> ConvQ(n_actions=8, channels=(8,))(td)["action_value"].shape
    torch.Size([2, 8])
    >>> VINQ(n_actions=4, k=3, hidden=4)(td)["action_value"].shape
    torch.Size([2, 4])
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from tensordict.nn import TensorDictModule
from torch import nn

from iql_torch.core.choices import RewardConfig
from iql_torch.core.grid import action_deltas, moves_onto_free

from .keys import resolve_keys
from .vin_passes import _changed, channel_max, converged_passes, conv1x1, fixed_passes

__all__ = ["ConvQNet", "ConvQ", "VINQNet", "VINQ", "VIN_INITS", "VIN_BOUNDARIES", "VIN_TERMINALS", "VIN_KERNELS"]

#: :class:`VINQNet`'s ``init`` choices.
VIN_INITS = ("default", "shifts")
#: :class:`VINQNet`'s ``boundary`` choices: what V reads past the map's edge.
VIN_BOUNDARIES = ("pad", "frame")
#: :class:`VINQNet`'s ``terminal`` choices: where the channels past the actions enter V.
VIN_TERMINALS = ("learned", "goal")
#: :class:`VINQNet`'s ``kernel`` choices: the transition kernel (the weights on V) learned or fixed.
VIN_KERNELS = ("learned", "fixed")


def _flatten(grid: torch.Tensor, position: torch.Tensor, who: str):
    if grid.dim() < 4 or grid.shape[-3] != 3:
        raise ValueError(f"{who}: the map must be channels [..., 3, H, W] (obstacles, goal, agent), got "
                         f"{tuple(grid.shape)}")
    lead = grid.shape[:-3]
    if position.shape != (*lead, 2):
        raise ValueError(f"{who}: position must be (x, y) [..., 2] with the map's leading dims {tuple(lead)}, got "
                         f"{tuple(position.shape)}")
    if position.is_floating_point() or position.dtype == torch.bool:
        raise ValueError(f"{who}: position must be integer (x, y), got {position.dtype}")
    H, W = grid.shape[-2:]
    pos = position.reshape(-1, 2).long()
    off = (pos[:, 0] < 0) | (pos[:, 0] >= W) | (pos[:, 1] < 0) | (pos[:, 1] >= H)
    if pos.device.type == "cpu":  # a negative index would silently read the other side of the map
        if bool(off.any()):
            i = int(off.nonzero()[0, 0])
            raise ValueError(f"{who}: position (x, y) = {tuple(pos[i].tolist())} (row {i}) is off the {W}x{H} map")
    else:  # no host sync on accelerators
        torch._assert_async(~off.any(), f"{who}: a position is off the {W}x{H} map")
    return lead, grid.reshape(-1, 3, H, W).to(torch.float32), pos


def _framed(x: torch.Tensor) -> torch.Tensor:
    """Maps [N, 3, H, W] in one ring of blocked cells: [N, 3, H + 2, W + 2]."""
    framed = F.pad(x, (1, 1, 1, 1))
    framed[:, 0, 0, :] = 1.0
    framed[:, 0, -1, :] = 1.0
    framed[:, 0, :, 0] = 1.0
    framed[:, 0, :, -1] = 1.0
    return framed


def legal_moves(blocked: torch.Tensor, n_actions: int = 8, corner_cutting: bool = False) -> torch.Tensor:
    """Which moves are legal at each cell: ``[N, A, H, W]`` from ``blocked`` ``[N, H, W]`` (off the map: blocked).

    A move is legal when its target cell is free and, for a diagonal without ``corner_cutting``, both
    cells it passes are free (the env's rule, :func:`~iql_torch.core.grid.moves_onto_free`); the cell
    itself may be blocked.

    Example:
        >>> blocked = torch.tensor([[[False, True], [False, False]]])
        >>> legal_moves(blocked, 8)[0, :, 1, 0].tolist()   # from (x, y) = (0, 1): east, north; not the diagonal
        [True, False, True, False, False, False, False, False]
    """
    return moves_onto_free(blocked, n_actions, corner_cutting).permute(0, 3, 1, 2).contiguous()


def _at(q: torch.Tensor, position: torch.Tensor, offset: int = 0) -> torch.Tensor:
    """q [N, C, H', W'] read at (x, y) + offset of each row: [N, C]."""
    n = torch.arange(q.shape[0], device=q.device)
    return q[n, :, position[:, 1] + offset, position[:, 0] + offset]


class ConvQNet(nn.Module):
    """Fully convolutional ``Q(map, position, .)``: 3x3 convolutions with ReLU, then a 1x1 to the actions.

    The map is framed by one ring of blocked cells first (obstacle channel 1), so the
    edge of the map looks like a wall. ``channels``: the width of each 3x3 layer.

    Example:
        >>> net = ConvQNet(n_actions=4, channels=(6, 6))
        >>> net(torch.zeros(2, 7, 3, 5, 5), torch.zeros(2, 7, 2, dtype=torch.long)).shape
        torch.Size([2, 7, 4])
    """

    def __init__(self, n_actions: int = 8, channels: Sequence[int] = (32, 32, 32)):
        super().__init__()
        channels = [int(c) for c in channels]
        if n_actions < 1 or not channels or min(channels) < 1:
            raise ValueError(f"ConvQNet: n_actions >= 1 and at least one layer of >= 1 channels, got {n_actions}, "
                             f"{channels}")
        self.config = {"n_actions": int(n_actions), "channels": channels}
        layers, d = [], 3
        for c in channels:
            layers += [nn.Conv2d(d, c, 3, padding=1), nn.ReLU()]
            d = c
        layers.append(nn.Conv2d(d, n_actions, 1))
        self.body = nn.Sequential(*layers)

    def forward(self, grid: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
        """Action values [..., A] at ``position`` ((x, y) [..., 2]) on ``grid`` [..., 3, H, W]."""
        lead, x, pos = _flatten(grid, position, "ConvQNet")
        q = self.body(_framed(x))
        return _at(q, pos, 1).reshape(*lead, -1)


class VINQNet(nn.Module):
    """A value-iteration network ``Q(map, position, .)`` (see the module docstring).

    Args:
        n_actions: the actions of the head.
        k: value-iteration steps after the first pass (at least the longest path, in moves, it should plan).
        hidden: channels of the reward net's 3x3 layer (``R = conv1x1(relu(conv3x3(map)))``).
        r_channels: channels of the reward image R.
        q_channels: channels of Q (V is their max); default ``n_actions + 1``.
        pad_value: V's value before the first iteration and off the map.
        init: ``"default"`` (PyTorch's initialisation of every layer) or ``"shifts"``: a
            structural prior for learning from scratch, see :meth:`init_shifts` (the
            transition kernel starts as the moves of value iteration, the head reads them
            out; the reward net keeps PyTorch's random initialisation and is learned).
        boundary: ``"pad"`` (V is ``pad_value`` off the map, R is 0 there) or ``"frame"``:
            the map is framed by one ring of blocked cells (an edge looks like a wall to the
            reward net, as in :class:`ConvQNet`) and V past the ring repeats the ring's own
            values (replicate padding), so no constant enters an iteration but the first.
        terminal: ``"learned"`` (every Q channel enters ``V = max``) or ``"goal"``: the
            channels past the actions enter V only at the goal cell, as in value iteration.
            ``"frame"`` and ``"goal"`` remove the floor a ``"pad"`` / ``"learned"`` net
            learns on small maps (docs/neural.md, "Floors").
        kernel: ``"learned"`` or ``"fixed"``: the weights on V are value iteration's moves
            times ``discount`` and stay so; what is learned is the reward image, its weights
            in the pass and the head (a learned kernel contracts V, docs/neural.md).
        discount: the weight on V of :meth:`init_shifts` and of the fixed kernel (the
            training's gamma makes each pass a discounted Bellman backup); 1 by default.

    Example:
        >>> net = VINQNet(n_actions=8, k=4, hidden=4)
        >>> q, v = net.plan(torch.zeros(2, 3, 6, 5))
        >>> q.shape, v.shape
        (torch.Size([2, 9, 6, 5]), torch.Size([2, 6, 5]))
    """

    def __init__(self, n_actions: int = 8, k: int = 20, hidden: int = 16, r_channels: int = 2,
                 q_channels: int | None = None, pad_value: float = -10.0, init: str = "default",
                 boundary: str = "pad", terminal: str = "learned", kernel: str = "learned", discount: float = 1.0):
        super().__init__()
        for name, v, allowed in (("init", init, VIN_INITS), ("boundary", boundary, VIN_BOUNDARIES),
                                 ("terminal", terminal, VIN_TERMINALS), ("kernel", kernel, VIN_KERNELS)):
            if v not in allowed:
                raise ValueError(f"VINQNet: {name} must be one of {list(allowed)}, got {v!r}")
        if isinstance(discount, bool) or not isinstance(discount, (int, float)) or not 0.0 < discount <= 1.0:
            raise ValueError(f"VINQNet: discount must be a number in (0, 1], got {discount!r}")
        q_channels = n_actions + 1 if q_channels is None else int(q_channels)
        for name, v in (("n_actions", n_actions), ("k", k), ("hidden", hidden), ("r_channels", r_channels),
                        ("q_channels", q_channels)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"VINQNet: {name} must be an int >= 1, got {v!r}")
        self.config = {"n_actions": n_actions, "k": k, "hidden": hidden, "r_channels": r_channels,
                       "q_channels": q_channels, "pad_value": float(pad_value)}
        # (a default stays out of the config, as it was before the option: old checkpoints load alike)
        for name, v, default in (("init", init, "default"), ("boundary", boundary, "pad"),
                                 ("terminal", terminal, "learned"), ("kernel", kernel, "learned"),
                                 ("discount", float(discount), 1.0)):
            if v != default:
                self.config[name] = v
        self.k = k
        #: evaluation only: the convergence tolerance on V (None: ``k`` passes), the cap on the iterations
        #: (None: ``4 * (H + W)``) and the iterations each plan took under it (see :meth:`plan`)
        self.tol: float | None = None
        self.max_k: int | None = None
        self.passes_used: list[int] = []
        #: evaluation only: None, or the env's corner-cutting rule, under which the value iterations take V's max
        #: over the legal moves only (see :meth:`VINQ.legal_moves`)
        self.legal: bool | None = None
        self.boundary, self.terminal, self.kernel, self.discount = boundary, terminal, kernel, float(discount)
        self.reward = nn.Sequential(nn.Conv2d(3, hidden, 3, padding=1), nn.ReLU(), nn.Conv2d(hidden, r_channels, 1))
        self.q = nn.Conv2d(r_channels + 1, q_channels, 3)  # no padding: R and V are padded by hand
        self.head = nn.Linear(q_channels, n_actions)
        self.register_buffer("pad_value", torch.tensor(float(pad_value)))
        if init == "shifts":
            self.init_shifts()
        if kernel == "fixed":  # (not in the state dict: it is the config's; q.weight holds a copy)
            self.register_buffer("fixed_v_kernel", self._move_kernel(), persistent=False)
            with torch.no_grad():
                self.q.weight[:, -1:] = self.fixed_v_kernel

    def _move_kernel(self) -> torch.Tensor:
        """[q_channels, 1, 3, 3]: ``discount`` on V of the move's target cell for each action channel, 0 elsewhere."""
        w = torch.zeros(self.q.out_channels, 1, 3, 3)
        for a, (i, j) in enumerate(self._move_targets()):
            w[a, 0, i, j] = self.discount
        return w

    def _move_targets(self) -> list[tuple[int, int]]:
        """For each action channel, the (row, column) in a 3x3 window of its move's target cell."""
        A, C = self.head.out_features, self.q.out_channels
        dr, dc = action_deltas(A)
        return [(1 + int(dr[a]), 1 + int(dc[a])) for a in range(min(A, C))]

    def _fixed_v_term(self, vp: torch.Tensor, targets: list[tuple[int, int]],
                      rest: torch.Tensor | None) -> torch.Tensor:
        """``conv2d(vp, fixed_v_kernel)`` as shifted slices ([N, 1, H + 2, W + 2] -> [N, C, H, W]; ``targets``:
        :meth:`_move_targets`, ``rest``: zeros for the channels past them): the same values (one non-zero weight
        per channel), without a convolution and its backward in every pass."""
        H, W = vp.shape[-2] - 2, vp.shape[-1] - 2
        parts = [vp[:, :, i:i + H, j:j + W] for i, j in targets]
        return torch.cat(parts if rest is None else parts + [rest], 1) * self.discount

    @torch.no_grad()
    def init_shifts(self) -> "VINQNet":
        """Start the transition kernel as value iteration's moves; the reward net stays as it is (returns self).

        Action channel a (move (dr, dc)) becomes ``Q_a(s) = R_0(s) + discount * V(s + (dr, dc))``
        (weight ``discount`` on V at the target cell, 1 on the first reward channel at the cell itself, 0
        elsewhere, bias 0); a channel past the actions, if any, is ``R_1(s)`` (the "stay /
        terminal" channel: what lets V be high at the goal), and the head starts as the
        identity from the action channels to the actions (``action_value[a] = Q_a`` at the
        agent's cell). Every weight stays trainable. Unlike :meth:`set_planner_weights`
        nothing about the env's costs, obstacles or goal is set: the reward image R is
        still the randomly initialised reward net, learned from the env's returns.

        Needs ``q_channels >= n_actions``; a second reward channel for the stay channel.

        Example:
            >>> net = VINQNet(n_actions=4, k=2, hidden=4, init="shifts")
            >>> net.q.weight[1, -1].tolist()          # move 1 = north (dr, dc) = (-1, 0): V one row up
            [[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
            >>> net.head.weight.tolist()[1][:5]
            [0.0, 1.0, 0.0, 0.0, 0.0]
        """
        A, C = self.head.out_features, self.q.out_channels
        rc = self.q.in_channels - 1
        if C < A:
            raise ValueError(f"init_shifts needs q_channels >= n_actions = {A}, got {C}")
        self.q.weight.zero_()
        self.q.bias.zero_()
        dr, dc = action_deltas(A)
        for a in range(A):
            self.q.weight[a, rc, 1 + int(dr[a]), 1 + int(dc[a])] = self.discount  # V of the target cell
            self.q.weight[a, 0, 1, 1] = 1.0  # the reward of the cell itself
        for c in range(A, C):
            self.q.weight[c, min(1, rc - 1), 1, 1] = 1.0  # R_1 (R_0 when R has one channel)
        self.head.weight.zero_()
        self.head.bias.zero_()
        self.head.weight[:, :A] = torch.eye(A)
        return self

    def plan(self, grid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Q [N, q_channels, H, W], V [N, H, W])`` after ``k`` iterations, for maps [N, 3, H, W].

        With :attr:`tol` set (:meth:`VINQ.until_converged`) the iterations run until one changes V by at
        most ``tol`` on the free cells of every map of the batch (or :attr:`max_k` iterations, default
        ``4 * (H + W)``); the iterations it took are appended to :attr:`passes_used`."""
        H0, W0 = grid.shape[-2:]
        grid, r, inside, off_goal = self._inputs(grid)
        stay = self._stay(off_goal)
        N, _, H, W = grid.shape
        tol, cap = self.tol, (4 * (H0 + W0) if self.max_k is None else self.max_k)
        free = None if tol is None else grid[:, 0] <= 0.5  # (framed: the ring is blocked, not free)
        if self.kernel == "fixed":
            legal = self._legal(grid)
            v, fixed = self._fixed_v(r, off_goal, free, cap, legal)
            q, v = self._pass(r, v, inside, stay, fixed)
            if legal is not None:  # the plan's V: the last pass's max over the legal moves too
                skip = torch.cat((~legal, torch.zeros_like(q[:, legal.shape[1]:], dtype=torch.bool)), 1)
                v = q.masked_fill(skip if stay is None else skip | stay, -1e4).max(1).values
        else:
            q, v = self._learned_passes(r, self.pad_value.expand(N, H, W), inside, stay, tol, cap, free)
        if self.boundary == "frame":  # the map's cells, without the ring
            return q[..., 1:-1, 1:-1], v[..., 1:-1, 1:-1]
        return q, v

    def _inputs(self, grid: torch.Tensor):
        """(the maps as planned: framed with ``"frame"``; R padded by one cell; ``inside``: the map's cells of
        the padded R with ``"pad"``, else None; ``off_goal``: with ``"goal"`` the cells but the goal, bool
        [N, 1, H, W], else None)."""
        grid = grid.to(self.q.weight.dtype)
        if self.boundary == "frame":
            grid = _framed(grid)
        if self.kernel == "fixed":  # (the same R, its 1x1 layer's backward as matrix products)
            r = conv1x1(self.reward[1](self.reward[0](grid)), self.reward[2])
        else:
            r = self.reward(grid)
        inside = None
        if self.boundary == "frame":
            r = F.pad(r, (1, 1, 1, 1), mode="replicate")
        else:
            H, W = grid.shape[-2:]
            r = F.pad(r, (1, 1, 1, 1))
            inside = F.pad(torch.ones(H, W, dtype=torch.bool, device=grid.device), (1, 1, 1, 1))
        off_goal = grid[:, 1:2] <= 0.5 if self.terminal == "goal" else None
        return grid, r, inside, off_goal

    def _stay(self, off_goal: torch.Tensor | None) -> torch.Tensor | None:
        """With ``"goal"``: where a channel is kept out of V = max, bool [N, q_channels, H, W] (the channels past the
        actions off the goal cell); else None."""
        if off_goal is None:
            return None
        A = self.head.out_features
        return (torch.arange(self.q.out_channels, device=off_goal.device) >= A).view(1, -1, 1, 1) & off_goal

    def _legal(self, grid: torch.Tensor) -> torch.Tensor | None:
        """With :attr:`legal` set, the legal moves [N, A', H, W] of the maps as planned (A': the move channels)."""
        if self.legal is None:
            return None
        return legal_moves(grid[:, 0] > 0.5, self.head.out_features, self.legal)[:, :len(self._move_targets())]

    def _fixed_v(self, r, off_goal, free, cap, legal=None):
        """The fixed kernel's passes but the last: (V, (Q_R, targets, rest) for :meth:`_pass`). R's part of a
        pass is the same in every pass: computed once. ``legal``: the iterations' max over these moves only."""
        N, H, W = r.shape[0], r.shape[-2] - 2, r.shape[-1] - 2
        q_r = F.conv2d(r, self.q.weight[:, :-1], self.q.bias)
        targets = self._move_targets()  # (once, not in every pass)
        n_rest = self.q.out_channels - len(targets)
        rest = q_r.new_zeros(N, n_rest, H, W) if n_rest else None
        q_in = q_r
        if legal is not None:  # the plan's Q stays the trained one (q_r); the iterations skip illegal moves
            q_in = torch.cat((q_r[:, :len(targets)].masked_fill(~legal, -1e4), q_r[:, len(targets):]), 1)
            free = None if free is None else free & legal.any(1)  # (a free cell with no move never settles)
        if self.tol is None:
            v = fixed_passes(q_in, self.k, targets, self.discount, self.boundary, self.pad_value, off_goal)
        else:
            v, k = converged_passes(q_in, cap, targets, self.discount, self.boundary, self.pad_value, self.tol, free,
                                    off_goal)
            self.passes_used.append(k)
        return v, (q_r, targets, rest)

    def _fixed_q_at(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """Q [N, q_channels] of :meth:`plan` at each map's cell ``pos`` ((x, y) [N, 2]), the same values: the
        fixed kernel's last pass at those cells only."""
        grid, r, inside, off_goal = self._inputs(x)
        v, (q_r, targets, rest) = self._fixed_v(r, off_goal, None, None, self._legal(grid))
        vp = self._padded(v, inside)[:, 0]
        o = 1 if self.boundary == "frame" else 0  # the ring
        n = torch.arange(q_r.shape[0], device=q_r.device)
        y, x_ = pos[:, 1] + o, pos[:, 0] + o
        ti = torch.tensor([i for i, _ in targets], device=q_r.device)
        tj = torch.tensor([j for _, j in targets], device=q_r.device)
        near = vp[n.view(-1, 1), y.view(-1, 1) + ti, x_.view(-1, 1) + tj]  # V at each move's target cell
        if rest is not None:
            near = torch.cat((near, rest[:, :, 0, 0]), 1)
        return q_r[n, :, y, x_] + near * self.discount

    def _padded(self, v: torch.Tensor, inside) -> torch.Tensor:
        """V [N, H, W] padded by one cell as a pass reads it: [N, 1, H + 2, W + 2]."""
        if self.boundary == "frame":
            return F.pad(v.unsqueeze(1), (1, 1, 1, 1), mode="replicate")
        return torch.where(inside, F.pad(v, (1, 1, 1, 1)), self.pad_value).unsqueeze(1)  # exact, no host read

    def _pass(self, r, v, inside, stay, fixed):
        """One pass: (Q, V) from V (``fixed``: the fixed kernel's (Q_R, targets, rest) or None)."""
        vp = self._padded(v, inside)
        if fixed is not None:
            q_r, targets, rest = fixed
            q = q_r + self._fixed_v_term(vp, targets, rest)
        else:
            q = self.q(torch.cat((r, vp), 1))
        q_max = q if stay is None else q.masked_fill(stay, float("-inf"))
        return q, (channel_max(q_max) if fixed is not None else q_max.max(1).values)

    def _learned_passes(self, r, v, inside, stay, tol, cap, free):
        """The learned kernel's passes: ``k + 1``, or with ``tol`` until V converges (at most ``cap + 1``)."""
        if tol is None:
            for _ in range(self.k + 1):  # a first pass (what R alone gives: V is pad_value), then k iterations
                q, v = self._pass(r, v, inside, stay, None)
            return q, v
        k = cap
        for t in range(cap + 1):
            prev = v
            q, v = self._pass(r, v, inside, stay, None)
            if t > 0 and _changed(v, prev, free) <= tol:
                k = t
                break
        self.passes_used.append(k)
        return q, v

    def forward(self, grid: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
        """Action values [..., A] at ``position`` ((x, y) [..., 2]) on ``grid`` [..., 3, H, W]."""
        lead, x, pos = _flatten(grid, position, "VINQNet")
        if self.kernel == "fixed" and self.tol is None:
            return self.head(self._fixed_q_at(x, pos)).reshape(*lead, -1)
        q, _ = self.plan(x)
        return self.head(_at(q, pos)).reshape(*lead, -1)

    @torch.no_grad()
    def set_planner_weights(self, corner_cutting: bool = False, reward="octile", big: float = 1e4) -> "VINQNet":
        """Hand-set weights under which ``k`` iterations are exact value iteration (returns self).

        The reward net passes obstacles ``o`` and goal ``g`` through (ReLU of 0/1) and makes
        ``R0 = -big * o`` and ``R1 = big * g - big``. Action channel a (move (dr, dc)) is
        ``Q_a(s) = R0(s) [+ R0 of the two cells a diagonal passes, without corner cutting]
        + V(s + (dr, dc)) + r_a`` with ``r_a`` the reward's straight or diagonal term (minus
        the move's cost); the last channel is ``R1``: 0 at the goal, ``-big`` elsewhere.
        Off the map V is ``-big``. So V stays 0 at the goal, ``V_k(s)`` is minus the
        cheapest path of at most ``k`` moves to the goal (``-big`` or below where none is),
        and the head reads the action channels: ``action_value[a] = r_a + V_{k-1}(s + d_a)``
        for a legal move, ``-big`` or below for a bump. (``V_0``, after the first pass, is 0
        at the goal and ``-big`` elsewhere.)

        Needs ``hidden >= 3``, ``r_channels == 2``, ``q_channels == n_actions + 1``.
        """
        A = self.head.out_features
        conv1, conv2 = self.reward[0], self.reward[2]
        if conv1.out_channels < 3 or conv2.out_channels != 2 or self.q.out_channels != A + 1:
            raise ValueError(f"set_planner_weights needs hidden >= 3, r_channels == 2 and q_channels == n_actions + 1 "
                             f"= {A + 1}; got {conv1.out_channels}, {conv2.out_channels}, {self.q.out_channels}")
        cfg = RewardConfig.preset(reward)
        for p in self.parameters():
            p.zero_()
        for c in range(3):
            conv1.weight[c, c, 1, 1] = 1.0
        conv2.weight[0, 0, 0, 0] = -big
        conv2.weight[1, 1, 0, 0] = big
        conv2.bias[1] = -big
        dr, dc = action_deltas(A)
        for a in range(A):
            r, c = int(dr[a]), int(dc[a])
            w = self.q.weight[a]
            w[2, 1 + r, 1 + c] = 1.0  # V of the target cell
            w[0, 1, 1] = 1.0  # no move out of an obstacle
            if r != 0 and c != 0 and not corner_cutting:
                w[0, 1 + r, 1] = 1.0
                w[0, 1, 1 + c] = 1.0
            self.q.bias[a] = cfg.diagonal if (r != 0 and c != 0) else cfg.straight
        self.q.weight[A, 1, 1, 1] = 1.0  # the terminal channel: R1
        self.head.weight[:, :A] = torch.eye(A)
        self.pad_value.fill_(-big)
        return self


class ConvQ(TensorDictModule):
    """``(map, position) -> action_value`` through a :class:`ConvQNet`.

    Args:
        n_actions, channels: see :class:`ConvQNet`.
        in_keys, out_keys: for the roles ``("map", "position")`` and ``("action_value",)``.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"map": torch.zeros(4, 3, 6, 6), "position": torch.zeros(4, 2, dtype=torch.long)}, [4])
        >>> ConvQ(8, channels=(4,))(td)["action_value"].shape
        torch.Size([4, 8])
    """

    def __init__(self, n_actions: int = 8, channels: Sequence[int] = (32, 32, 32), in_keys=None, out_keys=None):
        super().__init__(ConvQNet(n_actions, channels),
                         in_keys=resolve_keys(("map", "position"), in_keys, "ConvQ in_keys"),
                         out_keys=resolve_keys(("action_value",), out_keys, "ConvQ out_keys"))

    @property
    def config(self) -> dict:
        """The constructor keywords of the network (``n_actions``, ``channels``)."""
        return dict(self.module.config)


class VINQ(TensorDictModule):
    """``(map, position) -> action_value`` through a :class:`VINQNet`.

    Args:
        n_actions, k, hidden, r_channels, q_channels, pad_value, init, boundary, terminal, kernel, discount: see
            :class:`VINQNet`.
        in_keys, out_keys: for the roles ``("map", "position")`` and ``("action_value",)``.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"map": torch.zeros(1, 3, 4, 4), "position": torch.zeros(1, 2, dtype=torch.long)}, [1])
        >>> VINQ(8, k=5)(td)["action_value"].shape
        torch.Size([1, 8])
    """

    def __init__(self, n_actions: int = 8, k: int = 20, hidden: int = 16, r_channels: int = 2,
                 q_channels: int | None = None, pad_value: float = -10.0, init: str = "default",
                 boundary: str = "pad", terminal: str = "learned", kernel: str = "learned", discount: float = 1.0,
                 in_keys=None, out_keys=None):
        super().__init__(VINQNet(n_actions, k, hidden, r_channels, q_channels, pad_value, init, boundary, terminal,
                                 kernel, discount),
                         in_keys=resolve_keys(("map", "position"), in_keys, "VINQ in_keys"),
                         out_keys=resolve_keys(("action_value",), out_keys, "VINQ out_keys"))

    @property
    def config(self) -> dict:
        """The constructor keywords of the network."""
        return dict(self.module.config)

    def with_k(self, k: int) -> "VINQ":
        """Plan with ``k`` value-iteration passes from now on (returns self; the weights stay).

        Every pass shares the same weights, so a net trained with one ``k`` runs with
        another: at least the longest path in moves of the maps it plans on (a VIN trained
        on 8x8 maps with ``k = 16`` needs about 32 on 16x16 ones, ``evaluate --vin-k``).

        Example:
            >>> VINQ(8, k=16).with_k(32).config["k"]
            32
        """
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(f"VINQ.with_k: k must be an int >= 1, got {k!r}")
        self.module.k = k
        self.module.config["k"] = k
        self.module.tol = None
        return self

    def until_converged(self, tol: float = 1e-3, max_k: int | None = None) -> "VINQ":
        """Plan with as many passes as the values need from now on (returns self; the weights stay).

        Each plan iterates until one iteration changes V by at most ``tol`` on the free cells of
        every map of the batch (one rule over the batch: every map runs as long as the slowest),
        or ``max_k`` iterations (default ``4 * (H + W)`` of the map planned on): what a net
        trained with a small ``k`` needs to plan as far as a large map's paths. The iterations
        each plan took are appended to ``module.passes_used``. :meth:`with_k` goes back to a
        fixed ``k``. For evaluation: training keeps its fixed ``k`` (a fixed kernel's converged
        passes carry no gradient).

        Example:
            >>> from tensordict import TensorDict
            >>> grid = torch.zeros(1, 3, 1, 9); grid[0, 1, 0, 8] = 1.0          # a 9-cell corridor, goal at x = 8
            >>> td = TensorDict({"map": grid, "position": torch.tensor([[0, 0]])}, [1])
            >>> net = VINQ.planner(8, k=4).until_converged(tol=0.0)           # 4 passes see 4 cells: too few
            >>> int(net(td)["action_value"].argmax()), net.module.passes_used   # east; the 9th changes nothing
            (0, [9])
        """
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not tol >= 0:
            raise ValueError(f"VINQ.until_converged: tol must be a number >= 0, got {tol!r}")
        if max_k is not None and (isinstance(max_k, bool) or not isinstance(max_k, int) or max_k < 1):
            raise ValueError(f"VINQ.until_converged: max_k must be an int >= 1 or None, got {max_k!r}")
        self.module.tol, self.module.max_k = float(tol), max_k
        self.module.passes_used = []
        return self

    def legal_moves(self, on: bool = True, corner_cutting: bool = False) -> "VINQ":
        """Take V's max over the legal moves only in the value iterations from now on (returns self; a fixed kernel).

        A trained VIN's max runs over every move, a move into a blocked cell included: the walls' values,
        which training never pins down (a move into them is never taken), then put a floor under V, and a goal
        whose value sinks below it is lost. Here a move into a blocked cell (or, without ``corner_cutting``,
        through a blocked corner) is left out of the iterations' max, as in value iteration over the env's
        moves; the plan's last pass, which the head reads, is the trained one. For evaluation (``evaluate
        --vin-legal``); ``on=False`` goes back.

        Example:
            >>> from tensordict import TensorDict
            >>> grid = torch.zeros(1, 3, 1, 9); grid[0, 1, 0, 8] = 1.0          # a 9-cell corridor, goal at x = 8
            >>> td = TensorDict({"map": grid, "position": torch.tensor([[0, 0]])}, [1])
            >>> net = VINQ.planner(8, k=12, kernel="fixed").legal_moves()
            >>> int(net(td)["action_value"].argmax()), net.module.legal
            (0, False)
        """
        if self.module.kernel != "fixed":
            raise ValueError("VINQ.legal_moves: needs a fixed kernel (kernel='fixed'): its passes are value "
                             "iteration's moves")
        self.module.legal = bool(corner_cutting) if on else None
        return self

    @classmethod
    def planner(cls, n_actions: int = 8, k: int = 64, *, corner_cutting: bool = False, reward="octile",
                big: float = 1e4, **kwargs) -> "VINQ":
        """A VIN with hand-set weights: exact value iteration of the env's costs (``k`` moves deep).

        Greedy on its ``action_value`` is a shortest-path policy wherever the goal is at
        most ``k`` moves away (see :meth:`VINQNet.set_planner_weights`); a baseline
        and a check of the evaluation. ``reward``: the env's (its straight and diagonal
        terms are the costs); ``corner_cutting``: the env's rule.

        Example:
            >>> from tensordict import TensorDict
            >>> grid = torch.zeros(1, 3, 3, 3); grid[0, 1, 2, 2] = 1.0      # goal at (2, 2)
            >>> td = TensorDict({"map": grid, "position": torch.tensor([[0, 0]])}, [1])
            >>> int(VINQ.planner(8, k=4)(td)["action_value"].argmax())   # south-east
            7
        """
        m = cls(n_actions, k, hidden=3, r_channels=2, q_channels=n_actions + 1, pad_value=-big, **kwargs)
        m.module.set_planner_weights(corner_cutting, reward, big)
        return m

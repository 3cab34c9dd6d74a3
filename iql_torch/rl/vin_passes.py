"""The fixed-kernel VIN's value-iteration passes without materialising Q in every pass: :func:`fixed_passes`.

With ``kernel="fixed"`` (:class:`~iql_torch.rl.VINQNet`) a pass is
``V'(s) = max_c (Q_R[c](s) + discount * V(s + d_c))``: the reward part ``Q_R`` is the same in
every pass, action channel ``c`` reads V one move away, the channels past the actions read no V.
Here each pass writes its candidates into one preallocated buffer and reduces it with the same
``max`` over the channels (the same values bit for bit, the same arg-max on ties: the lowest
channel), keeping only the arg-max (as a float rank: ``max((candidate == max) * (C - c))``). The
backward routes the gradient through it: to ``Q_R`` at the winning channel and, times
``discount``, to V at the winning move's target cell (dense: a mask per pass, a shifted add per
move) instead of the backward of a pass's channels. :func:`conv1x1` is the reward net's 1x1
layer with its backward as matrix products.

Example:
    >>> import torch
    >>> q_r = torch.tensor([[[[0.0, 0.0, 5.0]], [[0.0, 0.0, 0.0]]]], requires_grad=True)  # west, east; 1x3
    >>> v = fixed_passes(q_r, 2, [(1, 0), (1, 2)], 1.0, "pad", torch.tensor(-1.0))
    >>> v.tolist()
    [[[-1.0, 4.0, 4.0]]]
    >>> v.sum().backward(); q_r.grad.tolist()     # pass 2 picks west, east, west; pass 1 west everywhere
    [[[[1.0, 1.0, 2.0]], [[0.0, 1.0, 0.0]]]]
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = ["fixed_passes", "converged_passes", "channel_max", "conv1x1"]


def _ranks(buf: torch.Tensor, dim: int) -> torch.Tensor:
    """float ``C - c`` for each channel ``c`` of ``buf`` along ``dim``, shaped to broadcast against it."""
    C = buf.shape[dim]
    shape = [1] * buf.dim()
    shape[dim] = C
    return torch.arange(C, 0, -1, dtype=buf.dtype, device=buf.device).view(shape)


def _first_rank(buf: torch.Tensor, v: torch.Tensor, dim: int, out: torch.Tensor, ranks: torch.Tensor,
                scratch: torch.Tensor) -> torch.Tensor:
    """``C - c`` (float, into ``out``) for the first channel ``c`` (dim ``dim``) of ``buf`` at its max ``v`` (no NaN).

    The max over the channels of ``(buf == v) * ranks`` (``ranks``: :func:`_ranks`; ``scratch``: a buffer like
    ``buf``): three passes over ``buf``, no index arithmetic."""
    torch.eq(buf, v.unsqueeze(dim), out=scratch)
    scratch.mul_(ranks)
    return torch.amax(scratch, dim, out=out)


def _first_index(buf: torch.Tensor, v: torch.Tensor, dim: int, out: torch.Tensor | None = None) -> torch.Tensor:
    """int64: the first channel (dim ``dim``) of ``buf`` at its max ``v`` (no NaN), by :func:`_first_rank`."""
    rank = _first_rank(buf, v, dim, v.new_empty(v.shape), _ranks(buf, dim), torch.empty_like(buf))
    first = torch.rsub(rank, buf.shape[dim])
    return first.long() if out is None else out.copy_(first)


def _first_max(buf: torch.Tensor, v: torch.Tensor, idx: torch.Tensor | None, dim: int) -> None:
    """``v, idx = buf.max(dim)`` (the first best channel) for ``buf`` without NaN, into ``v`` and ``idx``.

    Faster on the CPU than ``max`` with indices: ``amax``, then :func:`_first_index` if ``idx``
    is given, or to read a zero back (``amax`` may return either zero of a tie of 0.0 and -0.0,
    ``max`` the first)."""
    torch.amax(buf, dim, out=v)
    zero = not bool(v.all())
    if idx is None and not zero:
        return
    first = _first_index(buf, v, dim, idx)
    if zero:
        torch.gather(buf, dim, first.unsqueeze(dim), out=v.unsqueeze(dim))


class _FirstMax(torch.autograd.Function):
    """``q.max(1).values`` on the CPU (see :func:`_first_max`); the index is found in the backward, if one runs."""

    @staticmethod
    def forward(ctx, q):
        v = q.new_empty(q.shape[0], *q.shape[2:])
        _first_max(q, v, None, 1)
        ctx.save_for_backward(q, v)
        return v

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g):
        q, v = ctx.saved_tensors
        return torch.zeros_like(q).scatter_(1, _first_index(q, v, 1).unsqueeze(1), g.unsqueeze(1))


def channel_max(q: torch.Tensor) -> torch.Tensor:
    """``q.max(1).values`` ([N, C, H, W] -> [N, H, W]), the same values and gradient, cheaper on the CPU.

    Example:
        >>> channel_max(torch.tensor([[[[1.0]], [[3.0]], [[3.0]]]])).tolist()
        [[[3.0]]]
    """
    if q.device.type != "cpu" or not q.numel() or bool(q.amax().isnan()):  # (amax carries a NaN)
        return q.max(1).values
    if torch.is_grad_enabled() and q.requires_grad:
        return _FirstMax.apply(q)
    v = q.new_empty(q.shape[0], *q.shape[2:])
    _first_max(q, v, None, 1)
    return v


class _Conv1x1(torch.autograd.Function):
    """``F.conv2d(x, w, b)`` for a 1x1 ``w`` (the same values), its backward as matrix products: on the CPU many
    times cheaper than the convolution's backward for the VIN's few channels over many small maps."""

    @staticmethod
    def forward(ctx, x, w, b):
        ctx.save_for_backward(x, w)
        ctx.has_bias = b is not None
        return F.conv2d(x, w, b)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g):
        x, w = ctx.saved_tensors
        (N, ci, H, W), co = x.shape, w.shape[0]
        gv = g.reshape(N, co, H * W)
        gx = torch.matmul(w.reshape(co, ci).t(), gv).view(N, ci, H, W) if ctx.needs_input_grad[0] else None
        gw = None
        if ctx.needs_input_grad[1]:
            gw = torch.bmm(gv, x.reshape(N, ci, H * W).transpose(1, 2)).sum(0).view_as(w)
        gb = g.sum((0, 2, 3)) if ctx.has_bias and ctx.needs_input_grad[2] else None
        return gx, gw, gb


def conv1x1(x: torch.Tensor, conv: torch.nn.Conv2d) -> torch.Tensor:
    """``conv(x)`` for a 1x1, stride-1, unpadded ``conv`` (the same values bit for bit), with a cheaper backward.

    Example:
        >>> c = torch.nn.Conv2d(4, 2, 1)
        >>> x = torch.randn(3, 4, 5, 5, requires_grad=True)
        >>> torch.equal(conv1x1(x, c), c(x))
        True
    """
    if torch.is_grad_enabled() and x.device.type == "cpu":
        return _Conv1x1.apply(x, conv.weight, conv.bias)
    return conv(x)


def _run(q_r, off_goal, passes, targets, discount, boundary, pad_value, keep, tol=None, free=None):
    """The passes' forward: V [N, H, W] after ``passes`` passes from ``pad_value``; each pass's arg-max if ``keep``
    ([passes, H, W, N]: the passes run with the batch last, where the shifted reads are contiguous; float
    ``C - c`` for channel ``c`` where every candidate is finite or +inf, else int64 ``c``) and its encoding
    ([C, 1, 1, 1]: what channel c's entries read). With ``tol``: stop after the first pass (from the second on)
    that changes V by at most ``tol`` on the cells of ``free`` (bool [N, H, W]); the last value is the number of
    passes run."""
    N, C, H, W = q_r.shape
    n_act = len(targets)
    qa = q_r.permute(1, 2, 3, 0).contiguous()  # [C, H, W, N]
    buf = q_r.new_empty(C, H, W, N)
    if C > n_act:  # the channels past the moves read no V: the same in every pass (+ 0.0: what a pass adds them)
        torch.add(qa[n_act:], 0.0, out=buf[n_act:])
        if off_goal is not None:
            buf[n_act:].masked_fill_(off_goal.permute(1, 2, 3, 0), float("-inf"))
    vp = q_r.new_empty(H + 2, W + 2, N)
    vp.copy_(pad_value.expand_as(vp))  # V before the first pass, and off the map with "pad"
    vd = torch.empty_like(vp)
    v = vp[1:-1, 1:-1]  # each pass's V written straight into the padded one
    # finite Q_R and pad (the channels past the moves may be -inf off the goal) keep every candidate finite: no NaN
    # (a sum that overflows only sends the passes to the plain max: the same values)
    fast = q_r.device.type == "cpu" and q_r.numel() > 0 and math.isfinite(float(qa.sum())) and \
        math.isfinite(float(pad_value))
    ranks = _ranks(buf, 0)
    idx = q_r.new_empty(passes if keep else 0, H, W, N, dtype=q_r.dtype if fast else torch.int64)
    first = None if fast or keep else torch.empty(H, W, N, dtype=torch.int64, device=q_r.device)
    scratch = torch.empty_like(buf) if fast and keep else None
    if tol is not None:
        prev, free = torch.empty_like(v), free.permute(1, 2, 0)
    done = passes
    # the views every pass reads and writes, made once: each move's candidates, and with "frame" the replicate
    # padding (rows, then columns: the corners too)
    moves = [(qa[c], vd[i:i + H, j:j + W], buf[c]) for c, (i, j) in enumerate(targets)]
    ring = [(vp[0], vp[1]), (vp[-1], vp[-2]), (vp[:, 0], vp[:, 1]), (vp[:, -1], vp[:, -2])] \
        if boundary == "frame" else []
    for t in range(passes):
        if tol is not None:
            prev.copy_(v)
        torch.mul(vp, discount, out=vd)
        for q_c, v_c, out in moves:
            torch.add(q_c, v_c, out=out)
        if not fast:
            torch.max(buf, 0, out=(v, idx[t] if keep else first))
        elif keep:
            torch.amax(buf, 0, out=v)
            _first_rank(buf, v, 0, idx[t], ranks, scratch)
            if not bool(v.all()):  # amax may give either zero of a tie of 0.0 and -0.0, max the first
                torch.gather(buf, 0, torch.rsub(idx[t], C).long().unsqueeze(0), out=v.unsqueeze(0))
        else:
            _first_max(buf, v, None, 0)
        for edge, inner in ring:
            edge.copy_(inner)
        if tol is not None and t > 0 and _changed(v, prev, free) <= tol:
            done = t + 1
            break
    code = ranks if fast else torch.arange(C, device=q_r.device).view(C, 1, 1, 1)
    return v.permute(2, 0, 1).contiguous(), ((idx, code) if keep else None), done


def _changed(v: torch.Tensor, prev: torch.Tensor, free: torch.Tensor) -> float:
    """max |v - prev| over the cells of ``free`` (0 where there are none; inf where a change is not a number)."""
    d = torch.where(free, (v.detach() - prev.detach()).abs(), 0.0)
    m = float(d.amax()) if d.numel() else 0.0
    return math.inf if math.isnan(m) else m


class _FixedPasses(torch.autograd.Function):
    """:func:`fixed_passes` with its backward through the kept arg-max of every pass."""

    @staticmethod
    def forward(ctx, q_r, off_goal, passes, targets, discount, boundary, pad_value):
        v, (idx, code), _ = _run(q_r, off_goal, passes, targets, discount, boundary, pad_value, True)
        ctx.idx, ctx.code, ctx.targets, ctx.discount, ctx.boundary = idx, code, targets, discount, boundary
        ctx.C = q_r.shape[1]
        return v

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_v):
        # dense, pass by pass from the last: won[c] = the gradient where channel c won (0 elsewhere) goes to Q_R[c]
        # and, times the discount, to V at the move's target cell (a shifted add per move)
        idx, code, targets, d = ctx.idx, ctx.code, ctx.targets, ctx.discount
        P, H, W, N = idx.shape
        g_q = g_v.new_zeros(ctx.C, H, W, N)
        won = torch.empty_like(g_q)
        gp = g_v.new_empty(H + 2, W + 2, N)
        g = g_v.permute(1, 2, 0)
        moves = [(gp[i:i + H, j:j + W], won[c]) for c, (i, j) in enumerate(targets)]  # (the views, made once)
        # replicate padding's backward: the ring folds onto the edge cells
        ring = [(gp[1], gp[0]), (gp[-2], gp[-1]), (gp[:, 1], gp[:, 0]), (gp[:, -2], gp[:, -1])] \
            if ctx.boundary == "frame" else []
        for t in range(P - 1, -1, -1):
            torch.eq(idx[t], code, out=won)
            won.mul_(g)
            g_q += won
            if t == 0:  # the first pass reads the constant pad_value
                break
            gp.zero_()
            for into, w_c in moves:
                into.add_(w_c, alpha=d)
            for edge, ring_c in ring:
                edge += ring_c
            g = gp[1:-1, 1:-1]
        return g_q.permute(3, 0, 1, 2).contiguous(), None, None, None, None, None, None


def fixed_passes(q_r: torch.Tensor, passes: int, targets, discount: float, boundary: str, pad_value: torch.Tensor,
                 off_goal: torch.Tensor | None = None) -> torch.Tensor:
    """V [N, H, W] after ``passes`` fixed-kernel passes from V = ``pad_value`` (see the module docstring).

    ``q_r`` [N, C, H, W]: the reward part of each channel, first the moves' (``targets``: each move's (row,
    column) in a 3x3 window), then the channels past the moves (they read no V); ``off_goal``: None or bool
    [N, 1, H, W], where the channels past the moves are kept out of the max (-inf); ``boundary``: what V reads
    off the map, ``"pad"`` (``pad_value``) or ``"frame"`` (the edge's own values). Differentiable in ``q_r``.

    Example:
        >>> fixed_passes(torch.zeros(1, 1, 2, 2), 3, [(1, 2)], 0.5, "frame", torch.tensor(-8.0)).tolist()
        [[[-1.0, -1.0], [-1.0, -1.0]]]
    """
    if torch.is_grad_enabled() and q_r.requires_grad:
        return _FixedPasses.apply(q_r, off_goal, passes, list(targets), float(discount), boundary, pad_value)
    return _run(q_r, off_goal, passes, list(targets), float(discount), boundary, pad_value, False)[0]


@torch.no_grad()
def converged_passes(q_r: torch.Tensor, max_passes: int, targets, discount: float, boundary: str,
                     pad_value: torch.Tensor, tol: float, free: torch.Tensor,
                     off_goal: torch.Tensor | None = None) -> tuple[torch.Tensor, int]:
    """(V [N, H, W], passes): :func:`fixed_passes` until a pass changes V by at most ``tol`` on the cells of
    ``free`` (bool [N, H, W], over the whole batch: every map's cells), or ``max_passes`` passes. No gradient.

    Inf-minus-inf (a cell at -inf twice) reads as a change that never meets ``tol``.

    Example:
        >>> q = torch.full((1, 3, 1, 6), -1.0)                        # west, east on a 1x6 row: -1 a move; stay
        >>> q[:, 2] = 0.0; off_goal = torch.ones(1, 1, 1, 6, dtype=torch.bool); off_goal[..., 5] = False  # goal x = 5
        >>> free = torch.ones(1, 1, 6, dtype=torch.bool)
        >>> v, n = converged_passes(q, 50, [(1, 0), (1, 2)], 1.0, "frame", torch.tensor(-20.0), 0.0, free, off_goal)
        >>> n, v.tolist()                                   # 6 passes bring the goal's news to x = 0, a 7th changes nothing
        (7, [[[-5.0, -4.0, -3.0, -2.0, -1.0, 0.0]]])
    """
    v, _, n = _run(q_r, off_goal, max_passes, list(targets), float(discount), boundary, pad_value, False, float(tol),
                   free)
    return v, n

"""The fixed-kernel VIN's value-iteration passes without materialising Q in every pass: :func:`fixed_passes`.

With ``kernel="fixed"`` (:class:`~iql_torch.rl.VINQNet`) a pass is
``V'(s) = max_c (Q_R[c](s) + discount * V(s + d_c))``: the reward part ``Q_R`` is the same in
every pass, action channel ``c`` reads V one move away, the channels past the actions read no V.
Here each pass writes its candidates into one preallocated buffer and reduces it with the same
``max`` over the channels (the same values bit for bit, the same arg-max on ties: the lowest
channel), keeping only the arg-max. The backward routes the gradient through it: to ``Q_R`` at
the winning channel and, times ``discount``, to V at the winning move's target cell, two
scatters over the map per pass instead of the backward of a pass's channels.

Example:
    >>> import torch
    >>> q_r = torch.tensor([[[[0.0, 0.0, 5.0]], [[0.0, 0.0, 0.0]]]], requires_grad=True)  # west, east; 1x3
    >>> v = fixed_passes(q_r, None, 2, [(1, 0), (1, 2)], 1.0, "pad", torch.tensor(-1.0))
    >>> v.tolist()
    [[[-1.0, 4.0, 4.0]]]
    >>> v.sum().backward(); q_r.grad.tolist()     # pass 2 picks west, east, west; pass 1 west everywhere
    [[[[1.0, 1.0, 2.0]], [[0.0, 1.0, 0.0]]]]
"""

from __future__ import annotations

import math

import torch

__all__ = ["fixed_passes", "converged_passes", "channel_max"]


def _first_index(buf: torch.Tensor, v: torch.Tensor, dim: int, out: torch.Tensor | None = None) -> torch.Tensor:
    """int64: the first channel (dim ``dim``) of ``buf`` at its max ``v`` (no NaN): the run of channels below it.

    (The comparison written as 0/1 floats: on the CPU about three times faster than into bools.)"""
    C = buf.shape[dim]
    below = torch.lt(buf, v.unsqueeze(dim), out=torch.empty_like(buf))
    if C == 1:
        return torch.zeros(v.shape, dtype=torch.int64, device=v.device) if out is None else out.zero_()
    run, count = below.select(dim, 0), below.select(dim, C - 1)  # (the last channel's own test is not needed)
    count.copy_(run)
    for c in range(1, C - 1):
        run *= below.select(dim, c)
        count += run
    return count.long() if out is None else out.copy_(count)


def _first_max(buf: torch.Tensor, v: torch.Tensor, idx: torch.Tensor | None, dim: int) -> None:
    """``v, idx = buf.max(dim)`` (the first best channel) for ``buf`` without NaN, into ``v`` and ``idx``.

    Faster on the CPU than ``max`` with indices: ``amax``, then :func:`_first_index` if ``idx``
    is given, or to read a zero back (``amax`` may return either zero of a tie of 0.0 and -0.0,
    ``max`` the first)."""
    torch.amax(buf, dim, out=v)
    zero = bool(v.abs().amin() == 0)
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


def _run(q_act, q_rest, passes, targets, discount, boundary, pad_value, keep, tol=None, free=None):
    """The passes' forward: V [N, H, W] after ``passes`` passes from ``pad_value``; the arg-max of each if ``keep``
    (int64 [passes, H, W, N]: the passes run with the batch last, where the shifted reads are contiguous).
    With ``tol``: stop after the first pass (from the second on) that changes V by at most ``tol`` on the cells of
    ``free`` (bool [N, H, W]); the third value is the number of passes run."""
    N, n_act, H, W = q_act.shape
    C = n_act + (0 if q_rest is None else q_rest.shape[1])
    qa = q_act.permute(1, 2, 3, 0).contiguous()  # [A, H, W, N]
    buf = q_act.new_empty(C, H, W, N)
    if q_rest is not None:  # the channels past the moves read no V: the same in every pass
        buf[n_act:] = q_rest.permute(1, 2, 3, 0)
    vp = q_act.new_empty(H + 2, W + 2, N)
    vp.copy_(pad_value.expand_as(vp))  # V before the first pass, and off the map with "pad"
    vd = torch.empty_like(vp)
    v = vp[1:-1, 1:-1]  # each pass's V written straight into the padded one
    # finite Q_R and pad (the channels past the moves may be -inf) keep every candidate finite or +inf: no NaN
    fast = q_act.device.type == "cpu" and q_act.numel() > 0
    if fast:  # (aminmax and amax carry a NaN)
        ends = torch.stack((*torch.aminmax(qa), pad_value.to(q_act.dtype).reshape(())))
        fast = bool(torch.isfinite(ends).all()) and (q_rest is None or not bool(q_rest.amax().isnan()))
    idx = torch.empty(passes if keep else int(not fast), H, W, N, dtype=torch.int64, device=q_act.device)
    if tol is not None:
        prev, free = torch.empty_like(v), free.permute(1, 2, 0)
    done = passes
    for t in range(passes):
        if tol is not None:
            prev.copy_(v)
        torch.mul(vp, discount, out=vd)
        for c, (i, j) in enumerate(targets):
            torch.add(qa[c], vd[i:i + H, j:j + W], out=buf[c])
        if fast:
            _first_max(buf, v, idx[t] if keep else None, 0)
        else:
            torch.max(buf, 0, out=(v, idx[t if keep else 0]))
        if boundary == "frame":  # replicate padding (rows, then columns: the corners too)
            vp[0], vp[-1] = vp[1], vp[-2]
            vp[:, 0], vp[:, -1] = vp[:, 1], vp[:, -2]
        if tol is not None and t > 0 and _changed(v, prev, free) <= tol:
            done = t + 1
            break
    return v.permute(2, 0, 1).contiguous(), (idx if keep else None), done


def _changed(v: torch.Tensor, prev: torch.Tensor, free: torch.Tensor) -> float:
    """max |v - prev| over the cells of ``free`` (0 where there are none; inf where a change is not a number)."""
    d = torch.where(free, (v.detach() - prev.detach()).abs(), 0.0)
    m = float(d.amax()) if d.numel() else 0.0
    return math.inf if math.isnan(m) else m


class _FixedPasses(torch.autograd.Function):
    """:func:`fixed_passes` with its backward through the kept arg-max of every pass."""

    @staticmethod
    def forward(ctx, q_act, q_rest, passes, targets, discount, boundary, pad_value):
        v, idx, _ = _run(q_act, q_rest, passes, targets, discount, boundary, pad_value, True)
        ctx.idx, ctx.targets, ctx.discount, ctx.boundary = idx, targets, discount, boundary
        ctx.n_rest = 0 if q_rest is None else q_rest.shape[1]
        return v

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_v):
        idx, targets, d = ctx.idx, ctx.targets, ctx.discount
        P, H, W, N = idx.shape
        n_act, L, Wp, dev = len(targets), H * W * N, W + 2, idx.device
        C, dummy = n_act + ctx.n_rest, (H + 2) * Wp * N  # a channel past the moves sends V's gradient nowhere
        # into[c, (h, w, n)]: where channel c reads V in the padded [H + 2, W + 2, N] (the dummy past the moves)
        cell = (torch.arange(H, device=dev).view(H, 1) * Wp + torch.arange(W, device=dev)).view(1, H, W, 1)
        shift = torch.tensor([i * Wp + j for i, j in targets], device=dev).view(n_act, 1, 1, 1)
        into = torch.full((C, H, W, N), dummy, dtype=torch.int64, device=dev)
        into[:n_act] = (cell + shift) * N + torch.arange(N, device=dev)
        into = into.view(C, L)
        g_q = g_v.new_zeros(C, L)
        g_vp = g_v.new_empty(dummy + 1)
        g = g_v.permute(1, 2, 0).reshape(1, L)
        for t in range(P - 1, -1, -1):
            won = idx[t].view(1, L)
            g_q.scatter_add_(0, won, g)
            if t == 0:  # the first pass reads the constant pad_value
                break
            g_vp.zero_()
            g_vp.scatter_add_(0, torch.gather(into, 0, won).view(L), g.view(L) * d)
            gp = g_vp[:dummy].view(H + 2, Wp, N)
            if ctx.boundary == "frame":  # replicate padding's backward: the ring folds onto the edge cells
                gp[1] += gp[0]
                gp[-2] += gp[-1]
                gp[:, 1] += gp[:, 0]
                gp[:, -2] += gp[:, -1]
            g = gp[1:-1, 1:-1].reshape(1, L)
        g_q = g_q.view(C, H, W, N).permute(3, 0, 1, 2)
        return g_q[:, :n_act], (g_q[:, n_act:] if ctx.n_rest else None), None, None, None, None, None


def fixed_passes(q_act: torch.Tensor, q_rest: torch.Tensor | None, passes: int, targets, discount: float,
                 boundary: str, pad_value: torch.Tensor) -> torch.Tensor:
    """V [N, H, W] after ``passes`` fixed-kernel passes from V = ``pad_value`` (see the module docstring).

    ``q_act`` [N, A, H, W]: the reward part of each move's channel; ``q_rest`` [N, C - A, H, W] or None:
    the channels past the moves as they enter the max (-inf where they may not); ``targets``: each move's
    (row, column) in a 3x3 window; ``boundary``: what V reads off the map, ``"pad"`` (``pad_value``) or
    ``"frame"`` (the edge's own values). Differentiable in ``q_act`` and ``q_rest``.

    Example:
        >>> fixed_passes(torch.zeros(1, 1, 2, 2), None, 3, [(1, 2)], 0.5, "frame", torch.tensor(-8.0)).tolist()
        [[[-1.0, -1.0], [-1.0, -1.0]]]
    """
    if torch.is_grad_enabled() and (q_act.requires_grad or (q_rest is not None and q_rest.requires_grad)):
        return _FixedPasses.apply(q_act, q_rest, passes, list(targets), float(discount), boundary, pad_value)
    return _run(q_act, q_rest, passes, list(targets), float(discount), boundary, pad_value, False)[0]


@torch.no_grad()
def converged_passes(q_act: torch.Tensor, q_rest: torch.Tensor | None, max_passes: int, targets, discount: float,
                     boundary: str, pad_value: torch.Tensor, tol: float,
                     free: torch.Tensor) -> tuple[torch.Tensor, int]:
    """(V [N, H, W], passes): :func:`fixed_passes` until a pass changes V by at most ``tol`` on the cells of
    ``free`` (bool [N, H, W], over the whole batch: every map's cells), or ``max_passes`` passes. No gradient.

    Inf-minus-inf (a cell at -inf twice) reads as a change that never meets ``tol``.

    Example:
        >>> q = torch.full((1, 2, 1, 6), -1.0)                        # west, east on a 1x6 row: -1 a move
        >>> stay = torch.full((1, 1, 1, 6), -torch.inf); stay[..., 5] = 0.0   # the goal at x = 5
        >>> free = torch.ones(1, 1, 6, dtype=torch.bool)
        >>> v, n = converged_passes(q, stay, 50, [(1, 0), (1, 2)], 1.0, "frame", torch.tensor(-20.0), 0.0, free)
        >>> n, v.tolist()                                   # 6 passes bring the goal's news to x = 0, a 7th changes nothing
        (7, [[[-5.0, -4.0, -3.0, -2.0, -1.0, 0.0]]])
    """
    v, _, n = _run(q_act, q_rest, max_passes, list(targets), float(discount), boundary, pad_value, False, float(tol),
                   free)
    return v, n

"""Watkins Q(lambda) with replacing traces, batched over envs, as pure functions on a ring buffer.

docs/large-maps.md defines the update (the cut at a non-greedy action, replacing traces,
the weights ``w[k] = (gamma * lambda) ** k`` of :func:`trace_weights`, the window
:func:`trace_window`). The trace of env ``b`` is the last ``L_b`` steps of its episode in a
ring buffer (:class:`Trace`): slot ``n % L_b`` holds the step with trace index ``n`` (a per-env
counter that never resets); an entry is live iff its index is at least ``start[b]`` (set at a
cut or an episode end) and it is still its state's last entry (``enter[b, state]``). One step
is O(B * L) work and no host sync.

Example:
    >>> trace_window(0.5, 100), trace_weights(0.5, 3).tolist()
    (10, [1.0, 0.5, 0.25])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["TRACE_CUTOFF", "Trace", "trace_window", "trace_weights", "trace_step"]

#: trace weights ``(gamma * lambda) ** k`` below this are dropped: the window is the smallest such k
TRACE_CUTOFF = 1e-3


def trace_window(decay: float, cap: int | None) -> int:
    """The window ``L``: the smallest ``k >= 1`` with ``decay ** k < TRACE_CUTOFF``, at most ``cap``
    (the step cap: an episode's entries are younger than it).

    Example:
        >>> trace_window(0.0, None), trace_window(0.9, None), trace_window(0.9, 20), trace_window(1.0, 7)
        (1, 66, 20, 7)
    """
    if not 0.0 <= decay <= 1.0:
        raise ValueError(f"the trace decay gamma * lambda must lie in [0, 1], got {decay}")
    if cap is not None and cap < 1:
        raise ValueError(f"the trace window's cap must be >= 1, got {cap}")
    if decay >= 1.0:
        if cap is None:
            raise ValueError("gamma * lambda = 1 never decays below TRACE_CUTOFF: the trace window needs the step cap")
        return int(cap)
    k = 1 if decay == 0.0 else max(1, math.ceil(math.log(TRACE_CUTOFF) / math.log(decay)))
    while k > 1 and decay ** (k - 1) < TRACE_CUTOFF:  # log rounding: the smallest such k exactly
        k -= 1
    while decay ** k >= TRACE_CUTOFF:
        k += 1
    return k if cap is None else min(k, int(cap))


def trace_weights(decay: float, window: int) -> torch.Tensor:
    """float32 [window]: ``decay ** k`` for ``k < window``, computed in float64 and rounded once.

    Example:
        >>> trace_weights(0.45, 3).tolist() == [1.0, torch.tensor(0.45).item(), torch.tensor(0.2025).item()]
        True
    """
    return torch.tensor([decay ** k for k in range(window)], dtype=torch.float64).to(torch.float32)


@dataclass
class Trace:
    """The traces of B envs: ring buffers of their last ``W`` steps (W: the widest window).

    Attributes:
        states, actions: int64 [B, W] the entries' state and action.
        index: int64 [B, W] the entry's trace index (-1: never written).
        enter: int64 [B, S] the trace index at which each state last entered (-1: never).
        count: int64 [B] the next trace index (steps observed so far).
        start: int64 [B] the first live index (the counter at the last cut or episode end).

    Example:
        >>> t = Trace.empty(2, 3, 5)
        >>> t.states.shape, t.enter.shape, t.index.tolist()[0]
        (torch.Size([2, 3]), torch.Size([2, 5]), [-1, -1, -1])
    """

    states: torch.Tensor
    actions: torch.Tensor
    index: torch.Tensor
    enter: torch.Tensor
    count: torch.Tensor
    start: torch.Tensor

    @classmethod
    def empty(cls, batch: int, width: int, n_cells: int, device=None) -> "Trace":
        """Empty traces for ``batch`` envs, ``width`` slots each, over ``n_cells`` states."""
        z = lambda *s: torch.zeros(*s, dtype=torch.int64, device=device)  # noqa: E731
        m = lambda *s: torch.full(s, -1, dtype=torch.int64, device=device)  # noqa: E731
        return cls(z(batch, width), z(batch, width), m(batch, width), m(batch, n_cells), z(batch), z(batch))

    def clear(self, mask: torch.Tensor) -> None:
        """Empty the traces of ``mask`` envs (an episode end), in place.

        Example:
            >>> t = Trace.empty(2, 3, 5); t.count += 4
            >>> t.clear(torch.tensor([True, False])); t.start.tolist()
            [4, 0]
        """
        self.start.copy_(torch.where(mask, self.count, self.start))


def trace_step(
    q: torch.Tensor, trace: Trace, mask: torch.Tensor, cell: torch.Tensor, action: torch.Tensor,
    greedy: torch.Tensor, step: torch.Tensor, window: torch.Tensor, weights: torch.Tensor, offset: torch.Tensor,
    end: torch.Tensor,
) -> None:
    """One real step of the ``mask`` envs' traces, after the caller's update of ``Q(s, a)``.

    Cuts the trace where ``greedy`` is False, enters ``(cell, action)`` (replacing older
    entries of ``cell``), adds ``step * w[age]`` (``step``: float32 [B], ``alpha * delta``)
    to the Q entry of every other live entry, then clears the traces where ``end`` (the
    episode ended at this step). ``window``: int64 [B] each env's ``L``; ``weights``: the
    float32 tables of all envs, flat; ``offset``: int64 [B] each env's first weight. Two
    live entries never share a Q slot (one per state); the others add ``-0.0`` (which
    leaves every float as it is) through one accumulating scatter, so they cannot collide.

    Example:
        >>> q = torch.zeros(1, 3, 1); t = Trace.empty(1, 4, 3)
        >>> w, L, off = trace_weights(0.5, 4), torch.tensor([4]), torch.tensor([0])
        >>> yes, no = torch.tensor([True]), torch.tensor([False])
        >>> for s in (0, 1, 2):
        ...     trace_step(q, t, yes, torch.tensor([s]), torch.tensor([0]), yes, torch.tensor([-1.0]), L, w, off, no)
        >>> q[0, :, 0].tolist()     # the caller's own updates are not here: entries of age 1 and 2
        [-0.75, -0.5, 0.0]
    """
    b = mask.shape[0]
    rows = torch.arange(b, device=mask.device)
    n = trace.count
    trace.start.copy_(torch.where(mask & ~greedy, n, trace.start))
    slot = n % window
    old_enter = trace.enter[rows, cell]
    trace.enter[rows, cell] = torch.where(mask, n, old_enter)
    for buf, v in ((trace.states, cell), (trace.actions, action), (trace.index, n)):
        buf[rows, slot] = torch.where(mask, v, buf[rows, slot])
    idx = trace.index
    age = n.unsqueeze(1) - idx
    live = (mask.unsqueeze(1) & (idx >= trace.start.unsqueeze(1)) & (age >= 1)
            & (trace.enter.gather(1, trace.states) == idx))
    w = weights[(offset.unsqueeze(1) + age.clamp(0, weights.numel() - 1)).clamp_max(weights.numel() - 1)]
    inc = torch.where(live, step.unsqueeze(1) * w, torch.full_like(w, -0.0))
    q.index_put_((rows.unsqueeze(1).expand_as(idx), trace.states, trace.actions), inc, accumulate=True)
    trace.count.add_(mask.to(torch.int64))
    trace.clear(mask & end)

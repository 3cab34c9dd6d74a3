"""Per-env episode bookkeeping: visit counts, path identity and the paper's stop rule.

The stop rule (Sec. III-A-2): an env has converged once the path it followed was the
same, and reached the goal, in ``repeat`` (10) consecutive episodes. A path is
identified by its length and two independent polynomial hashes of its cell sequence
(moduli 2**31 - 1 and 2**31 - 19), so two different paths are mistaken for one with
probability about 1e-18 per comparison.

Example:
    >>> import torch
    >>> h = PathHash.empty(2)
    >>> for cell in (3, 4, 5):
    ...     h.push(torch.tensor([True, True]), torch.tensor([cell, cell]))
    >>> bool(h.h1[0] == h.h1[1]) and bool(h.length[0] == 3)
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .inplace import put_

__all__ = ["PathHash", "Streak", "count_visit", "run_progress"]

_P1, _M1 = 1_000_003, 2_147_483_647
_P2, _M2 = 999_983, 2_147_483_629


@dataclass
class PathHash:
    """Rolling identity of each env's current path (int64 [B] buffers).

    Example:
        >>> a, b = PathHash.empty(1), PathHash.empty(1)
        >>> for c in (1, 2): a.push(torch.tensor([True]), torch.tensor([c]))
        >>> for c in (2, 1): b.push(torch.tensor([True]), torch.tensor([c]))
        >>> bool(a.h1 == b.h1)
        False
    """

    h1: torch.Tensor
    h2: torch.Tensor
    length: torch.Tensor

    @classmethod
    def empty(cls, batch: int, device=None) -> "PathHash":
        z = lambda: torch.zeros(batch, dtype=torch.int64, device=device)  # noqa: E731
        return cls(z(), z(), z())

    def push(self, mask: torch.Tensor, cell: torch.Tensor) -> None:
        """Append ``cell`` to the paths of the envs where ``mask`` is True (in place)."""
        c = cell.to(torch.int64) + 1
        self.h1.copy_(torch.where(mask, (self.h1 * _P1 + c) % _M1, self.h1))
        self.h2.copy_(torch.where(mask, (self.h2 * _P2 + c) % _M2, self.h2))
        self.length += mask.to(torch.int64)

    def reset(self, mask: torch.Tensor, cell: torch.Tensor) -> None:
        """Start new paths at ``cell`` for the envs where ``mask`` is True."""
        self.h1.masked_fill_(mask, 0)
        self.h2.masked_fill_(mask, 0)
        self.length.masked_fill_(mask, 0)
        self.push(mask, cell)


@dataclass
class Streak:
    """Consecutive identical successful paths per env (the stop rule's counter).

    Example:
        >>> s = Streak.empty(1)
        >>> h = PathHash.empty(1); h.push(torch.tensor([True]), torch.tensor([0]))
        >>> for _ in range(3):
        ...     _ = s.end_episode(torch.tensor([True]), h, torch.tensor([True]))
        >>> s.count.item()
        3
    """

    count: torch.Tensor
    h1: torch.Tensor
    h2: torch.Tensor
    length: torch.Tensor

    @classmethod
    def empty(cls, batch: int, device=None) -> "Streak":
        z = lambda: torch.zeros(batch, dtype=torch.int64, device=device)  # noqa: E731
        return cls(z(), z(), z(), z())

    def end_episode(self, mask: torch.Tensor, path: PathHash, reached: torch.Tensor) -> torch.Tensor:
        """Update the streak of envs whose episode ended (``mask``); returns the new count.

        A successful episode whose path equals the previous successful episode's path
        extends the streak; any other successful episode restarts it at 1; a failed
        (truncated) episode resets it to 0.
        """
        same = (path.h1 == self.h1) & (path.h2 == self.h2) & (path.length == self.length) & (self.count > 0)
        new = torch.where(reached, torch.where(same, self.count + 1, torch.ones_like(self.count)), 0)
        self.count.copy_(torch.where(mask, new, self.count))
        upd = mask & reached
        self.h1.copy_(torch.where(upd, path.h1, self.h1))
        self.h2.copy_(torch.where(upd, path.h2, self.h2))
        self.length.copy_(torch.where(upd, path.length, self.length))
        return self.count


def count_visit(visits: torch.Tensor, mask: torch.Tensor, cell: torch.Tensor,
                base: torch.Tensor | None = None) -> torch.Tensor:
    """Count a visit to ``cell`` for the envs where ``mask`` is True; returns the new count.

    ``visits`` is int [B, S], reset per episode by the caller. The returned count
    includes this visit, so a state seen for the first time returns 1. ``base``, the
    row offsets ``arange(B) * S``, may be passed in to save building them.

    Example:
        >>> v = torch.zeros(1, 4, dtype=torch.int32)
        >>> [count_visit(v, torch.tensor([True]), torch.tensor([2])).item() for _ in range(2)]
        [1, 2]
    """
    if not visits.is_contiguous():
        rows = torch.arange(visits.shape[0], device=visits.device)
        new = visits[rows, cell] + mask.to(visits.dtype)
        visits[rows, cell] = new
        return new
    rows = torch.arange(visits.shape[0], device=visits.device)
    if base is None:
        base = rows * visits.shape[1]
    flat = base + cell
    new = visits.view(-1)[flat] + mask.to(visits.dtype)
    put_(visits, (rows, cell), new, flat)
    return new


def run_progress(episodes: torch.Tensor, total_steps: torch.Tensor, finished: torch.Tensor, converged: torch.Tensor,
                 max_episodes: int, max_env_steps: int | None = None) -> tuple[float, str]:
    """``(fraction, text)`` of a batch of runs for a progress bar: a finished env counts 1, the
    others episodes run / ``max_episodes`` (or env steps / ``max_env_steps`` where more); the
    text counts the finished and converged envs. Every loop reports its progress through it.

    Example:
        >>> t = torch.tensor
        >>> run_progress(t([2, 4]), t([10, 40]), t([False, True]), t([False, True]), 4)
        (0.75, 'runs finished 1/2, converged 1')
        >>> run_progress(t([1]), t([30]), t([False]), t([False]), 4, max_env_steps=60)[0]
        0.5
    """
    used = episodes.clamp(0, max_episodes).to(torch.float64) / max_episodes
    if max_env_steps is not None:
        used = torch.maximum(used, total_steps.to(torch.float64) / max_env_steps)
    finished, converged = finished != 0, converged != 0
    frac = torch.where(finished, 1.0, used)
    return (float(frac.mean()) if frac.numel() else 1.0,
            f"runs finished {int(finished.sum())}/{finished.numel()}, converged {int(converged.sum())}")

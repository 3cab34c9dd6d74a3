"""Run-level settings and defaults of every training driver, and per-env seeds.

:class:`TrainSettings` is the one home of the run's settings (episode budget, stop rule,
history, sweep timing); :data:`SYNC_EVERY` and :data:`CHECK_EVERY` are the torch loop's
defaults for how often it talks to the host; :func:`bounded_threads` picks a thread count
the machine has (:data:`DEFAULT_THREADS` unless asked).

Example:
    >>> TrainSettings(max_episodes=50).repeat, SYNC_EVERY, per_env_seeds(7, 2).tolist()
    (10, 8, [7, 8])
"""

from __future__ import annotations

import numbers
import os
from dataclasses import dataclass

import torch

__all__ = ["TrainSettings", "per_env_seeds", "SYNC_EVERY", "CHECK_EVERY", "DEFAULT_THREADS", "usable_cpus",
           "bounded_threads"]

SYNC_EVERY = 8
"""The sync-free mode's block length: steps between two bookings of episode ends. The
torch loop's default ``sync_every`` off the CPU, and the block of a captured run
(``--capture``)."""

CHECK_EVERY = 32
"""Steps between two termination checks (and progress calls) of the torch loop's ``run``."""


DEFAULT_THREADS = 1
"""The command line's thread count when none is asked for. Measured (``benchmarks/threads.py``,
paper-25-25, IQL, B = 5 and 90 on a shared, loaded 2-core VM): 1 thread was faster than 2 on
both backends (native 1.2-1.7x, torch 3-10x: two OpenMP threads on two busy cores stall)."""


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; ``os.cpu_count()`` where unknown).

    Example:
        >>> usable_cpus() >= 1
        True
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def bounded_threads(requested: int | None = None) -> tuple[int, str | None]:
    """``(threads, note)``: ``requested`` (None: :data:`DEFAULT_THREADS`) capped at :func:`usable_cpus`;
    ``note`` says so when it was capped (else None).

    Example:
        >>> n, note = bounded_threads(10**6)
        >>> n == usable_cpus(), note.startswith("--threads 1000000 is more than")
        (True, True)
        >>> bounded_threads(0)
        Traceback (most recent call last):
        ...
        ValueError: --threads must be an int >= 1, got 0
    """
    n = DEFAULT_THREADS if requested is None else requested
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise ValueError(f"--threads must be an int >= 1, got {requested!r}")
    cap = usable_cpus()
    if n <= cap:
        return int(n), None
    return cap, f"--threads {n} is more than the {cap} CPU(s) this process may use; using {cap}"


@dataclass(frozen=True)
class TrainSettings:
    """Run-level settings shared by every env of a batch.

    Attributes:
        max_episodes: the episode budget per env (failure if not converged by then).
        repeat: the stop rule's count of identical successful paths (the paper: 10).
        stop_on_converge: an env that converged stops learning (the paper's rule).
        history: record steps and success of every episode (for the figures).
        sweep_fraction: the torch loop sweeps waiting envs once this share of the
            live envs is waiting (or all are); only speed depends on it.

    Example:
        >>> TrainSettings().max_episodes
        3000
        >>> TrainSettings(repeat=0)
        Traceback (most recent call last):
        ...
        ValueError: repeat must be an int >= 1, got 0
    """

    max_episodes: int = 3000
    repeat: int = 10
    stop_on_converge: bool = True
    history: bool = True
    sweep_fraction: float = 0.25

    def __post_init__(self):
        for name in ("max_episodes", "repeat"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        if not 0.0 <= self.sweep_fraction <= 1.0:
            raise ValueError(f"sweep_fraction must lie in [0, 1], got {self.sweep_fraction}")


def per_env_seeds(seed, batch: int, device=None) -> torch.Tensor:
    """int64 [B] seeds: ``seed + arange(B)`` for an int, or the given per-env seeds.

    Example:
        >>> per_env_seeds(10, 3).tolist(), per_env_seeds([5, -1], 2).tolist()
        ([10, 11, 12], [5, -1])
    """
    if isinstance(seed, numbers.Integral) and not isinstance(seed, bool):
        return (int(seed) + torch.arange(batch, dtype=torch.int64)).to(device)
    if isinstance(seed, bool):
        raise ValueError(f"a seed must be an integer, got {seed!r}")
    t = torch.as_tensor(seed).flatten()
    if t.is_floating_point() or t.dtype == torch.bool or t.is_complex() or t.numel() != batch:
        raise ValueError(f"seeds must be an int or {batch} integers, got {seed!r}")
    return t.to(torch.int64).to(device)

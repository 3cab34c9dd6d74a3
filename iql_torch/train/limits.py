"""The limits every estimate before work is checked against: memory and work.

* :func:`available_memory` -- the bytes a run may allocate, and where that number comes
  from (``$IQL_TORCH_MAX_MEMORY``, ``MemAvailable``, the cgroup);
* :func:`work_limit` -- the operations a run may do (:data:`WORK_LIMIT`, or
  ``$IQL_TORCH_MAX_WORK``): an operation is one multiply-add of a net, or one action's
  share of a tabular backup (a Q backup over ``A`` actions is ``A`` operations);
* :func:`check_bytes` and :func:`check_work` -- refuse an estimate past its limit with ONE
  line, ``OPTION: WHAT needs about X but the limit is Y (SOURCE); lower OPTION``, before
  anything big is allocated or any long loop starts.

The estimates are upper bounds of what a run asks for (a step cap reached in every
episode, every update run); the limits are sized so that a refusal means hours or more.

Example:
    >>> check_work("--vin-k", 10**15, "k = 10**15 passes", limit=10**12)
    Traceback (most recent call last):
    ...
    iql_torch.train.limits.WorkLimitError: --vin-k: k = 10**15 passes needs about 1e+15 operations but the limit is 1e+12 (the limit given); lower --vin-k
"""

from __future__ import annotations

import math
import os

from iql_torch.learn import MemoryLimitError

__all__ = ["WORK_LIMIT", "WorkLimitError", "available_memory", "work_limit", "check_bytes", "check_work",
           "format_bytes"]

WORK_LIMIT = 10**13
"""The default work limit in operations (``$IQL_TORCH_MAX_WORK`` replaces it): about three
hours or more of the fastest loop on one CPU core (roughly 1e9 operations a second). The
estimates are upper bounds (every episode to its step cap): docs/neural.md's 16x16
curriculum stage, about 3 minutes of a core, is estimated at about 1e12."""


class WorkLimitError(ValueError):
    """A run whose estimated work exceeds :func:`work_limit` (a ``ValueError``: one line at the command line).

    Example:
        >>> issubclass(WorkLimitError, ValueError)
        True
    """


def _read_int(path: str) -> int | None:
    try:
        with open(path, encoding="ascii") as f:
            v = f.read().strip()
    except OSError:
        return None
    return int(v) if v.isdigit() else None


def _parse_limit(name: str, text: str, units: dict[str, int], example: str) -> int:
    t = text.strip().upper()
    mult = units.get(t[-1:], 1)
    try:
        v = float(t[:-1] if mult > 1 else t)
    except ValueError:
        raise ValueError(f"{name} must be {example}, got {text!r}") from None
    if not math.isfinite(v) or not v > 0 or v * mult > 2**63:
        raise ValueError(f"{name} must be a finite positive number (at most 2**63), got {text!r}")
    return max(1, int(v * mult))


def _parse_bytes(text: str) -> int:
    return _parse_limit("IQL_TORCH_MAX_MEMORY", text.strip().upper().removesuffix("B"),
                        {"K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}, "a size like 2G or 500M")


def available_memory() -> tuple[int | None, str]:
    """``(bytes, source)``: what a run may allocate; None where nothing is known.

    The least of ``$IQL_TORCH_MAX_MEMORY`` (e.g. ``2G``), ``MemAvailable`` of
    ``/proc/meminfo`` and the cgroup's ``memory.max`` less ``memory.current``.

    Example:
        >>> n, where = available_memory()
        >>> n is None or n > 0
        True
    """
    found: list[tuple[int, str]] = []
    env = os.environ.get("IQL_TORCH_MAX_MEMORY")
    if env:
        found.append((_parse_bytes(env), "IQL_TORCH_MAX_MEMORY"))
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    found.append((int(line.split()[1]) * 1024, "MemAvailable in /proc/meminfo"))
    except (OSError, ValueError, IndexError):
        pass
    lim, cur = _read_int("/sys/fs/cgroup/memory.max"), _read_int("/sys/fs/cgroup/memory.current")
    if lim is not None and cur is not None:
        found.append((max(0, lim - cur), "the cgroup's memory.max"))
    if not found:
        return None, "unknown"
    return min(found)


def work_limit() -> tuple[int, str]:
    """``(operations, source)``: ``$IQL_TORCH_MAX_WORK`` (e.g. ``1e14``) or :data:`WORK_LIMIT`.

    Example:
        >>> import os
        >>> work_limit() == (WORK_LIMIT, "the default; set IQL_TORCH_MAX_WORK to change it") or \\
        ...     work_limit()[1] == "IQL_TORCH_MAX_WORK"
        True
    """
    env = os.environ.get("IQL_TORCH_MAX_WORK")
    if env:
        return _parse_limit("IQL_TORCH_MAX_WORK", env, {}, "a count of operations like 1e13"), "IQL_TORCH_MAX_WORK"
    return WORK_LIMIT, "the default; set IQL_TORCH_MAX_WORK to change it"


def format_bytes(n: int) -> str:
    """A byte count for a message: MB below 10 MB, GB below 10 TB, else TB.

    Example:
        >>> format_bytes(5 * 10**6), format_bytes(3 * 10**12), format_bytes(2**63)
        ('5.00 MB', '3000.00 GB', '9.22e+06 TB')
    """
    if n >= 1e13:
        return f"{n / 1e12:.3g} TB"
    return f"{n / 1e9:.2f} GB" if n >= 1e7 else f"{n / 1e6:.2f} MB"


def _count(n: int) -> str:
    return f"{n:.0e}".replace("e+0", "e+") if n >= 10**6 else str(int(n))


def check_bytes(option: str, need: int, what: str, lower: str | None = None, limit: int | None = None) -> int:
    """Raise :class:`~iql_torch.learn.MemoryLimitError` if ``need`` bytes exceed the memory limit.

    ``limit``: bytes (default :func:`available_memory`); ``lower``: what the message asks to
    lower (default ``option``). Returns ``need``.

    Example:
        >>> check_bytes("--envs", 3 * 10**9, "1000 envs", limit=10**9)
        Traceback (most recent call last):
        ...
        iql_torch.learn.tracker.MemoryLimitError: --envs: 1000 envs needs about 3.00 GB but the limit is 1.00 GB (the limit given); lower --envs
    """
    avail, where = (limit, "the limit given") if limit is not None else available_memory()
    if avail is not None and need > avail:
        raise MemoryLimitError(f"{option}: {what} needs about {format_bytes(need)} but the limit is "
                               f"{format_bytes(avail)} ({where}); lower {lower or option}")
    return need


def check_work(option: str, ops: int, what: str, lower: str | None = None, limit: int | None = None) -> int:
    """Raise :class:`WorkLimitError` if ``ops`` operations exceed :func:`work_limit` (or ``limit``).

    Example:
        >>> check_work("--planning-steps", 10**6, "a small run", limit=10**12)
        1000000
    """
    lim, where = (limit, "the limit given") if limit is not None else work_limit()
    if ops > lim:
        raise WorkLimitError(f"{option}: {what} needs about {_count(ops)} operations but the limit is {_count(lim)} "
                             f"({where}); lower {lower or option}")
    return ops

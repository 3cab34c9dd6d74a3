"""Run-level settings and defaults of every training driver (stdlib only, no torch).

:class:`TrainSettings` is the one home of the run's settings (episode budget, stop rule,
history, sweep timing); :data:`SYNC_EVERY` and :data:`CHECK_EVERY` are the torch loop's
defaults for how often it talks to the host; :func:`bounded_threads` picks a thread count
the machine has (:data:`DEFAULT_THREADS` unless asked); :data:`BACKENDS` and
:data:`CAPTURES` name the backends and capture modes (:func:`capture_kwargs`). The
run's sizes and seeds as tensors are in :mod:`iql_torch.train.sizing`.

Example:
    >>> TrainSettings(max_episodes=50).repeat, SYNC_EVERY, BACKENDS
    (10, 8, ('auto', 'torch', 'native'))
"""

from __future__ import annotations

import numbers
import os
import time
from dataclasses import dataclass

from iql_torch.core.schema import check_fields, setting

__all__ = ["TrainSettings", "Deadline", "SYNC_EVERY", "CHECK_EVERY", "DEFAULT_THREADS", "usable_cpus",
           "bounded_threads", "BACKENDS", "CAPTURES", "capture_kwargs"]

SYNC_EVERY = 8
"""The sync-free mode's block length: steps between two bookings of episode ends. The
torch loop's default ``sync_every`` off the CPU, and the block of a captured run
(``--capture``)."""

CHECK_EVERY = 32
"""Steps between two termination checks (and progress calls) of the torch loop's ``run``."""


DEFAULT_THREADS = {"native": None, "torch": 1}
"""The command line's thread count per backend when none is asked for (None: every usable
CPU). Measured with ``benchmarks/threads.py`` (paper-25-25, IQL) on a 2-core VM:

* native, quiet machine (load < 1): 2 threads 1.6-1.9x faster than 1 (B = 5 / 90 / 1024:
  45 / 59 / 61 against 29 / 31 / 33 M env-steps/s); the same VM loaded by other jobs (load
  4-6): 1 thread 1.2x faster. The native loop's envs are independent, so it gets every CPU;
* torch: 2 threads never faster (B = 90 / 1024: equal; B = 5: 0.85x quiet, up to 10x
  slower loaded: two OpenMP threads on two busy cores stall), so 1."""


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


def bounded_threads(requested: int | None = None, backend: str = "torch") -> tuple[int, str | None]:
    """``(threads, note)``: ``requested`` (None: ``backend``'s :data:`DEFAULT_THREADS`) capped
    at :func:`usable_cpus`; ``note`` says so when it was capped (else None).

    Example:
        >>> n, note = bounded_threads(10**6)
        >>> n == usable_cpus(), note.startswith("--threads 1000000 is more than")
        (True, True)
        >>> bounded_threads(None, "torch"), bounded_threads(None, "native") == (usable_cpus(), None)
        ((1, None), True)
        >>> bounded_threads(0)
        Traceback (most recent call last):
        ...
        ValueError: --threads must be an int >= 1, got 0
    """
    if requested is None:
        if backend not in DEFAULT_THREADS:
            raise ValueError(f"backend must be one of {sorted(DEFAULT_THREADS)}, got {backend!r}")
        requested = DEFAULT_THREADS[backend] or usable_cpus()
    n = requested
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
        max_env_steps: a per-env budget of env steps over all its episodes (None: none).
            The step that spends it truncates the running episode (as the step cap does:
            no success, no sweep, unless that step reaches the goal) and the env
            finishes, as out of episodes; the same numbers on every driver.
        time_limit: wall-clock seconds of training per batch (None: none). Checked
            between chunks (every ``check_every`` torch steps, native chunks of episodes,
            TorchRL batches); envs not finished then are reported in
            ``metrics["time_limited"]``. Not deterministic.

    Example:
        >>> TrainSettings().max_episodes
        3000
        >>> TrainSettings(repeat=0)
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: repeat must be an integer >= 1, got 0
        >>> TrainSettings(max_env_steps=0)
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: max_env_steps must be None or an integer in [1, 2**62], got 0
    """

    max_episodes: int = setting(3000, help="episode budget per run", bounds="[1, inf)", flag="--episodes", metavar="E")
    repeat: int = setting(10, help="stop rule: this many identical successful paths in a row", bounds="[1, inf)",
                          metavar="N")
    stop_on_converge: bool = setting(True, help="an env that converged stops learning", cli=False, sweep=False)
    history: bool = setting(True, help="record steps and success of every episode", cli=False, sweep=False)
    sweep_fraction: float = setting(0.25, help="share of waiting envs that triggers a sweep (speed only)",
                                    bounds="[0, 1]", f32=False, cli=False, sweep=False)
    max_env_steps: int | None = setting(None, kind="int", help="budget of env steps per run, over all its episodes "
                                        "(default: none)", bounds="[1, 2**62]", metavar="N",
                                        sweep=False)
    time_limit: float | None = setting(None, kind="float", help="wall-clock budget of the training, in seconds, for "
                                       "the whole batch (default: none; results then depend on the machine)",
                                       bounds="(0, inf)", f32=False, metavar="SECONDS", sweep=False,
                                       result=False)

    def __post_init__(self):
        check_fields(self)  # each field's kind and bounds, as declared above


class Deadline:
    """A batch's time limit: :meth:`over` once ``spent`` seconds (training before, e.g. a
    resumed run's) plus the time since this was made exceed ``limit`` (None: never).

    Example:
        >>> Deadline(None).over(), Deadline(5.0, spent=6.0).over(), Deadline(60.0).over()
        (False, True, False)
    """

    def __init__(self, limit: float | None, spent: float = 0.0):
        self.limit = limit
        self.t0 = time.perf_counter() - spent

    def over(self) -> bool:
        """Whether the training time so far exceeds the limit."""
        return self.limit is not None and time.perf_counter() - self.t0 > self.limit

    def left(self) -> float:
        """Seconds left before the limit (inf without one; <= 0 once over)."""
        return float("inf") if self.limit is None else self.limit - (time.perf_counter() - self.t0)


BACKENDS = ("auto", "torch", "native")
"""The backend names: ``torch`` (the lockstep loop), ``native`` (the compiled per-env loop), ``auto``."""

CAPTURES = ("none", "cuda-graph", "compile")
"""The command line's ``--capture`` choices of the torch loop's sync-free blocks (``none`` is None in the library)."""


def capture_kwargs(capture: str | None, backend: str = "auto") -> dict:
    """:class:`~iql_torch.train.TorchLoop` keywords for a capture mode (``{}`` for None).

    A captured run is the torch loop's sync-free mode in blocks of
    :data:`~iql_torch.train.SYNC_EVERY` steps.

    Example:
        >>> capture_kwargs(None), capture_kwargs("cuda-graph")
        ({}, {'sync_every': 8, 'capture': 'cuda-graph'})
    """
    if capture is not None and capture not in CAPTURES[1:]:
        raise ValueError(f"capture must be None, 'cuda-graph' or 'compile', got {capture!r}")
    if capture is None:
        return {}
    if backend == "native":
        raise ValueError(f"capture={capture} is a torch-backend mode; the backend is native")
    return {"sync_every": SYNC_EVERY, "capture": capture}

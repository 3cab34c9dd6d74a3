"""The ONE place that picks a backend: :func:`resolve_backend` (torch or native).

:func:`~iql_torch.train.train_tabular` asks :func:`resolve_backend` (through
:func:`plan_run`); :func:`~iql_torch.train.settings.capture_kwargs` turns a capture mode into the torch loop's keywords.

Example:
    >>> import torch
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
    >>> resolve_backend("auto", p.to("meta")), capture_kwargs("compile")
    ('torch', {'sync_every': 8, 'capture': 'compile'})
"""

from __future__ import annotations

import warnings

from iql_torch.core.explore import HeuristicRules
from iql_torch.world import GridProblem

from .native import available, load_error, unsupported
import torch

from .settings import BACKENDS, TrainSettings, capture_kwargs
from .sizing import check_memory, check_planning_work

__all__ = ["resolve_backend", "plan_run", "NativeUnavailable", "SlowBackendWarning"]

class NativeUnavailable(ValueError, NotImplementedError):
    """``backend="native"`` was asked for and cannot run here (the message says why).

    A ValueError (a usage error: the CLI reports it as one) and a NotImplementedError
    (what :class:`~iql_torch.train.NativeLoop` raises for a batch it does not run).

    Example:
        >>> issubclass(NativeUnavailable, ValueError) and issubclass(NativeUnavailable, NotImplementedError)
        True
    """


class SlowBackendWarning(RuntimeWarning):
    """``backend="auto"`` runs the torch loop where the native trainer would have run but for
    the heuristic rule set (a custom rule): same numbers, much slower on the CPU.

    Example:
        >>> issubclass(SlowBackendWarning, RuntimeWarning)
        True
    """


#: what the torch loop costs against the native trainer on a small CPU batch (docs/recipes.md's 6x4 map, 2 runs
#: of 150 episodes, one thread: about 10 s against 0.03 s)
TORCH_LOOP_COST = "on small CPU batches 100x slower or more (a 6x4 map: about 10 s against 0.03 s)"


def resolve_backend(backend: str, problem: GridProblem, rules: HeuristicRules | None = None) -> str:
    """``"native"`` or ``"torch"``: what ``backend`` means for this problem (and rule set).

    ``torch`` is torch. ``auto`` is native when the native trainer can run the batch
    (a CPU problem, 4 or 8 actions, a rule set it encodes: see
    :func:`~iql_torch.train.native.unsupported`) and its extension builds here; else
    torch (same numbers). ``native`` is native or an error. When ``auto`` falls back to
    torch only because of ``rules`` (a custom rule the native code does not run), it says so
    with a :class:`SlowBackendWarning` (pass ``backend="torch"`` to choose the loop and
    silence it).

    Raises:
        ValueError: an unknown name.
        NativeUnavailable: ``native`` was asked for and cannot run (with the reason).

    Example:
        >>> import torch
        >>> from iql_torch.core.explore import HeuristicRules
        >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
        >>> import warnings
        >>> with warnings.catch_warnings(record=True) as w:
        ...     warnings.simplefilter("always")
        ...     resolve_backend("torch", p), resolve_backend("auto", p, HeuristicRules([lambda ctx: ctx.legal]))
        ('torch', 'torch')
        >>> [type(x.message).__name__ for x in w] == (["SlowBackendWarning"] if available() else [])
        True
        >>> resolve_backend("native", p.to("meta"))
        Traceback (most recent call last):
        ...
        iql_torch.train.backend.NativeUnavailable: the native trainer runs on the CPU; the problem is on meta (use --backend torch)
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be auto, torch or native, got {backend!r}")
    if backend == "torch":
        return "torch"
    why = unsupported(problem, rules)
    if why is None and not available():
        why = f"the native backend is not available here: {load_error()!r}"
    if why is None:
        return "native"
    if backend == "auto":
        if rules is not None and available() and unsupported(problem) is None:  # the rules alone rule native out
            warnings.warn(f"backend auto runs the torch loop, not the native trainer: {why}; the same numbers, "
                          f"{TORCH_LOOP_COST} (backend='torch' chooses it and silences this)", SlowBackendWarning,
                          stacklevel=2)
        return "torch"
    raise NativeUnavailable(f"{why} (use --backend torch)")


def plan_run(problem: GridProblem, settings: TrainSettings, backend: str = "auto", capture: str | None = None,
             configs=None, rules: HeuristicRules | None = None) -> tuple[str, dict]:
    """``(backend used, TorchLoop capture keywords)`` for a run, after its memory check.

    What :func:`~iql_torch.train.train_tabular` decides: a capture mode means the torch
    loop (and is an error with ``backend="native"``), else :func:`resolve_backend` (for
    ``rules``); then
    :func:`~iql_torch.train.check_memory` refuses a run that does not fit (``configs``: the
    run's AlgoConfigs, which add the planning model and traces to the estimate).

    Example:
        >>> import torch
        >>> from iql_torch.world import GridProblem
        >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
        >>> plan_run(p, TrainSettings(), "torch"), plan_run(p, TrainSettings(), "auto", "compile")[0]
        (('torch', {}), 'torch')
    """
    problem.check_fixed_goals("train_tabular")
    graph = capture_kwargs(capture, backend)
    used = resolve_backend("torch" if graph else backend, problem, rules)
    check_memory(problem, settings, used, torch.get_num_threads(), configs=configs)
    if configs is not None and problem.batch:
        check_planning_work(problem.batch, problem.n_actions, int(problem.max_steps.max()), settings, configs,
                            used)
    return used, graph

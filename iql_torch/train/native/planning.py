"""The native run's planning model: the tensors of :class:`~iql_torch.core.planning.PlanModel`
handed to the compiled loop and back with every chunk (so chunked runs and checkpoints
resume exactly; the loop rebuilds its priority heap from the dense table at each call).

Example:
    >>> from iql_torch.learn import ALGOS
    >>> m = new_model([ALGOS["cql"].replace(planning_steps=2)], 3, 4)
    >>> sorted(m), m["next"].shape
    (['count', 'next', 'priority', 'reward', 'terminal', 'visited'], torch.Size([1, 12]))
    >>> new_model([ALGOS["cql"]], 3, 4) is None
    True
"""

from __future__ import annotations

import torch

from iql_torch.core.planning import PlanModel

__all__ = ["PLAN_FIELDS", "new_model", "model_state", "load_model"]

#: the model's fields (the op's ``run`` group names them ``plan_<field>``)
PLAN_FIELDS = ("next", "reward", "terminal", "visited", "count", "priority")


def new_model(configs, n_cells: int, n_actions: int) -> dict | None:
    """An empty CPU model for the batch (None if no env plans).

    Example:
        >>> from iql_torch.learn import ALGOS
        >>> int(new_model([ALGOS["iql"].replace(planning_steps=1)], 2, 4)["next"].min())
        -1
    """
    if not any(c.planning_steps for c in configs):
        return None
    m = PlanModel.empty(len(configs), n_cells, n_actions, "cpu")
    return {f: getattr(m, f) for f in PLAN_FIELDS}


def model_state(model: dict | None) -> dict:
    """Clones of the model as checkpoint entries ``plan.<field>`` (none without planning).

    Example:
        >>> model_state(None)
        {}
    """
    return {} if model is None else {f"plan.{f}": model[f].clone() for f in PLAN_FIELDS}


def load_model(model: dict | None, state: dict, n_cells: int) -> None:
    """Copy the ``plan.*`` checkpoint entries into ``model`` (dtypes, shapes and ranges checked).

    Example:
        >>> from iql_torch.learn import ALGOS
        >>> m = new_model([ALGOS["cql"].replace(planning_steps=1)], 1, 4)
        >>> s = model_state(m); s["plan.count"] += 9
        >>> load_model(m, s, 1)
        Traceback (most recent call last):
        ...
        ValueError: checkpoint entry plan.count: values out of range
    """
    if model is None:
        return
    k = model["next"].shape[1]
    for f in PLAN_FIELDS:
        v, want = state[f"plan.{f}"], model[f]
        if not isinstance(v, torch.Tensor) or v.dtype != want.dtype or v.shape != want.shape:
            got = f"{v.dtype} {tuple(v.shape)}" if isinstance(v, torch.Tensor) else type(v).__name__
            raise ValueError(f"checkpoint entry plan.{f}: {got} does not match {want.dtype} {tuple(want.shape)}")
    checks = {
        "next": lambda v: bool(((v >= -1) & (v < n_cells)).all()),
        "count": lambda v: bool(((v >= 0) & (v <= k)).all()),
        "visited": lambda v: bool(((v >= 0) & (v < k)).all()),
        "priority": lambda v: bool((v >= 0).all()),
    }
    for f, ok in checks.items():
        if not ok(state[f"plan.{f}"]):
            raise ValueError(f"checkpoint entry plan.{f}: values out of range")
    for f in PLAN_FIELDS:
        model[f].copy_(state[f"plan.{f}"])


"""Per-env vectors of config fields: a list of B :class:`~iql_torch.learn.algos.AlgoConfig` as [B] tensors,
built once per distinct config object.

Example:
    >>> from iql_torch.learn.algos import resolve_algos
    >>> per_env_field(resolve_algos(["cql", "iql"], 2), "backtracking", torch.bool, None).tolist()
    [False, True]
"""

from __future__ import annotations

import operator

import torch

__all__ = ["per_env", "per_env_field", "distinct_configs"]


_DISTINCT: list = [[], None, None]  # the last (copy of the configs, distinct configs, index tensor)


def distinct_configs(configs) -> tuple[list, torch.Tensor]:
    """The distinct config objects of ``configs`` (by identity) and each env's index into them
    (learn-internal: ``per_env`` and ``qinit`` share it; the last answer is cached).

    Example:
        >>> from iql_torch.learn.algos import ALGOS
        >>> a, b = ALGOS["cql"], ALGOS["iql"]
        >>> uniq, idx = distinct_configs([a, b, a])
        >>> [c is a for c in uniq], idx.tolist()
        ([True, False], [0, 1, 0])
    """
    last = _DISTINCT[0]
    if len(last) == len(configs) and all(map(operator.is_, last, configs)):
        return _DISTINCT[1], _DISTINCT[2]
    index: dict = {}
    uniq: list = []
    idx = []
    for c in configs:
        k = index.get(id(c))
        if k is None:
            k = index[id(c)] = len(uniq)
            uniq.append(c)
        idx.append(k)
    out = (uniq, torch.tensor(idx, dtype=torch.int64))
    _DISTINCT[:] = [list(configs), *out]
    return out


def per_env(configs, row, dtype, device) -> torch.Tensor:
    """``torch.tensor([row(c) for c in configs])``, built once per distinct config object
    (a batch of a million envs usually holds a handful of configs).

    Example:
        >>> from iql_torch.learn.algos import ALGOS
        >>> per_env([ALGOS["cql"]] * 3, lambda c: [c.alpha, c.gamma], torch.float64, None).shape
        torch.Size([3, 2])
    """
    uniq, idx = distinct_configs(configs)
    return torch.tensor([row(c) for c in uniq], dtype=dtype)[idx].to(device)


def per_env_field(configs, attr, dtype, device) -> torch.Tensor:
    """Each env's config field ``attr`` as a [B] tensor (:func:`per_env` of ``getattr``).

    Example:
        >>> from iql_torch.learn.algos import ALGOS
        >>> per_env_field([ALGOS["cql"], ALGOS["iql"]], "q_init", torch.float32, None).tolist()
        [0.0, 0.0]
    """
    return per_env(configs, lambda c: getattr(c, attr), dtype, device)

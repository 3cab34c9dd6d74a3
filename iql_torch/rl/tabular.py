"""The batched Q-table as a TensorDict module (:class:`TabularQ`, over :class:`QTable`)."""

from __future__ import annotations

import io
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from iql_torch.core.files import FileRefused, load_torch_file, write_atomic
from iql_torch.learn import AlgoConfig, init_q, resolve_algos

from .keys import resolve_keys

__all__ = ["QTable", "TabularQ"]


class QTable(nn.Module):
    """A batched table Q[b, s, a] read at each env's own state.

    ``forward(observation)`` takes int64 [B] (or [B, T]) cell indices and returns
    [B, A] (or [B, T, A]) action values from each env's own table. The table is a
    buffer (not a parameter: it is learned by TD updates, not gradients), so it follows
    ``.to(device)`` and ``state_dict()``.

    Example:
        >>> qt = QTable(torch.arange(2 * 3 * 2, dtype=torch.float32).view(2, 3, 2))
        >>> qt(torch.tensor([2, 0])).tolist()
        [[4.0, 5.0], [6.0, 7.0]]
    """

    def __init__(self, table: torch.Tensor):
        super().__init__()
        if table.dim() != 3 or not table.is_floating_point():
            raise ValueError(f"a Q-table must be a float tensor [B, S, A], got {table.dtype} {tuple(table.shape)}")
        self.register_buffer("table", table)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Action values ``[B, A]`` (or ``[B, T, A]``) at the cells ``observation``.

        Example:
            >>> QTable(torch.arange(8.0).view(1, 4, 2))(torch.tensor([[3, 0]])).tolist()
            [[[6.0, 7.0], [0.0, 1.0]]]
        """
        b, s, _ = self.table.shape
        if observation.dtype != torch.int64:
            raise TypeError(f"QTable needs int64 cell indices, got {observation.dtype}")
        if observation.shape[:1] != (b,):
            raise ValueError(f"observation batch {tuple(observation.shape)} does not match the table's batch {b}")
        rows = torch.arange(b, device=observation.device).view((b,) + (1,) * (observation.dim() - 1))
        return self.table[rows.expand_as(observation), observation]


class TabularQ(TensorDictModule):
    """``observation -> action_value`` from a batched Q-table [B, S, A].

    Plugs into TorchRL's ``QValueModule`` / ``QValueActor`` and into the exploration
    modules of :mod:`iql_torch.rl.exploration`.

    Args:
        table: the Q-table [B, S, A] (shared, not copied: the fused trainer and the
            TorchRL learner update it in place).
        in_keys, out_keys: the keys read and written, for the roles ``("observation",)``
            and ``("action_value",)`` (see :mod:`iql_torch.rl.keys`); default: the role names.

    Example:
        >>> from tensordict import TensorDict
        >>> q = TabularQ.create(["cql", "iql"], n_cells=4, n_actions=8)
        >>> td = q(TensorDict({"observation": torch.tensor([0, 3])}, batch_size=[2]))
        >>> td["action_value"].shape
        torch.Size([2, 8])
        >>> TabularQ(q.table, in_keys=["cell"], out_keys={"action_value": "q"}).out_keys
        ['q']
    """

    def __init__(self, table: torch.Tensor, in_keys=None, out_keys=None):
        super().__init__(QTable(table), in_keys=resolve_keys(("observation",), in_keys, "TabularQ in_keys"),
                         out_keys=resolve_keys(("action_value",), out_keys, "TabularQ out_keys"))

    @classmethod
    def create(cls, algos, n_cells: int, n_actions: int, batch: int | None = None, device=None, problem=None,
               **keys) -> "TabularQ":
        """A fresh table initialised with each config's ``q_init`` (``keys``: ``in_keys`` / ``out_keys``;
        a heuristic ``q_init`` such as ``"octile"`` needs the env's ``problem``).

        Example:
            >>> from iql_torch.learn import ALGOS
            >>> q = TabularQ.create(["cql", ALGOS["iql"].replace(q_init=-2.0)], n_cells=3, n_actions=4)
            >>> q.table.shape, q.table[:, 0, 0].tolist()
            (torch.Size([2, 3, 4]), [0.0, -2.0])
        """
        configs = resolve_algos(algos, batch or (1 if isinstance(algos, (str, AlgoConfig)) else len(algos)))
        return cls(init_q(configs, n_cells, n_actions, device, problem=problem), **keys)

    @property
    def table(self) -> torch.Tensor:
        """The Q-table tensor [B, S, A] (the live buffer: writes to it change the module).

        Example:
            >>> q = TabularQ(torch.zeros(1, 2, 4))
            >>> q.table[0, 1, 3] = 2.0
            >>> q.module(torch.tensor([1])).tolist()
            [[0.0, 0.0, 0.0, 2.0]]
        """
        return self.module.table

    def save(self, path) -> None:
        """Write the table to ``path`` (atomically: a temporary file, then a rename).

        Example:
            >>> import tempfile, os
            >>> f = os.path.join(tempfile.mkdtemp(), "q.pt")
            >>> TabularQ(torch.ones(1, 2, 4)).save(f); os.path.exists(f)
            True
        """
        buf = io.BytesIO()
        torch.save({"format": "iql_torch.TabularQ/1", "table": self.table.detach().cpu()}, buf)
        write_atomic(Path(path), buf.getvalue())  # "cannot write PATH: reason", no temporary file left

    @classmethod
    def load(cls, path, device=None) -> "TabularQ":
        """Read a table written by :meth:`save`.

        Example:
            >>> import tempfile, os
            >>> q = TabularQ(torch.ones(1, 2, 4))
            >>> f = os.path.join(tempfile.mkdtemp(), "q.pt"); q.save(f)
            >>> TabularQ.load(f).table.sum().item()
            8.0
        """
        data = load_torch_file(path, "TabularQ file")  # regular files only; nothing in them runs
        table = data.get("table") if isinstance(data, dict) else None
        if not isinstance(data, dict) or data.get("format") != "iql_torch.TabularQ/1" or \
                not isinstance(table, torch.Tensor) or table.dim() != 3 or not table.is_floating_point():
            raise FileRefused(f"{path}: not a TabularQ file written by TabularQ.save")
        if not bool(torch.isfinite(table).all()):
            raise FileRefused(f"{path}: its Q-table holds values that are not finite: a damaged or edited file")
        return cls(table.to(device))

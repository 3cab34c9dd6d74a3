"""Per-episode learning curves of a tabular batch: ``curves.csv`` and, optionally, TensorBoard.

What a run records per episode (its :class:`~iql_torch.train.TrainResult`'s
``steps_history`` and ``success_history``, on by default, see
:class:`~iql_torch.train.TrainSettings`) is written as it is, one row per run and
episode, with the run's algorithm and seed: :func:`curve_rows`, :func:`write_curves_csv`,
:func:`write_curves_tensorboard` (``torch.utils.tensorboard``, needs the ``tensorboard``
package: ``pip install -e '.[tensorboard]'``).

Example:
    >>> import csv, io, torch
    >>> from iql_torch.train import TorchLoop, TrainSettings
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1), batch_size=2)
    >>> r = TorchLoop(p, "iql", TrainSettings(max_episodes=3), seed=[4, 5]).run()
    >>> rows = list(csv.DictReader(io.StringIO(curves_csv_text(r, [4, 5]))))
    >>> list(rows[0]), [(x["run"], x["seed"], x["episode"]) for x in rows[:2]]
    (['run', 'algo', 'seed', 'episode', 'steps', 'reached_goal'], [('0', '4', '1'), ('0', '4', '2')])
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Sequence

from iql_torch.core.files import write_atomic

__all__ = ["CURVE_COLUMNS", "curve_rows", "curves_csv_text", "write_curves_csv", "write_curves_tensorboard",
           "tensorboard_writer_class"]

#: the columns of ``curves.csv``: run (env index of the batch), algorithm, seed, episode (1-based),
#: the episode's env steps, and whether it reached the goal (1 / 0)
CURVE_COLUMNS = ("run", "algo", "seed", "episode", "steps", "reached_goal")

TENSORBOARD_HINT = "pip install tensorboard (or, from the checkout, pip install -e '.[tensorboard]')"


def curve_rows(result, seeds: Sequence[int]):
    """One tuple per run and episode it ran, in :data:`CURVE_COLUMNS` order (none without a history).

    Example:
        >>> import torch
        >>> from types import SimpleNamespace as NS
        >>> r = NS(algos=["iql", "cql"], metrics={"episodes": torch.tensor([2, 1]),
        ...        "steps_history": torch.tensor([[9, 4], [7, 0]]), "success_history": torch.tensor([[0, 1], [1, 0]])})
        >>> list(curve_rows(r, [0, 1]))
        [(0, 'iql', 0, 1, 9, 0), (0, 'iql', 0, 2, 4, 1), (1, 'cql', 1, 1, 7, 1)]
    """
    m = result.metrics
    if "steps_history" not in m:
        return
    steps, success, episodes = m["steps_history"].tolist(), m["success_history"].tolist(), m["episodes"].tolist()
    for b, (algo, seed, n) in enumerate(zip(result.algos, seeds, episodes)):
        st, ok = steps[b], success[b]
        for e in range(n):
            yield b, algo, int(seed), e + 1, int(st[e]), int(bool(ok[e]))


def curves_csv_text(result, seeds: Sequence[int]) -> str:
    """``curves.csv``'s content: a header row (:data:`CURVE_COLUMNS`), then :func:`curve_rows`.

    Example:
        >>> import torch
        >>> from types import SimpleNamespace as NS
        >>> r = NS(algos=["iql"], metrics={"episodes": torch.tensor([1]), "steps_history": torch.tensor([[3]]),
        ...        "success_history": torch.tensor([[True]])})
        >>> curves_csv_text(r, [7]).splitlines()
        ['run,algo,seed,episode,steps,reached_goal', '0,iql,7,1,3,1']
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CURVE_COLUMNS)
    w.writerows(curve_rows(result, seeds))
    return buf.getvalue()


def write_curves_csv(result, seeds: Sequence[int], path) -> Path:
    """Write :func:`curves_csv_text` to ``path`` atomically; returns the path.

    Example:
        >>> import tempfile, torch
        >>> from types import SimpleNamespace as NS
        >>> r = NS(algos=["iql"], metrics={"episodes": torch.tensor([1]), "steps_history": torch.tensor([[3]]),
        ...        "success_history": torch.tensor([[True]])})
        >>> write_curves_csv(r, [0], Path(tempfile.mkdtemp()) / "curves.csv").read_text().count("\\n")
        2
    """
    return write_atomic(Path(path), curves_csv_text(result, seeds))


def tensorboard_writer_class():
    """``torch.utils.tensorboard.SummaryWriter``, or a ValueError naming the install when it is missing.

    Example:
        >>> try:
        ...     cls = tensorboard_writer_class()
        ... except ValueError as e:
        ...     cls = str(e)
        >>> "SummaryWriter" in str(cls) or "pip install" in cls
        True
    """
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as e:
        raise ValueError(f"--tensorboard needs the tensorboard package ({e}): {TENSORBOARD_HINT}") from None
    return SummaryWriter


def write_curves_tensorboard(result, seeds: Sequence[int], log_dir, writer_class=None) -> Path:
    """The curves as TensorBoard scalars: one run folder per env, ``episode/steps`` and
    ``episode/reached_goal`` against the episode; returns ``log_dir``.

    ``writer_class`` defaults to :func:`tensorboard_writer_class` (a ValueError if missing).

    Example:
        >>> import torch
        >>> from types import SimpleNamespace as NS
        >>> class Rec:  # a stand-in for SummaryWriter
        ...     seen = []
        ...     def __init__(self, log_dir): self.log_dir = log_dir
        ...     def add_scalar(self, tag, value, step): Rec.seen.append((Path(self.log_dir).name, tag, value, step))
        ...     def close(self): pass
        >>> r = NS(algos=["iql"], metrics={"episodes": torch.tensor([1]), "steps_history": torch.tensor([[3]]),
        ...        "success_history": torch.tensor([[True]])})
        >>> _ = write_curves_tensorboard(r, [7], "tb", writer_class=Rec); Rec.seen
        [('run0-iql-seed7', 'episode/steps', 3, 1), ('run0-iql-seed7', 'episode/reached_goal', 1, 1)]
    """
    cls = writer_class if writer_class is not None else tensorboard_writer_class()
    log_dir = Path(log_dir)
    writers = {}
    try:
        for b, algo, seed, episode, steps, ok in curve_rows(result, seeds):
            w = writers.get(b)
            if w is None:
                w = writers[b] = cls(log_dir=str(log_dir / f"run{b}-{algo}-seed{seed}"))
            w.add_scalar("episode/steps", steps, episode)
            w.add_scalar("episode/reached_goal", ok, episode)
    finally:
        for w in writers.values():
            w.close()
    return log_dir

"""A ``train-neural`` run's folder: one run at a time (:func:`out_lock`) and its CSV logs (:func:`prepare_logs`).

The CSV logs (``OUT/log/scalars/NAME.csv``, TorchRL's ``CSVLogger``) start with a header
row ``frames,NAME``; a resumed run first cuts them back to the checkpoint's frame, so a run
killed after its last checkpoint and resumed has the logs of a run never stopped.
"""

from __future__ import annotations

import errno
import os
from contextlib import contextmanager
from pathlib import Path

from iql_torch.core.files import write_atomic

__all__ = ["LOCK_NAME", "LOG_SCALARS", "out_lock", "prepare_logs"]

#: the lock file a running ``train-neural`` holds in its out folder
LOCK_NAME = ".train-neural.lock"
#: the scalars a run logs (``log/scalars/NAME.csv``)
LOG_SCALARS = ("loss", "eval_success", "eval_gap")


class OutFolderBusy(ValueError):
    """Another run holds the out folder's lock."""


@contextmanager
def out_lock(out: Path):
    """Hold an exclusive lock on ``out`` (``fcntl.flock`` of ``out/.train-neural.lock``) while the block runs.

    A second run on the same folder is refused at once (:class:`OutFolderBusy`, a
    ``ValueError`` naming the folder); the lock goes with the process (a killed run holds
    none). Where ``fcntl`` is missing the block runs unlocked.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> with out_lock(d):  # doctest: +ELLIPSIS
        ...     with out_lock(d):
        ...         pass
        Traceback (most recent call last):
        ...
        iql_torch.rl.rundir.OutFolderBusy: train_neural: ... is in use by another train-neural run (it holds ...); wait for it ...
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    lock = Path(out) / LOCK_NAME
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
    except OSError as e:
        raise type(e)(e.errno, f"cannot write {lock}: {e.strerror or e}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutFolderBusy(f"train_neural: {out} is in use by another train-neural run (it holds "
                                    f"{lock}); wait for it or choose another out folder") from None
            raise
        yield
    finally:
        os.close(fd)  # releases the lock


def prepare_logs(out: Path, frames: int | None) -> None:
    """Set up ``out/log/scalars/*.csv`` before a run logs: a fresh run (``frames`` None) starts each
    with its header row only; a resumed one keeps the header and the rows of frames up to
    ``frames`` (the checkpoint's), so rows written after it (by a run killed later) go. The
    temporary file of a checkpoint or ``results.json`` that a killed run was writing goes too
    (the caller holds :func:`out_lock`).

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> prepare_logs(d, None)
        >>> f = d / "log" / "scalars" / "loss.csv"
        >>> _ = f.write_text(f.read_text() + "64,0.5\\n128,0.25\\n19")
        >>> prepare_logs(d, 64); f.read_text()
        'frames,loss\\n64,0.5\\n'
    """
    for stale in Path(out).glob(".*.tmp"):  # a killed run's half-written checkpoint or results (the lock is held)
        if stale.is_file() and stale.name.startswith((".checkpoint.pt.", ".results.json.")):
            stale.unlink(missing_ok=True)
    scalars = Path(out) / "log" / "scalars"
    scalars.mkdir(parents=True, exist_ok=True)
    for name in LOG_SCALARS:
        f = scalars / f"{name}.csv"
        header = f"frames,{name}\n"
        if frames is None or not f.is_file():
            write_atomic(f, header)
            continue
        keep = []
        for line in f.read_text(encoding="utf-8", errors="replace").splitlines(keepends=True):
            step = line.split(",", 1)[0]
            if line.endswith("\n") and step.isascii() and step.isdigit() and int(step) <= frames:
                keep.append(line)
        write_atomic(f, header + "".join(keep))

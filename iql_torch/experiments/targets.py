"""Output targets checked before a run starts (files are written by
:func:`iql_torch.core.files.write_atomic`).

* :func:`check_out_dir`, :func:`check_out_file` -- an output folder / file that can be
  written, checked before any training (so a bad ``--out`` or ``--json`` wastes no run);
* :func:`record_target` -- where a benchmark's ``--json`` writes, never over a measurement record.

Example:
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> check_out_dir(d / "new" / "sub") == d / "new" / "sub", check_out_file(d / "a.json") == d / "a.json"
    (True, True)
"""

from __future__ import annotations

import errno
import os
import subprocess
import tempfile
import time
from pathlib import Path

from iql_torch.core.files import _in_place

__all__ = ["check_out_dir", "check_out_file", "record_target"]


def _writable_dir(d: Path, what: str) -> None:
    """OSError unless ``d`` exists as a folder in which a file can be created (tried, then removed)."""
    if not d.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"{what}: {d} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(dir=d, prefix=".iql_torch-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise type(e)(e.errno, f"{what}: cannot write in {d}: {e.strerror or e}") from None


def _first_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_out_dir(path, what: str = "--out") -> Path:
    """Check that ``path`` is, or can be made, a folder to write in; nothing is created.

    Raises:
        OSError: ``what PATH`` names a file (or lies under one), or the folder (or its
            nearest existing parent) cannot be written.

    Example:
        >>> import tempfile
        >>> f = Path(tempfile.mkdtemp()) / "f"
        >>> _ = f.write_text("x")
        >>> check_out_dir(f / "out")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        NotADirectoryError: [Errno 20] --out .../f/out: .../f is a file, not a folder
    """
    if not os.fspath(path).strip():
        raise ValueError(f"{what}: an empty path")
    path = Path(path)
    _writable_dir(_first_existing(path), f"{what} {path}")
    return path


def check_out_file(path, what: str = "--json") -> Path:
    """Check that a file can be written at ``path`` (not a folder; its folder exists or can be made).

    Example:
        >>> import tempfile
        >>> check_out_file(tempfile.mkdtemp())  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        IsADirectoryError: [Errno 21] --json ...: is a folder, not a file
    """
    if not os.fspath(path).strip():
        raise ValueError(f"{what}: an empty path")
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, f"{what} {path}: is a folder, not a file")
    if path.exists() and (not os.access(path, os.W_OK)  # replacing it would go past its permissions
                          or path.is_file() and not path.stat().st_mode & 0o222):  # (root's too)
        raise PermissionError(errno.EACCES, f"{what}: cannot write {path}: Permission denied (a read-only file)")
    if path.exists() and (_in_place(path) or not path.is_file()):
        return path  # a device or a pipe (/dev/stdout): written in place
    _writable_dir(_first_existing(Path(os.path.realpath(path)).parent), f"{what} {path}")
    return path


def _tracked(path: Path) -> bool:
    try:
        return subprocess.run(["git", "ls-files", "--error-unmatch", path.name], cwd=path.resolve().parent,
                              capture_output=True).returncode == 0
    except OSError:  # no git: nothing is tracked
        return False


def record_target(arg: str | None, *, results: Path, now: float | None = None, stem: str = "throughput") -> Path | None:
    """Where a benchmark's ``--json`` writes: ``None`` (no ``--json``), a new time-stamped file
    ``STEM-YYYYmmdd-HHMMSS.json`` under ``results`` (``--json`` alone), or the given path,
    unless that would overwrite a measurement record (an existing file under ``results``, or
    a file git tracks): then ``FileExistsError``.

    Example:
        >>> d = Path(tempfile.mkdtemp())
        >>> record_target("", results=d, now=0).name
        'throughput-19700101-000000.json'
        >>> (d / "old.json").write_text("{}")
        2
        >>> record_target(str(d / "old.json"), results=d)
        Traceback (most recent call last):
        ...
        FileExistsError: old.json is a measurement record (under results/ or tracked by git); write a new file
    """
    if arg is None:
        return None
    results = Path(results)
    if arg == "":
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(time.time() if now is None else now))
        path = results / f"{stem}-{stamp}.json"
        n = 1
        while path.exists():
            n += 1
            path = results / f"{stem}-{stamp}-{n}.json"
        return path
    path = Path(arg)
    if path.exists() and (path.resolve().parent == results.resolve() or _tracked(path)):
        raise FileExistsError(f"{path.name} is a measurement record (under results/ or tracked by git); "
                              "write a new file")
    return path

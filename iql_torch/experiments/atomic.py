"""Atomic file writes and output targets checked before a run starts.

* :func:`write_atomic` -- text or bytes into a temporary file beside the target, then
  renamed over it; a failure names the path and removes the temporary file;
* :func:`check_out_dir`, :func:`check_out_file` -- an output folder / file that can be
  written, checked before any training (so a bad ``--out`` or ``--json`` wastes no run).

Example:
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> write_atomic(d / "a.txt", "hi\\n").read_text(), check_out_dir(d / "new" / "sub") == d / "new" / "sub"
    ('hi\\n', True)
"""

from __future__ import annotations

import errno
import os
import sys
import tempfile
from pathlib import Path

__all__ = ["write_atomic", "check_out_dir", "check_out_file"]


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def write_atomic(path, data: "str | bytes") -> Path:
    """Write text (UTF-8) or bytes to ``path`` atomically: a temporary file beside it, then a rename.

    A reader never sees a half-written file, and a failed write leaves the old one and no
    temporary file. A symbolic link keeps pointing at its (replaced) file; a device or a
    pipe (``/dev/null``, ``/dev/stdout``) is written in place, never replaced. Returns the path.

    Raises:
        OSError: ``cannot write PATH: <reason>`` (e.g. ``File too large``, ``No space left on device``).

    Example:
        >>> import tempfile
        >>> p = write_atomic(Path(tempfile.mkdtemp()) / "a.txt", "hello\\n")
        >>> p.read_text(), sorted(f.name for f in p.parent.iterdir())
        ('hello\\n', ['a.txt'])
        >>> write_atomic(p / "x", "no")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        NotADirectoryError: [Errno 20] cannot write .../a.txt/x: Not a directory
    """
    path = Path(path)
    raw = data if isinstance(data, bytes) else data.encode("utf-8")
    target = Path(os.path.realpath(path)) if path.is_symlink() else path  # replace the link's file, not the link
    if _in_place(path) or (target.exists() and not target.is_file()):
        if target.is_dir():
            raise IsADirectoryError(errno.EISDIR, f"cannot write {path}: is a folder")
        try:  # a device or a pipe (/dev/null, /dev/stdout): a stream, appended to in place, never replaced
            own = _STREAMS.get(os.fspath(path))
            if own is not None:  # this process's own stdout / stderr: through it, in order with what it printed
                stream = getattr(sys, own)
                stream.flush()
                stream.buffer.write(raw) if hasattr(stream, "buffer") else stream.write(raw.decode("utf-8"))
                stream.flush()
                return path
            with open(target, "ab") as f:
                f.write(raw)
        except OSError as e:
            raise type(e)(e.errno, f"cannot write {path}: {e.strerror or e}") from None
        return path
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
        try:
            _write_all(fd, raw)
        finally:
            os.close(fd)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
        tmp = None
    except OSError as e:
        raise type(e)(e.errno, f"cannot write {path}: {e.strerror or e}") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
    return path


_STREAMS = {"/dev/stdout": "stdout", "/proc/self/fd/1": "stdout", "/dev/stderr": "stderr", "/proc/self/fd/2": "stderr"}


def _in_place(path: Path) -> bool:
    """/dev/... and /proc/... (/dev/stdout, /proc/self/fd/1) are streams, even where they resolve to a file."""
    return path.absolute().parts[1:2] in (("dev",), ("proc",))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _writable_dir(d: Path, what: str) -> None:
    """OSError unless a file can be created in the existing directory ``d`` (tried, then removed)."""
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
    path = Path(path)
    base = _first_existing(path)
    if not base.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"{what} {path}: {base} is a file, not a folder")
    _writable_dir(base, f"{what} {path}")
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
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, f"{what} {path}: is a folder, not a file")
    if path.exists() and (_in_place(path) or not path.is_file()):
        return path  # a device or a pipe (/dev/stdout): written in place
    base = _first_existing(Path(os.path.realpath(path)).parent)
    if not base.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"{what} {path}: {base} is a file, not a folder")
    _writable_dir(base, f"{what} {path}")
    return path

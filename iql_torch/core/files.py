"""Files in and out: atomic writes, regular files only, and torch files read without running code.

* :func:`write_atomic` -- text or bytes into a temporary file beside the target, then
  renamed over it; a failure names the path and removes the temporary file (every writer of
  the package uses it: results, figures, checkpoints, policy files);
* :func:`open_regular` -- open a file for reading only if it is a regular file of at most
  so many bytes (a FIFO, a device or a folder is refused at once instead of blocking or
  filling memory);
* :func:`load_torch_file` -- ``torch.load(weights_only=True)`` of such a file: tensors and
  plain containers only; a file that needs arbitrary unpickling (a pickled object, a
  payload) is refused, never run.

Example:
    >>> import tempfile, torch
    >>> p = Path(tempfile.mkdtemp()) / "t.pt"
    >>> torch.save({"w": torch.ones(2)}, p)
    >>> load_torch_file(p, "weights file")["w"].tolist()
    [1.0, 1.0]
"""

from __future__ import annotations

import errno
import os
import stat
import sys
import tempfile
import warnings
from pathlib import Path

__all__ = ["write_atomic", "open_regular", "load_torch_file", "FileRefused", "MAX_TORCH_FILE_BYTES"]

#: the largest torch file read (checkpoints hold replay buffers: large, but not unbounded)
MAX_TORCH_FILE_BYTES = 64 << 30


class FileRefused(ValueError):
    """A file that is not read: not a regular file, too large, or not of the kind expected.

    Example:
        >>> isinstance(FileRefused("x"), ValueError)
        True
    """


# ---------------------------------------------------------------------- writing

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


# ---------------------------------------------------------------------- reading

def file_kind(mode: int) -> str:
    """What a ``st_mode`` is, in words (``"a regular file"``, ``"a FIFO"``, ``"a folder"``...).

    Example:
        >>> file_kind(os.stat("/dev/null").st_mode)
        'a character device'
    """
    return ("a regular file" if stat.S_ISREG(mode) else "a folder" if stat.S_ISDIR(mode) else "a FIFO"
            if stat.S_ISFIFO(mode) else "a character device" if stat.S_ISCHR(mode) else "a block device"
            if stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode) else "a special file")


def open_regular(path, what: str = "file", max_bytes: int = MAX_TORCH_FILE_BYTES):
    """``path`` opened for reading (binary) if it is a regular file of at most ``max_bytes``.

    The file is opened without blocking (a FIFO with no writer does not hang) and checked
    on the open descriptor. Raises ``FileNotFoundError`` (no such file), ``OSError``
    (cannot be read), or :class:`FileRefused`: ``PATH: a WHAT must be a regular file,
    not a FIFO`` (or a folder, a device...), or larger than ``max_bytes``.

    Example:
        >>> open_regular("/dev/zero", "checkpoint")
        Traceback (most recent call last):
        ...
        iql_torch.core.files.FileRefused: /dev/zero: a checkpoint must be a regular file, not a character device
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except IsADirectoryError:
        raise FileRefused(f"{path}: a {what} must be a regular file, not a folder") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileRefused(f"{path}: a {what} must be a regular file, not {file_kind(st.st_mode)}")
        if st.st_size > max_bytes:
            raise FileRefused(f"{path}: a {what} must be at most {max_bytes} bytes; this one has {st.st_size}")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        f = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    return f


def load_torch_file(path, what: str = "torch file", max_bytes: int = MAX_TORCH_FILE_BYTES, map_location="cpu"):
    """What ``torch.load(path, weights_only=True)`` reads: tensors and plain containers (on
    ``map_location``; None: where they were saved).

    Only a regular file is read (:func:`open_regular`). Nothing in the file runs: a file that
    needs arbitrary unpickling (a pickled object of any class, in any of torch's formats or
    as a plain pickle) is refused with :class:`FileRefused` ``PATH: not a WHAT: it needs
    arbitrary unpickling (...), refused``; an unreadable or truncated file with
    ``PATH: not a readable WHAT (...)``.

    Example:
        >>> import pickle, tempfile
        >>> p = Path(tempfile.mkdtemp()) / "evil.pt"
        >>> _ = p.write_bytes(pickle.dumps(Path("x")))
        >>> load_torch_file(p, "checkpoint")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.core.files.FileRefused: ...evil.pt: not a checkpoint: it needs arbitrary unpickling (...), refused
    """
    import torch  # here, not at the top: writing and opening files stays torch-free (the command line's start)

    with open_regular(path, what, max_bytes) as f:
        head = f.read(2)
        f.seek(0)
        try:
            with warnings.catch_warnings():  # torch's note on a pickle protocol it did not write
                warnings.simplefilter("ignore", UserWarning)
                return torch.load(f, map_location=map_location, weights_only=True)
        except Exception as e:  # noqa: BLE001 - torch raises many types for a foreign or damaged file
            text = str(e)
            why = _unsafe_reason(text, head)
            if why is not None:
                raise FileRefused(f"{path}: not a {what}: it needs arbitrary unpickling ({why}), refused") from None
            first = text.strip().splitlines()[0] if text.strip() else ""
            if "Weights only load failed" in text:
                first = "not a file torch wrote"
            raise FileRefused(f"{path}: not a readable {what} ({type(e).__name__}: {first})") from None


def _unsafe_reason(text: str, head: bytes) -> "str | None":
    """What in a file the weights-only load refused, if the file asks for code (None: it is merely unreadable)."""
    for line in text.splitlines():
        line = line.strip()
        if "GLOBAL" in line or line.lower().startswith("unsupported global"):
            return line.rstrip(".")[:200]
    if "Weights only load failed" in text and head[:1] == b"\x80":  # a pickle stream the safe loader cannot read
        return "a pickle of objects, not of plain data"
    return None

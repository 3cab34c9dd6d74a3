"""Config files for the command line: read TOML (or YAML), write TOML.

A config file is a flat table of option names (dashes or underscores, as on the command
line without the ``--``) and values; it may also hold one table per command
(``[reproduce]``, ``[train]``, ``[bench-maps]``) whose keys override the flat ones for
that command. Precedence is always: built-in defaults < config file < explicit flags.

TOML is read with :mod:`tomllib` (``tomli`` on Python 3.10). YAML (``.yaml`` / ``.yml``)
is read only if PyYAML is importable. :func:`dump_toml` is a tiny writer for the flat or
one-level-nested dicts the CLI saves as ``config.toml`` (no extra dependency).

Example:
    >>> text = dump_toml({"seeds": 30, "algos": ["cql", "iql"], "alpha": 0.1, "start": None})
    >>> print(text, end="")
    seeds = 30
    algos = ["cql", "iql"]
    alpha = 0.1
    # start = (not set)
    >>> loads_toml(text)
    {'seeds': 30, 'algos': ['cql', 'iql'], 'alpha': 0.1}
"""

from __future__ import annotations

import math
import os
import re
import stat
import sys
from pathlib import Path
from typing import Any, Mapping

from iql_torch.core.files import write_atomic

if sys.version_info >= (3, 11):
    import tomllib as _toml
else:  # pragma: no cover - Python 3.10
    try:
        import tomli as _toml
    except ImportError:  # pragma: no cover
        _toml = None

__all__ = ["ConfigError", "MAX_CONFIG_BYTES", "MAX_CONFIG_DEPTH", "check_depth", "read_config_bytes", "load_config_file", "loads_toml", "dump_toml", "write_toml", "section_for", "normalise_keys"]


class ConfigError(ValueError):
    """A config file that cannot be used: unreadable as TOML/YAML, not a table of options,
    or (raised by :func:`iql_torch.cli.resolve_options`) an unknown option or a bad value.

    A ValueError, so ``except ValueError`` still catches it; the CLI prints it as one line.

    Example:
        >>> loads_toml("seeds = = 3")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.experiments.configfile.ConfigError: invalid TOML: ...
    """


def loads_toml(text: str) -> dict:
    """Parse TOML text (:class:`ConfigError` with the parser's message on bad input).

    Example:
        >>> loads_toml('a = 1\\n[b]\\nc = "x"')
        {'a': 1, 'b': {'c': 'x'}}
    """
    if _toml is None:  # pragma: no cover
        raise ConfigError("reading TOML on Python 3.10 needs tomli: pip install tomli")
    try:
        return _toml.loads(text)
    except _toml.TOMLDecodeError as e:
        raise ConfigError(f"invalid TOML: {e}") from None
    except RecursionError:  # the parser recurses into nested arrays and inline tables
        raise ConfigError(f"invalid TOML: nested more than {MAX_CONFIG_DEPTH} levels deep") from None


#: the deepest nesting of tables and arrays a config file may hold (an option is a value, a list or a table of them)
MAX_CONFIG_DEPTH = 16


def check_depth(data, max_depth: int = MAX_CONFIG_DEPTH) -> None:
    """ConfigError where ``data`` nests dicts and lists more than ``max_depth`` levels deep (looked at without recursion).

    Example:
        >>> check_depth({"a": [[1]]}), check_depth({"a": [[1]]}, 2)
        Traceback (most recent call last):
        ...
        iql_torch.experiments.configfile.ConfigError: nested more than 2 levels deep
    """
    todo = [(data, 0)]
    while todo:
        v, d = todo.pop()
        if isinstance(v, (dict, list, tuple)):
            if d >= max_depth:
                raise ConfigError(f"nested more than {max_depth} levels deep")
            todo += [(x, d + 1) for x in (v.values() if isinstance(v, dict) else v)]


#: the largest config file read (a config file is a few lines; this stops /dev/zero-like inputs)
MAX_CONFIG_BYTES = 1 << 20


def read_config_bytes(path: str | os.PathLike) -> bytes:
    """The bytes of a config file: a regular file (not a FIFO, device or folder) of at most
    :data:`MAX_CONFIG_BYTES`, so a wrong path fails at once instead of blocking or filling memory.

    Raises:
        OSError: the file cannot be read. ConfigError: not a regular file, or too large.

    Example:
        >>> read_config_bytes("/dev/zero")
        Traceback (most recent call last):
        ...
        iql_torch.experiments.configfile.ConfigError: /dev/zero: a config file must be a regular file, not a character device
    """
    path = Path(path)
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        kind = ("a folder" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a character device" if stat.S_ISCHR(st.st_mode) else "a block device"
                if stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "a special file")
        raise ConfigError(f"{path}: a config file must be a regular file, not {kind}")
    with open(path, "rb") as f:
        data = f.read(MAX_CONFIG_BYTES + 1)
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{path}: a config file must be at most {MAX_CONFIG_BYTES} bytes")
    return data


def load_config_file(path: str | os.PathLike) -> dict:
    """Read a config file into a dict: TOML, or YAML for ``.yaml`` / ``.yml`` names.

    Raises:
        OSError: the file cannot be read.
        ConfigError: it is not a regular file (:func:`read_config_bytes`), not UTF-8 text, it does not parse, its top level is not a
            table, or it is YAML and PyYAML is not installed.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "c.toml"
        >>> _ = p.write_text("seeds = 3\\n")
        >>> load_config_file(p)
        {'seeds': 3}
    """
    path = Path(path)
    try:
        text = read_config_bytes(path).decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a UTF-8 text file ({e.reason} at byte {e.start})") from None
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise ConfigError(f"{path}: reading YAML needs PyYAML (pip install pyyaml); or write the config as TOML") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: invalid YAML: {str(e).splitlines()[0]}") from None
        except RecursionError:
            raise ConfigError(f"{path}: invalid YAML: nested more than {MAX_CONFIG_DEPTH} levels deep") from None
        data = {} if data is None else data
    else:
        try:
            data = loads_toml(text)
        except ConfigError as e:
            raise ConfigError(f"{path}: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level of a config file must be a table of options, got {type(data).__name__}")
    try:
        check_depth(data)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
    return data


def normalise_keys(table: Mapping[str, Any]) -> dict:
    """Option names with dashes turned into underscores (``q-init`` -> ``q_init``).

    Example:
        >>> normalise_keys({"q-init": -1.0, "max_steps": 9})
        {'q_init': -1.0, 'max_steps': 9}
    """
    return {str(k).replace("-", "_"): v for k, v in table.items()}


def section_for(data: Mapping[str, Any], command: str, commands: "set[str] | frozenset[str]" = frozenset()) -> dict:
    """The options a config file gives one command: its flat keys, overridden by ``[command]``.

    Tables named after other ``commands`` are dropped; any other table is kept as a value.

    Example:
        >>> section_for({"seeds": 30, "train": {"seeds": 2}, "reproduce": {"seeds": 5}}, "train", {"train", "reproduce"})
        {'seeds': 2}
    """
    names = {c.replace("-", "_") for c in commands} | {command.replace("-", "_")}
    flat = {k: v for k, v in normalise_keys(data).items() if not (k in names and isinstance(v, dict))}
    own = normalise_keys(data).get(command.replace("-", "_"))
    if isinstance(own, dict):
        flat.update(normalise_keys(own))
    return flat


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else _string(k)


def _string(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, os.PathLike):
        return _string(os.fspath(v))
    if isinstance(v, (list, tuple)):
        if any(x is None for x in v):
            raise ValueError(f"TOML arrays cannot hold None: {v!r}")
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as a TOML value")


def dump_toml(data: Mapping[str, Any], header: str | None = None) -> str:
    """TOML text for a dict of scalars, lists and (one level of) nested dicts.

    ``None`` values have no TOML form and are written as a comment (``# key = (not
    set)``), so reading the file back leaves them at their defaults. ``header`` lines
    are written as comments first.

    Example:
        >>> print(dump_toml({"a": 1, "t": {"b": True, "c": "x"}}, header="effective config"), end="")
        # effective config
        a = 1
        <BLANKLINE>
        [t]
        b = true
        c = "x"
    """
    lines: list[str] = []
    if header:
        lines += [f"# {h}" if h else "#" for h in header.splitlines()]
    tables = []
    for k, v in data.items():
        if isinstance(v, Mapping):
            tables.append((k, v))
        elif v is None:
            lines.append(f"# {_key(str(k))} = (not set)")
        else:
            lines.append(f"{_key(str(k))} = {_value(v)}")
    for name, table in tables:
        lines += ["", f"[{_key(str(name))}]"]
        for k, v in table.items():
            if isinstance(v, Mapping):
                raise TypeError(f"dump_toml writes one level of tables; [{name}].{k} is a table")
            if v is None:
                lines.append(f"# {_key(str(k))} = (not set)")
            else:
                lines.append(f"{_key(str(k))} = {_value(v)}")
    return "\n".join(lines) + "\n"


def write_toml(path: str | os.PathLike, data: Mapping[str, Any], header: str | None = None) -> Path:
    """Write :func:`dump_toml` output to ``path`` (atomically: a temporary file, then a rename).

    Example:
        >>> import tempfile, pathlib
        >>> p = write_toml(pathlib.Path(tempfile.mkdtemp()) / "c.toml", {"x": 1.5})
        >>> p.read_text()
        'x = 1.5\\n'
    """
    return write_atomic(path, dump_toml(data, header))

"""The command line's value converters and :class:`Opt`, one option's description.

Each converter accepts a command-line string or a value from a config file; ``conv.kind``
says which TOML types a config file may give (numbers must be numbers there, not strings).
:mod:`~iql_torch.cli.options` builds every command's option table from these.

Example:
    >>> int_value(1)("3"), float_value(0.0, 1.0)("0.5"), choice_value("mlp", "onehot")("mlp")
    (3, 0.5, 'mlp')
"""

from __future__ import annotations

import argparse
import math
import os
import re
from dataclasses import dataclass
from typing import Any, Callable

from iql_torch.core.numeric import float32_problem

__all__ = ["INT64_MIN", "INT64_MAX", "Opt", "int_value", "float_value", "choice_value", "xy_value",
           "names_value", "indices_value", "str_value", "path_value", "pool_value", "device_value", "bool_value",
           "neural_value", "spec_value"]


# Each accepts a command-line string or a value from a config file; ``conv.kind`` says which
# TOML types a config file may give (numbers must be numbers there, not strings).
#: the range of every integer option: what the int64 tensors and the native code hold
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


def _ascii(v, want: str):
    """``v`` unchanged, unless it is text with non-ASCII characters (``int()`` takes ``"٣"`` for 3)."""
    if isinstance(v, str) and not v.isascii():
        raise argparse.ArgumentTypeError(f"expected {want} in ASCII digits, got {v!r}")
    return v


def int_value(lo: int | None = None, hi: int = INT64_MAX):
    lo_ = INT64_MIN if lo is None else lo

    def conv(v):
        if isinstance(v, bool) or isinstance(v, float):
            raise argparse.ArgumentTypeError(f"expected an integer, got {v!r}")
        try:
            x = int(_ascii(v, "an integer"))
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected an integer, got {v!r}") from None
        if x < lo_:
            raise argparse.ArgumentTypeError(f"must be >= {lo_}, got {x}")
        if x > hi:
            raise argparse.ArgumentTypeError(f"must be <= {hi}, got {x}")
        return x

    conv.__name__ = "int"
    conv.kind = "int"
    return conv


def float_value(lo: float | None = None, hi: float | None = None, lo_open: bool = False, f32: bool = True):
    """A number in [lo, hi] (``lo_open``: (lo, hi]); ``f32``: one that a float32 tensor holds (no overflow to inf, no
    nonzero value flushed to 0), as every learning setting becomes one.

    Example:
        >>> float_value(0.0, 1.0)("1e-46")
        Traceback (most recent call last):
        ...
        argparse.ArgumentTypeError: 1e-46 is too small for float32 (nonzero values below 1.2e-38 become 0 or denormal)
    """
    def conv(v):
        if isinstance(v, bool):
            raise argparse.ArgumentTypeError(f"expected a number, got {v!r}")
        try:
            x = float(_ascii(v, "a number"))
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected a number, got {v!r}") from None
        if not math.isfinite(x):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {v!r}")
        if (lo is not None and (x < lo or (lo_open and x == lo))) or (hi is not None and x > hi):
            rng = f"{'(' if lo_open else '['}{lo}, {hi}]"
            raise argparse.ArgumentTypeError(f"must lie in {rng}, got {v!r}")
        why = float32_problem(x) if f32 else None
        if why:
            raise argparse.ArgumentTypeError(f"{v} is {why}")
        return x

    conv.__name__ = "float"
    conv.kind = "float"
    return conv


def choice_value(*choices: str):
    def conv(v):
        if not isinstance(v, str) or v not in choices:
            raise argparse.ArgumentTypeError(f"choose from {', '.join(choices)}; got {v!r}")
        return v

    conv.__name__ = "choice"
    conv.choices = choices  # --help lists them
    return conv


def xy_value(v):
    """``"X,Y"`` or ``[x, y]`` -> (x, y)."""
    parts = _ascii(v, "a cell X,Y").replace(" ", "").split(",") if isinstance(v, str) else v
    try:  # a list (a config file's) holds two integers, not strings
        if not isinstance(parts, (list, tuple)) or len(parts) != 2 or any(isinstance(p, (bool, float)) for p in parts) \
                or (not isinstance(v, str) and not all(isinstance(p, int) for p in parts)):
            raise ValueError
        x, y = int(parts[0]), int(parts[1])
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected a cell X,Y (two integers), got {v!r}") from None
    if not all(INT64_MIN <= c <= INT64_MAX for c in (x, y)):
        raise argparse.ArgumentTypeError(f"a cell's coordinates must fit in int64, got {v!r}")
    return x, y


def point_value(v):
    """``"X,Y"`` or ``[x, y]`` -> (x, y): a point in metres (two finite numbers).

    Example:
        >>> point_value("-1.5, 2"), point_value([0, 0.25])
        ((-1.5, 2.0), (0.0, 0.25))
    """
    parts = _ascii(v, "a point X,Y").split(",") if isinstance(v, str) else v
    try:
        if not isinstance(parts, (list, tuple)) or len(parts) != 2 or any(isinstance(p, bool) for p in parts):
            raise ValueError
        x, y = (float(p.strip()) if isinstance(p, str) else float(p) for p in parts)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected a point X,Y in metres (two numbers), got {v!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"a point's coordinates must be finite, got {v!r}")
    return x, y


def names_value(v):
    """``"a,b"`` or ``["a", "b"]`` -> ("a", "b")."""
    items = [s.strip() for s in v.split(",")] if isinstance(v, str) else v
    if not isinstance(items, (list, tuple)) or not items or not all(isinstance(s, str) and s for s in items):
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {v!r}")
    return tuple(items)


def indices_value(v):
    """``"0,3"``, ``3`` or ``[0, 3]`` -> (0, 3): env indices (ints >= 0)."""
    items = [s.strip() for s in _ascii(v, "env indices").split(",")] if isinstance(v, str) else \
        [v] if isinstance(v, int) else v
    try:
        if not isinstance(items, (list, tuple)) or not items or any(isinstance(i, (bool, float)) for i in items) or \
                (not isinstance(v, str) and not all(isinstance(i, int) for i in items)):
            raise ValueError
        out = tuple(int(i) for i in items)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected comma-separated env indices, got {v!r}") from None
    if any(i < 0 for i in out):
        raise argparse.ArgumentTypeError(f"env indices must be >= 0, got {v!r}")
    return out


def str_value(v):
    """A non-empty string (a name, or a path: see :func:`path_value`)."""
    if not isinstance(v, (str, os.PathLike)):
        raise argparse.ArgumentTypeError(f"expected a string, got {v!r}")
    if not os.fspath(v).strip():
        raise argparse.ArgumentTypeError(f"an empty value, got {os.fspath(v)!r}")
    return os.fspath(v)


def path_value(v):
    """A file or folder path: a non-empty string (``""`` would mean the current folder, or nowhere).

    Example:
        >>> path_value("")
        Traceback (most recent call last):
        ...
        argparse.ArgumentTypeError: an empty path
    """
    if isinstance(v, (str, os.PathLike)) and not os.fspath(v).strip():
        raise argparse.ArgumentTypeError("an empty path" if not os.fspath(v) else f"an empty path: {os.fspath(v)!r}")
    return str_value(v)


def pool_value(v):
    """A map pool spec (``--pool``): ``random:HxW:DENSITY`` is checked here, a folder or files when read."""
    v = path_value(v)
    if v.startswith("random:"):
        from iql_torch.world import random_pool_spec

        try:
            random_pool_spec(v)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return v


def device_value(v):
    """A torch device string that exists here (``cpu``, ``cuda``, ``cuda:1``, ``mps``); torch loads only to
    ask whether a CUDA or MPS device is there."""
    if not isinstance(v, str):
        raise argparse.ArgumentTypeError(f"expected a device name, got {v!r}")
    m = _DEVICE.match(v)
    if m is None:
        raise argparse.ArgumentTypeError(f"unknown device {v!r} (use cpu, cuda, cuda:N or mps)")
    kind, index = m.group(1), m.group(2)
    if kind == "cpu":
        return v
    import torch

    if kind == "cuda":
        if not torch.cuda.is_available():
            raise argparse.ArgumentTypeError(f"{v!r}: CUDA is not available in this torch build or machine")
        if index is not None and int(index) >= torch.cuda.device_count():
            raise argparse.ArgumentTypeError(f"{v!r}: only {torch.cuda.device_count()} CUDA device(s) here")
    elif not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise argparse.ArgumentTypeError(f"{v!r}: MPS is not available here")
    return v


#: the devices the command line takes: cpu, cuda or mps, each with an optional index
_DEVICE = re.compile(r"^(cpu|cuda|mps)(?::(\d+))?$")


def bool_value(v):
    if isinstance(v, bool):
        return v
    raise argparse.ArgumentTypeError(f"expected true or false, got {v!r}")


def spec_value(spec, name: str):
    """The converter of a declared setting (:func:`~iql_torch.core.schema.setting`): a command-line
    word, or a config file's value (``conv.from_config``: numbers must be numbers there), checked
    as its settings class checks it, with the same message.

    Example:
        >>> from iql_torch.learn import AlgoConfig
        >>> from iql_torch.core.schema import spec_of
        >>> conv = spec_value(spec_of(AlgoConfig, "alpha"), "alpha")
        >>> conv("0.5"), conv.kind
        (0.5, 'float')
        >>> conv.from_config("0.5")
        Traceback (most recent call last):
        ...
        argparse.ArgumentTypeError: alpha must be a number in (0, 1], got the string '0.5'
    """
    from iql_torch.core.schema import SettingError, check_value

    def check(v, text):
        try:
            return check_value(spec, name, v, text=text)
        except SettingError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    def conv(v):
        return check(v, isinstance(v, str))

    conv.from_config = lambda v: check(v, False)
    conv.__name__ = conv.kind = spec.kind
    if spec.choices and not spec.metavar:
        conv.choices = spec.choices  # --help lists them (a metavar such as none|octile|exact already does)
    return conv


# ----------------------------------------------------------------------------- options
@dataclass
class Opt:
    """One option: its flag, converter, default and help (``flag_only``: a store_true switch).

    Example:
        >>> o = Opt("--q-init", float, 0.0, "initial Q value")
        >>> o.dest, o.conv("-1")
        ('q_init', -1.0)
    """

    flag: str
    conv: Callable[[Any], Any]
    default: Any
    help: str
    flag_only: bool = False  # a store_true switch
    hidden: bool = False
    metavar: str | None = None
    config: bool = True  # may come from a config file

    @property
    def dest(self) -> str:
        """The option's key in the options dict and in config files (``--q-init`` -> ``q_init``).

        Example:
            >>> Opt("--max-steps", int, None, "step cap").dest
            'max_steps'
        """
        return self.flag.lstrip("-").replace("-", "_")



def neural_value(kind: str):
    """Converters of train-neural's own value kinds: ``"sizes"`` (layer sizes), ``"target"``, ``"moves"`` (4 or 8)."""
    def conv(v):
        if kind == "moves":
            x = int_value()(v)
            if x not in (4, 8):
                raise argparse.ArgumentTypeError(f"choose from 4, 8; got {v!r}")
            return x
        if kind == "target":  # an int >= 1 (hard update every n) or a float in (0, 1) (soft update tau)
            x = float_value(0.0, lo_open=True)(v)
            if x >= 1 and not x.is_integer():
                raise argparse.ArgumentTypeError(f"an int >= 1 (hard update) or a float in (0, 1) (tau), got {v!r}")
            return int(x) if x >= 1 else x
        parts = _ascii(v, "integers").replace(" ", "").split(",") if isinstance(v, str) else v  # "128,128"
        try:
            if not isinstance(parts, (list, tuple)) or not parts or any(isinstance(p, (bool, float)) for p in parts) \
                    or (not isinstance(v, str) and not all(isinstance(p, int) for p in parts)):
                raise ValueError
            out = tuple(int(p) for p in parts)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {v!r}") from None
        if any(h < 1 for h in out):
            raise argparse.ArgumentTypeError(f"layer sizes must be >= 1, got {v!r}")
        return out

    conv.__name__ = "int"
    if kind == "moves":
        conv.kind = "int"
        conv.choices = (4, 8)  # --help lists them
    return conv



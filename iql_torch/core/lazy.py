"""A package's public names loaded on first use (stdlib only).

A room's ``__init__`` lists which of its modules defines each name; a name's module is
imported the first time the name is read, so importing a torch-free name (a settings
dataclass, a table of choices) does not import the room's tensor modules.

Example:
    >>> getattr_, dir_, all_ = lazy_names("json", {"decoder": ("JSONDecodeError",)})
    >>> all_, getattr_("JSONDecodeError").__name__
    (['JSONDecodeError'], 'JSONDecodeError')
    >>> lazy_names("json", {"decoder": {"Error": "JSONDecodeError"}})[0]("Error").__name__
    'JSONDecodeError'
"""

from __future__ import annotations

import importlib
import sys
from typing import Callable, Mapping, Sequence

__all__ = ["lazy_names"]


def lazy_names(package: str, table: Mapping[str, "Sequence[str] | Mapping[str, str]"]) -> tuple[Callable, Callable,
                                                                                               list[str]]:
    """``(__getattr__, __dir__, __all__)`` for ``package``, whose module ``table[m]``'s names are read
    from ``package.m`` on first use (and then kept in the package's namespace); a mapping
    ``{public name: the module's name}`` in place of the names renames them, and a dotted
    ``m`` (``"iql_torch.core.files"``) names a module outside the package.

    Example:
        >>> getattr_, _, _ = lazy_names("json", {"decoder": ("JSONDecodeError",)})
        >>> getattr_("nothing")
        Traceback (most recent call last):
        ...
        AttributeError: module 'json' has no attribute 'nothing'
    """
    where = {name: (module, names[name] if isinstance(names, Mapping) else name)
             for module, names in table.items() for name in names}

    def __getattr__(name: str):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module, attr = where[name]
        value = getattr(importlib.import_module(module if "." in module else f"{package}.{module}"), attr)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__, list(where)

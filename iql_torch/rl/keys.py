"""Configurable tensordict keys for the modules, transforms and learner of this room.

Every piece reads and writes a fixed list of *roles* (``"observation"``, ``"visits"``,
...). By default the key of a role is its name; like TorchRL's own modules and
transforms (``RewardSum(in_keys=..., out_keys=...)``), each piece takes ``in_keys`` /
``out_keys`` to rename them: a sequence with one key per role, in the documented order,
or -- to rename a few -- a mapping from role names to keys. (A single string counts as
a one-key sequence; a nested key goes inside the sequence: ``[("stats", "visits")]``.)
"""

from __future__ import annotations

from typing import Mapping, Sequence

from tensordict.utils import NestedKey, unravel_key

__all__ = ["resolve_keys", "require_keys"]


def resolve_keys(roles: Sequence[str], keys: "Sequence[NestedKey] | Mapping[str, NestedKey] | None",
                 what: str) -> list[NestedKey]:
    """The key of each role in ``roles`` given ``keys`` (None, a sequence or a mapping).

    Raises ``ValueError`` (naming ``what``) for a sequence of the wrong length or a mapping
    with unknown roles.

    Example:
        >>> resolve_keys(("observation", "visits"), None, "in_keys")
        ['observation', 'visits']
        >>> resolve_keys(("observation", "visits"), {"visits": "n_visits"}, "in_keys")
        ['observation', 'n_visits']
        >>> resolve_keys(("observation", "visits"), ["cell", ("stats", "visits")], "in_keys")
        ['cell', ('stats', 'visits')]
        >>> resolve_keys(("observation",), {"obs": "x"}, "in_keys")
        Traceback (most recent call last):
        ...
        ValueError: in_keys: unknown roles ['obs'] (the roles are ['observation'])
    """
    if keys is None:
        return list(roles)
    if isinstance(keys, Mapping):
        unknown = sorted(set(keys) - set(roles))
        if unknown:
            raise ValueError(f"{what}: unknown roles {unknown} (the roles are {list(roles)})")
        return [unravel_key(keys.get(r, r)) for r in roles]
    keys = [keys] if isinstance(keys, str) else list(keys)  # a nested key goes in a list: [("a", "b")]
    if len(keys) != len(roles):
        raise ValueError(f"{what}: expected {len(roles)} keys, one for each of {list(roles)}, got {len(keys)}: {keys}")
    return [unravel_key(k) for k in keys]


def require_keys(td, keys: Sequence[NestedKey], module: str, writer: "str | Mapping[NestedKey, str] | None" = None) -> None:
    """Raise a ``KeyError`` naming the first of ``keys`` missing from ``td``, ``module`` and who writes it.

    ``writer``: the piece that writes the keys (one name, or a mapping key -> name); the
    message then says to add it.

    Example:
        >>> from tensordict import TensorDict
        >>> require_keys(TensorDict({"visits": 1}), ["visits"], "StagedExploration")
        >>> require_keys(TensorDict({}), ["visits"], "StagedExploration", writer="EpisodeTracking")
        Traceback (most recent call last):
        ...
        KeyError: "StagedExploration needs key 'visits' (written by EpisodeTracking): add EpisodeTracking to the env's transforms"
    """
    for key in keys:
        if td.get(key, None) is None:
            who = writer.get(key) if isinstance(writer, Mapping) else writer
            shown = key if isinstance(key, str) else tuple(key)
            if who is None:
                raise KeyError(f"{module} needs key {shown!r}, which the tensordict lacks")
            if who == "EpisodeTracking":
                hint = "add EpisodeTracking to the env's transforms"
            elif who == "GridWorldEnv":
                hint = "pass what a GridWorldEnv's reset/step (or a collector) produced"
            else:
                hint = f"run it before {module}"
            raise KeyError(f"{module} needs key {shown!r} (written by {who}): {hint}")

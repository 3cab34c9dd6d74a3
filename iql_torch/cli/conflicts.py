"""Options that cannot be given together, and options that apply only with another:
:data:`CONFLICTS`, :data:`NEEDS` and :func:`check_conflicts` (what
:func:`~iql_torch.cli.resolve_options` checks after merging flags and config file).

Example:
    >>> check_conflicts("evaluate", {"pad", "map"})
    Traceback (most recent call last):
    ...
    ValueError: --pad applies to --pool only: with --map/--scen each scenario row is one episode
"""

from __future__ import annotations

from iql_torch.experiments import ConfigError

__all__ = ["CONFLICTS", "NEEDS", "check_conflicts"]

_XY_CONFLICTS = [(f"{k}_xy", (k,), f"--{k}-xy gives the {k} in metres, --{k} as a cell") for k in ("start", "goal")]
#: per command, options that cannot be given together (one of them would be ignored): (option, others, why)
CONFLICTS = {
    "train": [("row", ("start", "goal"), "--row picks a scenario row, --start/--goal give the cells themselves"),
              ("scen", ("start", "goal"), "--scen gives the cells of its --row")] + _XY_CONFLICTS + [
              (k, ("start_xy", "goal_xy"), "--start-xy/--goal-xy give the endpoints themselves") for k in ("row", "scen")],
    "demo": _XY_CONFLICTS,
    "bench-maps": [("figures", ("maps",), "--figures draws the rows of one map; --maps runs several")],
    "train-neural": [("pool", ("map", "scen", "n_train", "pairs_seed"), "a pool draws its own maps and pairs")],
}
#: per command, options that apply only together with another: (option, the one it needs, why)
NEEDS = {
    "evaluate": [(k, "pool", "with --map/--scen each scenario row is one episode") for k in ("pad", "episodes", "seed")],
}


def check_conflicts(command: str, given: "set[str]", from_file: "list[str]" = (), config_path: str | None = None) -> None:
    """ValueError where the options ``given`` (flags or config keys) hold a :data:`CONFLICTS` pair or
    lack what a :data:`NEEDS` option needs; a :class:`~iql_torch.experiments.ConfigError` naming
    ``config_path`` where one of the options involved came from the config file (``from_file``).

    Example:
        >>> check_conflicts("train", {"row", "start"})
        Traceback (most recent call last):
        ...
        ValueError: --row and --start cannot be given together: --row picks a scenario row, --start/--goal give the cells themselves
    """
    def name(k):
        return f"--{k.replace('_', '-')}" + (" (from the config file)" if k in from_file else "")

    def refuse(keys, text):
        if config_path is not None and any(k in from_file for k in keys):
            raise ConfigError(f"{config_path}: {text}")
        raise ValueError(text)

    for k, others, why in CONFLICTS.get(command, ()):
        hit = [o for o in others if o in given]
        if k in given and hit:
            refuse((k, hit[0]), f"{name(k)} and {name(hit[0])} cannot be given together: {why}")
    for k, need, why in NEEDS.get(command, ()):
        if k in given and need not in given:
            refuse((k,), f"{name(k)} applies to --{need} only: {why}")

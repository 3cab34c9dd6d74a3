"""The maps and scenario files shipped with the library (the ``envs/`` folder) and how
a map finds its scenario file. Only :func:`load_shipped` loads torch (the names, paths and
:func:`check_map_spec` serve the command line's argument checks without it).

Example:
    >>> m, scen = load_shipped("empty-8-8")
    >>> (m.n_free, shipped_path("empty-8-8").name, scenario_file_beside(shipped_path("empty-8-8")).name)
    (64, 'empty-8-8.map', 'empty-8-8-even-1.scen')
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .gridmap import GridMap
    from .scenarios import Scenario

__all__ = ["shipped_names", "shipped_ros_maps", "shipped_path", "scenario_file_beside", "check_map_spec",
           "resolve_scen", "load_shipped"]


def _shipped_dirs() -> list[Path]:
    dirs: list[Path] = []
    source = Path(__file__).resolve().parents[2] / "envs"  # the checkout: iql_torch/world/shipped.py -> envs/
    if source.is_dir():
        dirs.append(source)
    try:
        res = importlib.resources.files("iql_torch._envs")
    except (ModuleNotFoundError, TypeError):
        res = None
    if res is not None:
        try:
            installed = Path(str(res))
        except (TypeError, ValueError):
            installed = None
        if installed is not None and installed.is_dir() and installed.resolve() not in [d.resolve() for d in dirs]:
            dirs.append(installed)
    return dirs


def shipped_names() -> list[str]:
    """Names of the shipped maps (stems) and scenario files (full names), sorted.

    Example:
        >>> "paper-25-25" in shipped_names()
        True
    """
    names: set[str] = set()
    for d in _shipped_dirs():
        for p in d.iterdir():
            if p.suffix == ".map":
                names.add(p.stem)
            elif p.suffix == ".scen":
                names.add(p.name)
    return sorted(names)


def shipped_ros_maps() -> list[str]:
    """Stems of the shipped ROS maps (``.yaml`` + image), sorted.

    Example:
        >>> shipped_ros_maps()
        ['nav2-depot', 'turtlebot3-world']
    """
    return sorted({p.stem for d in _shipped_dirs() for p in d.iterdir() if p.suffix == ".yaml"})


def shipped_path(name: str) -> Path:
    """Path of a file shipped with the library (the ``envs/`` folder).

    ``name`` is a map stem (``"paper-25-25"`` -> its ``.map``; a ROS map's stem,
    ``"turtlebot3-world"``, -> its ``.yaml``) or a full file name
    (``"random-32-32-10-random-1.scen"``).  Looks in the source checkout's
    ``envs/`` first, then in the installed package ``iql_torch._envs``.  Raises
    FileNotFoundError listing the available names.

    Example:
        >>> shipped_path("maze-32-32-2").name
        'maze-32-32-2.map'
    """
    full = Path(name).suffix in (".map", ".scen", ".md", ".txt", ".yaml", ".pgm")
    candidates = [name] if full else [name + ".map", name + ".yaml", name]
    for d in _shipped_dirs():
        for c in candidates:
            p = d / c
            if p.is_file():
                return p
    raise FileNotFoundError(f"no shipped map or scenario named {name!r}; available: {', '.join(shipped_names())}")


def scenario_file_beside(map_path) -> Path | None:
    """The scenario file that goes with a map file, or None.

    Looks next to the map for ``<stem>.scen``, ``<stem>.map.scen``, ``<stem>-random-1.scen``
    and ``<stem>-even-1.scen``, in that order (Moving AI's and this library's names).

    Example:
        >>> scenario_file_beside(shipped_path("empty-8-8.map")).name
        'empty-8-8-even-1.scen'
    """
    path = Path(map_path)
    stem = path.stem if path.suffix == ".map" else path.name
    for name in (f"{stem}.scen", f"{stem}.map.scen", f"{stem}-random-1.scen", f"{stem}-even-1.scen"):
        candidate = path.with_name(name)
        if candidate.is_file():
            return candidate
    return None


def check_map_spec(spec) -> None:
    """Raise FileNotFoundError, naming the shipped maps, unless ``spec`` is an existing file or a
    shipped map's name (a ``.map`` stem or a ROS map's stem); a name with a map suffix or a
    path separator is a path. Loads nothing.

    Example:
        >>> check_map_spec("empty-8-8")
        >>> check_map_spec("nope")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        FileNotFoundError: map 'nope' is neither an existing file nor a shipped map (shipped: Boston_2_256, ...
    """
    s = os.fspath(spec)
    p = Path(s)
    if p.is_file():
        return
    if not (p.suffix in (".map", ".txt", ".ascii", ".yaml", ".yml") or os.sep in s or "/" in s):
        if any((d / f"{s}.map").is_file() or (d / f"{s}.yaml").is_file() for d in _shipped_dirs()):
            return
    raise FileNotFoundError(
        f"map {s!r} is neither an existing file nor a shipped map (shipped: "
        f"{', '.join(n for n in shipped_names() if not n.endswith('.scen'))}; ROS maps: {', '.join(shipped_ros_maps())})"
    )


def resolve_scen(scen) -> Path:
    """The path of a scenario file given as a path or a shipped file name.

    Raises:
        FileNotFoundError: neither an existing file nor a shipped scenario file.

    Example:
        >>> resolve_scen("empty-8-8-even-1.scen").name
        'empty-8-8-even-1.scen'
    """
    p = Path(scen)
    if p.is_file():
        return p
    try:
        return shipped_path(str(scen))
    except FileNotFoundError:
        raise FileNotFoundError(f"no scenario file {scen}") from None


def load_shipped(name: str) -> tuple[GridMap, list[Scenario]]:
    """Load a shipped map and its scenarios.

    The scenarios come from the file :func:`scenario_file_beside` finds next to the map
    (an empty list if none), checked against the map.  A shipped ROS map (``.yaml``, not
    among :func:`shipped_names`, which lists the benchmark maps) has no scenarios.

    Example:
        >>> m, scen = load_shipped("random-32-32-10")
        >>> (m.name, len(scen) > 0, scen[0].map_stem)
        ('random-32-32-10', True, 'random-32-32-10')
        >>> m, scen = load_shipped("turtlebot3-world")
        >>> (m.width, m.height, m.resolution, m.origin, scen)
        (384, 384, 0.05, (-10.0, -10.0, 0.0), [])
    """
    from .loading import load_map
    from .scenarios import load_scenarios

    stem = name[: -len(".map")] if name.endswith(".map") else name
    try:
        map_path = shipped_path(stem + ".map")
    except FileNotFoundError:
        yaml = stem.endswith(".yaml") or any((d / f"{stem}.yaml").is_file() for d in _shipped_dirs())
        if name.endswith(".map") or not yaml:
            raise
        return load_map(shipped_path(stem if stem.endswith(".yaml") else stem + ".yaml")), []
    grid_map = load_map(map_path)
    scen_path = scenario_file_beside(map_path)
    return grid_map, ([] if scen_path is None else load_scenarios(scen_path, grid_map))

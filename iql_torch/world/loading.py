"""Reading map files: :func:`load_map` (every format, by its suffix or contents) and
:func:`load_ascii` (the ASCII format with its ``S``/``G`` markers).

Example:
    >>> m, start, goal = load_ascii("S.#\\n..G")
    >>> (m.height, m.width, start, goal)
    (2, 3, (0, 0), (2, 1))
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence, Union

from .formats import _is_ascii_file, _parse_ascii, _parse_movingai
from .gridmap import GridMap
from .ros import ROS_SUFFIXES, load_ros_map

__all__ = ["load_map", "load_ascii"]

PathLike = Union[str, Path]
Cell = tuple[int, int]


# --------------------------------------------------------------------- loading
def load_map(path: PathLike) -> GridMap:
    """Load a map file; ``name`` is the file stem.

    A ``.yaml`` / ``.yml`` file is a ROS map_server occupancy grid (its image read,
    unknown cells blocked, resolution and origin kept: :func:`~iql_torch.world.ros.load_ros_map`).
    Otherwise Moving AI format unless the file is ASCII: ``.txt``/``.ascii`` files, and
    files whose first non-blank line is not a ``type ...`` header (for ``.map``
    files: whose first line is already a row of ``.#@SG``).  Raises
    MapFormatError (file and line) on malformed input.  ASCII ``S``/``G`` markers
    are dropped; use :func:`load_ascii` to keep them.

    Example:
        >>> from iql_torch.world import shipped_path
        >>> m = load_map(shipped_path("empty-8-8"))
        >>> (m.name, m.height, m.width, m.n_free)
        ('empty-8-8', 8, 8, 64)
    """
    path = Path(path)
    if path.suffix.lower() in ROS_SUFFIXES:
        return load_ros_map(path)
    lines = path.read_text(encoding="utf-8-sig", errors="replace").splitlines()
    if _is_ascii_file(path, lines):
        return GridMap(_parse_ascii(lines, label=str(path))[0], name=path.stem)
    return GridMap(_parse_movingai(lines, label=str(path)), name=path.stem)


def load_ascii(path_or_text: Union[PathLike, Sequence[str]]) -> tuple[GridMap, Cell | None, Cell | None]:
    """Load the plain ASCII format; returns ``(grid_map, start, goal)``.

    ``start``/``goal`` are the ``S``/``G`` markers (``None`` if absent).  The
    argument is read as a file when it is a ``Path`` or a one-line string naming
    an existing file; a list of strings is taken as the rows; any other string
    is the map text itself.

    Example:
        >>> m, s, g = load_ascii(["; a comment", "S..", ".#G"])
        >>> (m.name, s, g, m.blocked_fraction)
        ('ascii', (0, 0), (2, 1), 0.16666666666666666)
    """
    if isinstance(path_or_text, (list, tuple)):
        lines, label, name = [str(s) for s in path_or_text], "ascii", "ascii"
    elif isinstance(path_or_text, Path) or (
        isinstance(path_or_text, str) and "\n" not in path_or_text and _is_file(path_or_text)
    ):
        path = Path(path_or_text)
        lines, label, name = path.read_text(encoding="utf-8-sig", errors="replace").splitlines(), str(path), path.stem
    else:
        lines, label, name = str(path_or_text).splitlines(), "ascii", "ascii"
    obstacles, start, goal = _parse_ascii(lines, label=label)
    return GridMap(obstacles, name=name), start, goal


def _is_file(text: str) -> bool:
    try:
        return Path(text).is_file()
    except (OSError, ValueError):
        return False

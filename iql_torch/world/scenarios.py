"""Benchmark scenarios: :class:`Scenario` rows of Moving AI ``.scen`` files, read and written.

Both styles are read: ``version 1`` (tab-separated) and the older ``version 1.0`` or
no-version-line (whitespace-separated) one; any other version is refused (its layout is
not known here). :func:`save_scenarios` writes ``version 1``.

Example:
    >>> import tempfile, os
    >>> sc = Scenario(0, "t.map", 3, 1, (0, 0), (2, 0), 2.0)
    >>> p = save_scenarios(os.path.join(tempfile.mkdtemp(), "t.scen"), [sc])
    >>> load_scenarios(p)[0].goal, sc.map_stem
    ((2, 0), 't')
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence, Union

from iql_torch.core.files import write_atomic
from iql_torch.core.numeric import ascii_float, ascii_int

from .errors import EndpointError, MapFormatError
from .gridmap import GridMap

__all__ = ["Scenario", "load_scenarios", "save_scenarios", "spread_rows"]

PathLike = Union[str, Path]
Cell = tuple[int, int]


@dataclass(frozen=True)
class Scenario:
    """One benchmark problem from a ``.scen`` file.

    ``map_name`` is the map field as written in the file (e.g. ``"arena.map"`` or
    ``"maps/dao/arena.map"``); ``start``/``goal`` are ``(x, y)``; ``optimal_length``
    is the octile no-corner-cutting shortest path length.

    Example:
        >>> from iql_torch.world import shipped_path
        >>> sc = load_scenarios(shipped_path("empty-8-8-even-1.scen"))[0]
        >>> (sc.map_name, sc.start, sc.goal, sc.optimal_length)
        ('empty-8-8.map', (0, 0), (1, 0), 1.0)
    """

    bucket: int
    map_name: str
    width: int
    height: int
    start: Cell
    goal: Cell
    optimal_length: float

    @property
    def map_stem(self) -> str:
        """The map file's stem (``"maps/dao/arena.map"`` -> ``"arena"``).

        Example:
            >>> Scenario(0, "maps\\\\dao\\\\arena.map", 2, 1, (0, 0), (1, 0), 1.0).map_stem
            'arena'
        """
        return Path(self.map_name.replace("\\", "/")).stem

    def to_line(self) -> str:
        """The scenario as a tab-separated ``version 1`` row (no newline).

        Example:
            >>> Scenario(0, "t.map", 2, 1, (0, 0), (1, 0), 1.0).to_line().split("\\t")
            ['0', 't.map', '2', '1', '0', '0', '1', '0', '1.00000000']
        """
        return "\t".join(
            [
                str(self.bucket),
                self.map_name,
                str(self.width),
                str(self.height),
                str(self.start[0]),
                str(self.start[1]),
                str(self.goal[0]),
                str(self.goal[1]),
                f"{self.optimal_length:.8f}",
            ]
        )


_SCEN_FIELDS = ("bucket", "map", "width", "height", "start_x", "start_y", "goal_x", "goal_y", "optimal_length")
_VERSION_RE = re.compile(r"^version\s+(\S+)\s*$", re.IGNORECASE)
#: the Moving AI scenario versions read, and whether each is tab-separated
_VERSIONS = {"1": True, "1.0": False}


def load_scenarios(path: PathLike, grid_map: GridMap | None = None) -> list[Scenario]:
    """Read a Moving AI ``.scen`` file (``version 1`` tab-separated, or the older
    ``version 1.0`` / no-version whitespace-separated style).

    Raises MapFormatError (file and line) for a wrong field count, non-numeric
    fields, non-positive sizes, negative or non-finite lengths, or coordinates
    outside the stated width/height.  With ``grid_map``, the stated size must
    match it (MapFormatError) and starts/goals must be free (EndpointError whose
    message names the file and line).

    Example:
        >>> from iql_torch.world import load_map, shipped_path
        >>> scen = load_scenarios(shipped_path("paper-25-25.scen"), load_map(shipped_path("paper-25-25")))
        >>> (len(scen), scen[0].start)
        (1, (2, 2))
    """
    path = Path(path)
    label = str(path)
    lines = path.read_text(encoding="utf-8-sig", errors="replace").splitlines()
    tab_style = False
    out: list[Scenario] = []
    seen_data = False
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        if not seen_data:
            seen_data = True
            match = _VERSION_RE.match(line)
            if match:
                version = match.group(1)
                if version not in _VERSIONS:
                    raise MapFormatError(label, lineno, f"unknown scenario version {version!r} (known: "
                                                        f"{', '.join(_VERSIONS)})")
                tab_style = _VERSIONS[version]
                continue
            if line.lower().startswith("version"):
                raise MapFormatError(label, lineno, f"malformed version line {line!r}")
        fields = [f.strip() for f in raw.rstrip("\r\n").split("\t")] if tab_style and "\t" in raw else line.split()
        if len(fields) != len(_SCEN_FIELDS):
            raise MapFormatError(label, lineno, f"expected {len(_SCEN_FIELDS)} fields, found {len(fields)}")
        ints: dict[str, int] = {}
        for key, value in zip(_SCEN_FIELDS, fields):
            if key in ("map", "optimal_length"):
                continue
            try:
                ints[key] = ascii_int(value)
            except ValueError:
                raise MapFormatError(label, lineno, f"field {key} {value!r} is not an integer") from None
        try:
            optimal = ascii_float(fields[8])
        except ValueError:
            raise MapFormatError(label, lineno, f"field optimal_length {fields[8]!r} is not a number") from None
        if not math.isfinite(optimal) or optimal < 0:
            raise MapFormatError(label, lineno, f"optimal_length {fields[8]!r} must be finite and >= 0")
        width, height = ints["width"], ints["height"]
        if width < 1 or height < 1:
            raise MapFormatError(label, lineno, f"map size {width}x{height} must be positive")
        start = (ints["start_x"], ints["start_y"])
        goal = (ints["goal_x"], ints["goal_y"])
        for what, (x, y) in (("start", start), ("goal", goal)):
            if not (0 <= x < width and 0 <= y < height):
                raise MapFormatError(label, lineno, f"{what} ({x}, {y}) is outside the {width}x{height} map")
        if grid_map is not None:
            if (width, height) != (grid_map.width, grid_map.height):
                raise MapFormatError(
                    label,
                    lineno,
                    f"scenario map size {width}x{height} does not match map {grid_map.name!r} "
                    f"({grid_map.width}x{grid_map.height})",
                )
            for what, (x, y) in (("start", start), ("goal", goal)):
                if not grid_map.is_free(x, y):
                    raise EndpointError(
                        f"{label}:{lineno}: {what} ({x}, {y}) is on an obstacle of map {grid_map.name!r}",
                        endpoint=what,
                        cell=(x, y),
                    )
        out.append(Scenario(ints["bucket"], fields[1], width, height, start, goal, optimal))
    return out


def save_scenarios(path: PathLike, scenarios: Iterable[Scenario]) -> Path:
    """Write scenarios as a ``version 1`` (tab-separated) ``.scen`` file.

    Example:
        >>> import tempfile, os
        >>> sc = Scenario(0, "t.map", 2, 1, (0, 0), (1, 0), 1.0)
        >>> p = save_scenarios(os.path.join(tempfile.mkdtemp(), "t.scen"), [sc])
        >>> load_scenarios(p) == [sc]
        True
    """
    return write_atomic(Path(path), ("version 1\n" + "".join(s.to_line() + "\n" for s in scenarios)).encode("ascii"))


def spread_rows(rows: Sequence, n: int) -> list:
    """``n`` of ``rows`` spread evenly: every ``len(rows) // n``-th from the first (all of them if
    there are no more than ``n``).

    Example:
        >>> spread_rows(list(range(10)), 3), spread_rows(list(range(4)), 9)
        ([0, 3, 6], [0, 1, 2, 3])
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"spread_rows: n must be a positive integer, got {n!r}")
    k = max(1, len(rows) // n)
    return list(rows[::k][:n])

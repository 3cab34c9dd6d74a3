"""The world's two error types: a malformed map or scenario file, and a bad start or goal.

Both are ``ValueError`` subclasses that survive pickling (e.g. through multiprocessing).

Example:
    >>> str(MapFormatError("maps/foo.map", 3, "width 7 does not match row of length 6"))
    'maps/foo.map:3: width 7 does not match row of length 6'
    >>> EndpointError("start (9, 9) is on an obstacle", endpoint="start", cell=(9, 9)).cell
    (9, 9)
"""

from __future__ import annotations

from pathlib import Path
from typing import Union

__all__ = ["MapFormatError", "EndpointError"]

PathLike = Union[str, Path]
Cell = tuple[int, int]


class MapFormatError(ValueError):
    """A map or scenario file is malformed.

    The message reads ``"<path>:<line>: <problem>"``; the attributes ``path``,
    ``line`` (1-based, or ``None`` when the problem is not tied to a line) and
    ``problem`` hold the parts.

    Example:
        >>> err = MapFormatError("maps/foo.map", 3, "width 7 does not match row of length 6")
        >>> str(err)
        'maps/foo.map:3: width 7 does not match row of length 6'
        >>> err.line
        3
    """

    def __init__(self, path: PathLike, line: int | None, problem: str) -> None:
        self.path = str(path)
        self.line = line
        self.problem = problem
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {problem}")

    def __reduce__(self):  # keep pickling (e.g. multiprocessing) working
        return (type(self), (self.path, self.line, self.problem))


class EndpointError(ValueError):
    """A start or goal cell is off the grid, on an obstacle, or unreachable.

    Attributes: ``endpoint`` (``"start"`` or ``"goal"``, or ``None``) and ``cell``
    (the offending ``(x, y)``, or ``None``).

    Example:
        >>> from iql_torch.world import GridMap
        >>> m = GridMap.from_ascii(".#")
        >>> try:
        ...     m.check_endpoints((0, 0), (1, 0))
        ... except EndpointError as e:
        ...     print(e, e.endpoint, e.cell)
        goal (1, 0) is on an obstacle goal (1, 0)
    """

    def __init__(self, message: str, *, endpoint: str | None = None, cell: Cell | None = None) -> None:
        self.endpoint = endpoint
        self.cell = cell
        super().__init__(message)

    def __reduce__(self):
        return (_rebuild_endpoint_error, (str(self), self.endpoint, self.cell))


def _rebuild_endpoint_error(message: str, endpoint: str | None, cell: Cell | None) -> EndpointError:
    return EndpointError(message, endpoint=endpoint, cell=cell)

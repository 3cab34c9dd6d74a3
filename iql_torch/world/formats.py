"""The two map text formats: their characters and their parsers (to obstacle grids).

* the Moving AI ``.map`` format (``type octile`` / ``height H`` / ``width W`` /
  ``map`` then ``H`` rows of ``W`` characters; ``.``, ``G`` and ``S`` passable,
  ``@``, ``O``, ``T`` and ``W`` blocked), see movingai.com/benchmarks/formats.html;
* a plain ASCII format for hand-made maps: one row per line, ``.`` free, ``#`` or
  ``@`` blocked, and optional ``S`` (start) and ``G`` (goal) markers on free cells;
  blank lines and lines starting with ``;`` are ignored.

The parsers return bool tensors ``[H, W]`` (True = blocked) and raise
:class:`~iql_torch.world.errors.MapFormatError` naming the file and line; the
:class:`~iql_torch.world.gridmap.GridMap` readers (``load_map``, ``load_ascii``,
``GridMap.from_ascii``) are built on them.

Example:
    >>> sorted(MOVINGAI_FREE), sorted(MOVINGAI_BLOCKED), sorted(ASCII_BLOCKED), sorted(ASCII_MARKERS)
    (['.', 'G', 'S'], ['@', 'O', 'T', 'W'], ['#', '@'], ['G', 'S'])
    >>> from iql_torch.world import load_ascii
    >>> load_ascii("S.#\\n..G")[0].to_movingai().splitlines()[-2:]
    ['..@', '...']
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch

from iql_torch.core.numeric import ascii_int

from .errors import MapFormatError

__all__ = ["MOVINGAI_FREE", "MOVINGAI_BLOCKED", "ASCII_FREE", "ASCII_BLOCKED", "ASCII_MARKERS"]

Cell = tuple[int, int]

#: Moving AI characters: passable and blocked for a ground robot.
MOVINGAI_FREE = frozenset(".GS")
MOVINGAI_BLOCKED = frozenset("@OTW")
#: Plain ASCII characters.
ASCII_FREE = frozenset(".")
ASCII_BLOCKED = frozenset("#@")
ASCII_MARKERS = frozenset("SG")


# --------------------------------------------------------------------- parsing
def _strip_bom(lines: Sequence[str]) -> Sequence[str]:
    """The lines without a UTF-8 byte order mark at the start of the first (editors on Windows write one)."""
    if lines and lines[0].startswith("\ufeff"):
        return [lines[0][1:], *lines[1:]]
    return lines


def _parse_ascii(lines: Sequence[str], *, label: str) -> tuple[torch.Tensor, Cell | None, Cell | None]:
    """Parse plain ASCII map lines: ``(obstacles [H, W] bool, start, goal)``; errors name ``label``."""
    rows: list[list[bool]] = []
    start: Cell | None = None
    goal: Cell | None = None
    first_line = 0
    lines = _strip_bom(lines)
    for lineno, raw in enumerate(lines, start=1):
        line = raw.rstrip()
        if not line or line.lstrip().startswith(";"):
            continue
        y = len(rows)
        row: list[bool] = []
        for x, ch in enumerate(line):
            if ch in ASCII_FREE:
                row.append(False)
            elif ch in ASCII_BLOCKED:
                row.append(True)
            elif ch in ASCII_MARKERS:
                row.append(False)
                if ch == "S":
                    if start is not None:
                        raise MapFormatError(label, lineno, f"second start marker 'S' at column {x} (first at {start})")
                    start = (x, y)
                else:
                    if goal is not None:
                        raise MapFormatError(label, lineno, f"second goal marker 'G' at column {x} (first at {goal})")
                    goal = (x, y)
            else:
                raise MapFormatError(
                    label, lineno, f"unknown character {ch!r} at column {x} (expected one of '.#@SG')"
                )
        if rows and len(row) != len(rows[0]):
            raise MapFormatError(
                label,
                lineno,
                f"width {len(rows[0])} (set by line {first_line}) does not match row of length {len(row)}",
            )
        if not rows:
            first_line = lineno
        rows.append(row)
    if not rows:
        raise MapFormatError(label, None, "no map rows found")
    return torch.tensor(rows, dtype=torch.bool), start, goal


def _header_int(label: str, lineno: int, line: str, key: str) -> int:
    parts = line.split()
    if len(parts) != 2 or parts[0].lower() != key:
        raise MapFormatError(label, lineno, f"expected '{key} <integer>', got {line.strip()!r}")
    try:
        value = ascii_int(parts[1])
    except ValueError:
        raise MapFormatError(label, lineno, f"{key} {parts[1]!r} is not an integer (ASCII digits)") from None
    if value < 1:
        raise MapFormatError(label, lineno, f"{key} must be positive, got {value}")
    return value


def _parse_movingai(lines: Sequence[str], *, label: str) -> torch.Tensor:
    """Parse Moving AI ``.map`` lines: obstacles [H, W] bool; errors name ``label`` and the 1-based line."""
    lines = _strip_bom(lines)
    n = len(lines)
    i = 0
    while i < n and not lines[i].strip():
        i += 1
    if i >= n:
        raise MapFormatError(label, None, "empty file")
    parts = lines[i].split()
    if len(parts) != 2 or parts[0].lower() != "type":
        raise MapFormatError(label, i + 1, f"expected 'type octile', got {lines[i].strip()!r}")
    if parts[1].lower() != "octile":
        raise MapFormatError(label, i + 1, f"unsupported map type {parts[1]!r} (expected 'octile')")
    sizes: dict[str, int] = {}
    for _ in range(2):
        i += 1
        if i >= n:
            raise MapFormatError(label, n, "missing 'height' / 'width' header lines")
        key = lines[i].split()[0].lower() if lines[i].split() else ""
        if key not in ("height", "width") or key in sizes:
            missing = "height" if "height" not in sizes else "width"
            raise MapFormatError(label, i + 1, f"expected '{missing} <integer>', got {lines[i].strip()!r}")
        sizes[key] = _header_int(label, i + 1, lines[i], key)
    i += 1
    if i >= n or lines[i].strip().lower() != "map":
        got = repr(lines[i].strip()) if i < n else "end of file"
        raise MapFormatError(label, min(i + 1, n), f"expected 'map', got {got}")
    height, width = sizes["height"], sizes["width"]
    rows: list[list[bool]] = []
    last = i + 1
    for j in range(i + 1, n):
        line = lines[j].rstrip()
        lineno = j + 1
        if len(rows) == height:
            if line:
                raise MapFormatError(label, lineno, f"more than height {height} rows")
            continue
        last = lineno
        if len(line) != width:
            raise MapFormatError(label, lineno, f"width {width} does not match row of length {len(line)}")
        row: list[bool] = []
        for x, ch in enumerate(line):
            if ch in MOVINGAI_FREE:
                row.append(False)
            elif ch in MOVINGAI_BLOCKED:
                row.append(True)
            else:
                raise MapFormatError(
                    label, lineno, f"unknown character {ch!r} at column {x} (expected one of '.GS@OTW')"
                )
        rows.append(row)
    if len(rows) != height:
        raise MapFormatError(label, last, f"height {height} does not match the {len(rows)} rows found")
    return torch.tensor(rows, dtype=torch.bool)


def _looks_like_ascii_row(line: str) -> bool:
    return bool(line) and all(ch in ".#@SG" for ch in line)


def _is_ascii_file(path: Path, lines: Sequence[str]) -> bool:
    """Whether a map file holds the ASCII format (see :func:`~iql_torch.world.loading.load_map`)."""
    first = next((ln.strip() for ln in lines if ln.strip()), "")
    suffix = path.suffix.lower()
    if suffix in (".txt", ".ascii"):
        return True
    if suffix == ".map":
        return _looks_like_ascii_row(first)
    return not first.lower().startswith("type")

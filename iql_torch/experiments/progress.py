"""A plain-text progress bar for the commands (no dependency).

Example:
    >>> import io
    >>> out = io.StringIO()
    >>> bar = ProgressBar("demo", stream=out, lines=1)
    >>> bar(1.0, "done")
    >>> out.getvalue().split()[:2]
    ['demo', '100.0%']
"""

from __future__ import annotations

import math
import sys
import time

__all__ = ["ProgressBar"]


class ProgressBar:
    """A plain-text progress bar on stderr (no dependency).

    On a terminal it redraws one line; otherwise (a log file, a pipe) it prints at most
    ``lines`` lines in all (at evenly spaced fractions). ``quiet`` prints nothing.

    Example:
        >>> import io
        >>> out = io.StringIO()
        >>> bar = ProgressBar("demo", stream=out, lines=2)
        >>> for f in (0.0, 0.3, 0.6, 1.0):
        ...     bar(f, "working")
        >>> bar.close()
        >>> print(out.getvalue().count("\\n") <= 3)
        True
    """

    def __init__(self, label: str = "", *, stream=None, quiet: bool = False, width: int = 28, lines: int = 4):
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.quiet = quiet
        self.width = width
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.lines = max(1, lines)
        self.start = None
        self._next = 0.0
        self._last = -1.0
        self._drawn = False

    def __call__(self, fraction: float, text: str = "") -> None:
        if self.quiet:
            return
        f = min(1.0, max(0.0, float(fraction)))
        if self.start is None:
            self.start = time.perf_counter()
        secs = time.perf_counter() - self.start
        if self.tty:
            filled = int(round(f * self.width))
            bar = "#" * filled + "." * (self.width - filled)
            line = f"\r{self.label} [{bar}] {f * 100:5.1f}% {secs:6.1f}s {text}"
            self.stream.write(line[: 160].ljust(100))
            self.stream.flush()
            self._drawn = True
        elif f >= self._next or (f >= 1.0 and self._last < 1.0):
            self.stream.write(f"{self.label} {f * 100:5.1f}% {secs:7.1f}s {text}\n")
            self.stream.flush()
            self._next = (math.floor(f * self.lines) + 1) / self.lines
        self._last = f

    def close(self) -> None:
        """End the bar's line (terminal) so later output starts on a new line.

        Example:
            >>> ProgressBar("demo", quiet=True).close()  # nothing drawn, nothing to end
        """
        if self.tty and self._drawn and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()
        self._drawn = False

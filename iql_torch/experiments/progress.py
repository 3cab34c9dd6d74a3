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

__all__ = ["ProgressBar", "LOG_EVERY_S", "LOG_LINES"]

#: off a terminal, a line at least this often (seconds), while the bar is being called
LOG_EVERY_S = 30.0
#: off a terminal, a line at each 1/LOG_LINES of the work (20: every 5 %)
LOG_LINES = 20


class ProgressBar:
    """A plain-text progress bar on stderr (no dependency).

    On a terminal it redraws one line. Otherwise (a log file, a pipe) it prints a line at
    each ``1/lines`` of the work (default every 5 %) and, in between, one at least every
    ``every_s`` seconds (default 30), whichever comes first; so a log of a long run
    never sits still for minutes. ``quiet`` prints nothing. ``clock`` (seconds; default
    :func:`time.perf_counter`) is what the elapsed time is read from.

    Example:
        >>> import io
        >>> out, now = io.StringIO(), [0.0]
        >>> bar = ProgressBar("demo", stream=out, clock=lambda: now[0])
        >>> for t, f in ((0, 0.0), (10, 0.01), (31, 0.02), (40, 0.03), (41, 0.06)):
        ...     now[0] = t; bar(f, "working")
        >>> [line.split()[1] for line in out.getvalue().splitlines()]  # 0 %, 30 s later, the 5 % step
        ['0.0%', '2.0%', '6.0%']
    """

    def __init__(self, label: str = "", *, stream=None, quiet: bool = False, width: int = 28, lines: int = LOG_LINES,
                 every_s: float = LOG_EVERY_S, clock=None):
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.quiet = quiet
        self.width = width
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.lines = max(1, lines)
        self.every_s = every_s
        self.clock = clock if clock is not None else time.perf_counter
        self.start = None
        self._next = 0.0
        self._last = -1.0
        self._printed_at = None
        self._drawn = False

    def __call__(self, fraction: float, text: str = "") -> None:
        if self.quiet:
            return
        f = min(1.0, max(0.0, float(fraction)))
        now = self.clock()
        if self.start is None:
            self.start = now
        secs = now - self.start
        if self.tty:
            filled = int(round(f * self.width))
            bar = "#" * filled + "." * (self.width - filled)
            line = f"\r{self.label} [{bar}] {f * 100:5.1f}% {secs:6.1f}s {text}"
            self.stream.write(line[: 160].ljust(100))
            self.stream.flush()
            self._drawn = True
        elif (f >= self._next or (f >= 1.0 and self._last < 1.0)
              or (self._printed_at is not None and now - self._printed_at >= self.every_s)):
            self.stream.write(f"{self.label} {f * 100:5.1f}% {secs:7.1f}s {text}\n")
            self.stream.flush()
            self._next = max(self._next, (math.floor(f * self.lines) + 1) / self.lines)
            self._printed_at = now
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

"""Numbers from text and the float32 tensors' range, checked once for every entry point.

* :func:`float32_problem` -- why a finite number cannot be stored as a float32 setting
  (it overflows to inf, or a nonzero value flushes to 0 or a denormal), else None;
* :func:`ascii_int`, :func:`ascii_float` -- ``int()`` / ``float()`` of text written in ASCII
  only: Python's own accept other scripts' digits (``int("٣") == 3``, ``int("１") == 1``),
  which no file format or command line here means.

Example:
    >>> float32_problem(0.1), float32_problem(1e39), float32_problem(1e-46)
    (None, "beyond float32's range (|x| <= 3.4e+38)", 'too small for float32 (nonzero values below 1.2e-38 become 0 or denormal)')
    >>> ascii_int(" 12 "), ascii_float("-1.5e3")
    (12, -1500.0)
"""

from __future__ import annotations

__all__ = ["FLOAT32_MAX", "FLOAT32_TINY", "float32_problem", "ascii_int", "ascii_float"]

#: the largest finite float32 and its smallest positive normal number
FLOAT32_MAX, FLOAT32_TINY = 3.4028234663852886e38, 1.1754943508222875e-38


def float32_problem(x: float) -> "str | None":
    """Why the finite number ``x`` cannot be a float32 setting, or None where it can.

    Example:
        >>> float32_problem(-3e38), float32_problem(0.0), float32_problem(-1e308)
        (None, None, "beyond float32's range (|x| <= 3.4e+38)")
    """
    a = abs(float(x))
    if a > FLOAT32_MAX:
        return f"beyond float32's range (|x| <= {FLOAT32_MAX:.2g})"
    if 0.0 < a < FLOAT32_TINY:
        return f"too small for float32 (nonzero values below {FLOAT32_TINY:.2g} become 0 or denormal)"
    return None


def _ascii(text: str, what: str) -> str:
    if not isinstance(text, str):
        raise TypeError(f"expected text, got {type(text).__name__}")
    if not text.isascii():
        raise ValueError(f"{what} {text!r} is not written in ASCII digits")
    return text


def ascii_int(text: str) -> int:
    """``int(text)`` for ASCII text only (ValueError for other scripts' digits).

    Example:
        >>> ascii_int("٣")
        Traceback (most recent call last):
        ...
        ValueError: integer '٣' is not written in ASCII digits
    """
    return int(_ascii(text, "integer"))


def ascii_float(text: str) -> float:
    """``float(text)`` for ASCII text only (ValueError for other scripts' digits).

    Example:
        >>> ascii_float("１.５")
        Traceback (most recent call last):
        ...
        ValueError: number '１.５' is not written in ASCII digits
    """
    return float(_ascii(text, "number"))

"""The pictures' defaults that the command line shows (stdlib only, no torch or matplotlib).

Example:
    >>> SNAPSHOT_EVERY
    50
"""

from __future__ import annotations

__all__ = ["SNAPSHOT_EVERY"]

#: :func:`~iql_torch.viz.learning_snapshots`' episodes between two frames (``iql-torch render --every``)
SNAPSHOT_EVERY = 50

"""The native loop's boundary, declared once: packed columns, enums, constants and the op's tensor groups.

The compiled loop (``fused.cpp``) reads everything it shares with Python through names of a
header generated from this module (:func:`header`, written into the build folder before
compiling; its hash is part of :func:`~iql_torch.train.native.build_dir`'s key), and the
Python side packs its tensors with the same objects (:meth:`Columns.pack`,
:func:`~iql_torch.train.native.inputs.op_groups`). The op takes three named groups of tensors and one of integers; the
C++ side checks every group against :data:`GROUPS` (names, dtypes, shapes) and names the
tensor that does not match.

Example:
    >>> ALGO_INT.index("planning_steps"), ALGO_INT.stride, STATE.index("counter")
    (6, 8, 8)
    >>> "constexpr int64_t AI_PLANNING_STEPS = 6;" in header()
    True
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Callable, Sequence

import torch

from iql_torch.core import rng as _rng
from iql_torch.core import tracking as _tracking
from iql_torch.core.choices import PLANNERS, SCHEDULES, UPDATE_RULES
from iql_torch.core.explore import REPEAT_LIMIT

__all__ = ["Columns", "TensorSpec", "ALGO_INT", "ALGO_FLOAT", "STATE", "REWARD", "RULE", "RULE_KINDS", "ENUMS",
           "CONSTANTS", "GROUPS", "SETTINGS", "header", "header_hash"]

_CXX_DTYPE = {torch.int64: "c10::kLong", torch.int32: "c10::kInt", torch.float32: "c10::kFloat",
              torch.float64: "c10::kDouble", torch.bool: "c10::kBool"}


@dataclass(frozen=True)
class Columns:
    """Named columns of a packed per-row tensor: ``prefix`` names them in C++ (``AI_ALPHA``),
    ``values`` (optional) computes each column from an object for :meth:`pack`.

    Example:
        >>> c = Columns("XY", torch.int64, ("x", "y"), (lambda p: p[0], lambda p: p[1]))
        >>> c.pack([(1, 2), (3, 4)]).tolist(), c.cxx()[-1]
        ([[1, 2], [3, 4]], 'constexpr int64_t XY_STRIDE = 2;')
    """

    prefix: str
    dtype: torch.dtype
    names: tuple[str, ...]
    values: tuple[Callable, ...] | None = None

    @property
    def stride(self) -> int:
        """The number of columns (a row's length)."""
        return len(self.names)

    def index(self, name: str) -> int:
        """The column of ``name`` (ValueError naming it if there is none)."""
        if name not in self.names:
            raise ValueError(f"{self.prefix} has no column {name!r}; columns: {', '.join(self.names)}")
        return self.names.index(name)

    def pack(self, objs: Sequence) -> torch.Tensor:
        """[len(objs), stride] of ``values`` applied to each object, in this dtype."""
        rows = [[float(f(o)) if self.dtype.is_floating_point else int(f(o)) for f in self.values] for o in objs]
        return torch.tensor(rows, dtype=self.dtype).reshape(-1, self.stride)

    def cxx(self) -> list[str]:
        """The C++ lines: one ``constexpr`` index per column and the ``_STRIDE``."""
        lines = [f"constexpr int64_t {self.prefix}_{n.upper()} = {i};" for i, n in enumerate(self.names)]
        return lines + [f"constexpr int64_t {self.prefix}_STRIDE = {self.stride};"]


def _algo(columns: dict[str, Callable], prefix: str, dtype: torch.dtype) -> Columns:
    return Columns(prefix, dtype, tuple(columns), tuple(columns.values()))


ALGO_INT = _algo({
    "update_rule": lambda c: UPDATE_RULES[c.update], "backtracking": lambda c: c.backtracking,
    "heuristic": lambda c: c.heuristic, "staged": lambda c: c.staged,
    "heuristic_episodes": lambda c: c.heuristic_episodes, "shaping": lambda c: c.shaping is not None,
    "planning_steps": lambda c: c.planning_steps, "planner": lambda c: PLANNERS[c.planning],
}, "AI", torch.int64)
"""The integer fields of an :class:`~iql_torch.learn.AlgoConfig`, one row per env."""

ALGO_FLOAT = _algo({
    "alpha": lambda c: c.alpha, "gamma": lambda c: c.gamma,
    "q_init": lambda c: 0.0 if isinstance(c.q_init, str) else c.q_init, "eps_final": lambda c: c.eps_final,
    "schedule": lambda c: SCHEDULES[c.schedule.kind], "eps0": lambda c: c.schedule.eps0,
    "eps_min": lambda c: c.schedule.eps_min, "decay": lambda c: c.schedule.decay,
    "planning_threshold": lambda c: c.planning_threshold,
}, "AF", torch.float32)
"""The float32 fields of an :class:`~iql_torch.learn.AlgoConfig` (the schedule as core.explore packs it)."""

STATE = Columns("ST", torch.int64, (
    "converged", "converged_episode", "episode", "successes", "total_steps", "last_moves", "cell", "finished",
    "counter", "streak", "path_hash1", "path_hash2", "path_length"))
"""What an env carries from one episode to the next (``episode``: the next one to run)."""

REWARD = Columns("RW", torch.float32, ("goal", "straight", "diagonal", "bump"))
"""The reward parameters of a problem row (:func:`~iql_torch.core.grid.reward_params`)."""

RULE = Columns("RL", torch.int64, ("kind", "param"))
"""A heuristic rule: its kind (:data:`RULE_KINDS`) and parameter."""

RULE_KINDS = {"toward_goal": 0, "keep_heading": 1}
"""The heuristic rule kinds the native loop runs (``TowardGoal``: offset, ``KeepHeading``: spread)."""

ENUMS = {
    "UPDATE": UPDATE_RULES, "PLANNER": PLANNERS, "SCHEDULE": SCHEDULES, "RULE_KIND": RULE_KINDS,
    "LANE": {lane.name.lower(): int(lane) for lane in _rng.Lane},
}
"""C++ enums: ``UPDATE_Q_LEARNING``, ``LANE_EXPLORE``, ... from the Python tables that define them."""

CONSTANTS = {
    "REPEAT_LIMIT": ("int64_t", REPEAT_LIMIT), "RNG_M32": ("uint64_t", _rng._M32), "RNG_MUL": ("uint64_t", _rng._MUL),
    "RNG_GOLD": ("int64_t", _rng._GOLD), "HASH_P1": ("uint64_t", _tracking._P1),
    "HASH_M1": ("uint64_t", _tracking._M1), "HASH_P2": ("uint64_t", _tracking._P2),
    "HASH_M2": ("uint64_t", _tracking._M2),
}
"""Numbers (C++ type, value) the C++ loop shares with the torch code: the random hash, the path hash, the
heuristic's repeat limit."""


@dataclass(frozen=True)
class TensorSpec:
    """One tensor of an op group: its name, dtype and shape (symbols bound on first use, ints, or
    products such as ``"S*A"``); ``optional`` ones may be left out.

    Example:
        >>> TensorSpec("q", torch.float32, ("B", "S", "A")).cxx("run")
        '{"run", "q", c10::kFloat, "B,S,A", false}'
    """

    name: str
    dtype: torch.dtype
    shape: tuple
    optional: bool = False

    def cxx(self, group: str) -> str:
        """The C++ initializer of this spec."""
        shape = ",".join(str(d) for d in self.shape)
        return f'{{"{group}", "{self.name}", {_CXX_DTYPE[self.dtype]}, "{shape}", {str(self.optional).lower()}}}'


_L, _F, _B = torch.int64, torch.float32, torch.bool
GROUPS = {
    "problem": (
        TensorSpec("next_cell", _L, ("M", "S", "A")), TensorSpec("legal", _B, ("M", "S", "A")),
        TensorSpec("map_index", _L, ("B",)), TensorSpec("start_cell", _L, ("B",)),
        TensorSpec("goal_cell", _L, ("B",)), TensorSpec("start_candidates", _B, ("B", "S"), True),
        TensorSpec("reward", _F, ("B", REWARD.stride)), TensorSpec("max_steps", _L, ("B",)),
        TensorSpec("slip_prob", _F, ("B",), True), TensorSpec("seeds", _L, ("B",)),
        TensorSpec("move_len", torch.float64, ("A",)),
    ),
    "algos": (
        TensorSpec("algo_int", _L, ("B", ALGO_INT.stride)), TensorSpec("algo_float", _F, ("B", ALGO_FLOAT.stride)),
        TensorSpec("rules", _L, ("R", RULE.stride)), TensorSpec("potential", _F, ("B", "S"), True),
        TensorSpec("trace_len", _L, ("B",)), TensorSpec("trace_off", _L, ("B",)), TensorSpec("trace_w", _F, ("T",)),
    ),
    "run": (  # updated in place
        TensorSpec("q", _F, ("B", "S", "A")), TensorSpec("state", _L, ("B", STATE.stride)),
        TensorSpec("octile", torch.float64, ("B",)),
        TensorSpec("plan_next", _L, ("B", "S*A"), True), TensorSpec("plan_reward", _F, ("B", "S*A"), True),
        TensorSpec("plan_terminal", _B, ("B", "S*A"), True), TensorSpec("plan_visited", _L, ("B", "S*A"), True),
        TensorSpec("plan_count", _L, ("B",), True), TensorSpec("plan_priority", _F, ("B", "S*A"), True),
    ),
}
"""The op's tensor groups, checked in this order (a shape symbol is bound where it first appears)."""

SETTINGS = ("width", "max_episodes", "repeat", "stop_on_converge", "history", "max_env_steps", "first", "last")
"""The op's integer group: the run's settings and the chunk (episodes ``first``..``last``)."""


def _enum(prefix: str, table: dict) -> str:
    items = ", ".join(f"{prefix}_{k.upper()} = {v}" for k, v in sorted(table.items(), key=lambda kv: kv[1]))
    return f"enum {prefix.title().replace('_', '')} : int {{ {items} }};"


def _group_lines(group: str, specs: tuple[TensorSpec, ...]) -> list[str]:
    g = group.upper()
    idx = ", ".join(f"{g}_{s.name.upper()} = {i}" for i, s in enumerate(specs))
    body = ",\n    ".join(s.cxx(group) for s in specs)
    return [f"enum {group.title()}Tensor : int {{ {idx}, {g}_N = {len(specs)} }};",
            f"constexpr TensorSpec {g}_TENSORS[] = {{\n    {body}}};"]


def header() -> str:
    """The generated C++ header (``iql_layout.h``) that ``fused.cpp`` includes.

    Example:
        >>> h = header()
        >>> "LANE_PLAN = 12" in h, "constexpr int64_t ST_COUNTER = 8;" in h, '"run", "q", c10::kFloat' in h
        (True, True, True)
    """
    out = ["// Generated from iql_torch/train/native/layout.py: edit that file, not this one.", "#pragma once",
           "#include <c10/core/ScalarType.h>", "#include <cstdint>", "", "namespace layout {", ""]
    for cols in (ALGO_INT, ALGO_FLOAT, STATE, REWARD, RULE):
        out += cols.cxx() + [""]
    out += [_enum(prefix, table) for prefix, table in ENUMS.items()] + [""]
    out += [f"constexpr {t} {k} = {v}{'ull' if t == 'uint64_t' else ''};" for k, (t, v) in CONSTANTS.items()] + [""]
    out += ["struct TensorSpec { const char* group; const char* name; c10::ScalarType dtype; const char* shape; "
            "bool optional; };"]
    for group, specs in GROUPS.items():
        out += _group_lines(group, specs)
    settings = ", ".join(f"SET_{k.upper()} = {i}" for i, k in enumerate(SETTINGS))
    names = ", ".join(f'"{k}"' for k in SETTINGS)
    out += [f"enum Setting : int {{ {settings}, SET_N = {len(SETTINGS)} }};",
            f"constexpr const char* SETTING_NAMES[] = {{{names}}};", "", "}  // namespace layout", ""]
    return "\n".join(out)


def header_hash() -> str:
    """sha256 of :func:`header` (part of the build key).

    Example:
        >>> len(header_hash())
        64
    """
    return hashlib.sha256(header().encode()).hexdigest()

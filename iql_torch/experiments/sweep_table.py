"""A sweep's tables: the results table's columns, writing and reading it, checking a shard
file's rows, and the per-algorithm summary (:func:`summarise_sweep`).

Example:
    >>> rows = [{"algo": "iql", "map": "m", "trained": True, "reached": True, "gap": 0.0, "converged": True,
    ...          "converged_episode": 4, "env_steps": 40}]
    >>> print(format_sweep_summary(summarise_sweep(rows)))
    algo  map  runs  success  mean gap  converged  episodes to conv.  env steps
    ----  ---  ----  -------  --------  ---------  -----------------  ---------
     iql    m     1   100.0%     0.00%        1/1                4.0         40
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

from iql_torch.core.files import write_atomic
from .sweep_spec import HYPER_KEYS, ROW_SEED_STRIDE, SHARD_FORMAT, Shard, SweepSpec, shard_id

__all__ = ["TABLE_COLUMNS_SWEEP", "read_table", "check_shard_rows", "summarise_sweep", "format_sweep_summary"]

_FIRST = ["shard", "algo", "alpha", "gamma", "q_init", "episodes", "repeat", "reward", "max_steps"]
_ROW = ["map", "seed", "row", "env_seed", "start_x", "start_y", "goal_x", "goal_y", "optimum", "scen_optimal",
        "trained", "reached", "moves", "octile", "gap", "converged", "converged_episode", "episodes_run", "env_steps"]
#: the results table's columns (the sweep's other hyperparameter axes come after ``max_steps``)
TABLE_COLUMNS_SWEEP = _FIRST + _ROW
_TYPES = {"shard": "string", "algo": "string", "reward": "string", "map": "string", "schedule": "string",
          "trained": "bool_", "reached": "bool_", "converged": "bool_", "alpha": "float64", "gamma": "float64",
          "q_init": "float64", "optimum": "float64", "scen_optimal": "float64", "octile": "float64", "gap": "float64",
          "eps_final": "float64", "eps0": "float64", "eps_min": "float64", "decay": "float64"}


def _columns(spec: SweepSpec) -> list[str]:
    extra = [k for k in HYPER_KEYS if k in spec.axes and k not in _FIRST]
    return _FIRST + extra + _ROW


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def _csv(rows: list[dict], cols: list[str], header: bool = True) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    if header:
        w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def _arrow_type(col: str, rows: list[dict]) -> str:
    """A column's Parquet type: its own (``_TYPES``), else read from its values (an axis of any
    declared setting); a number column given a name (``q_init = "octile"``) is text."""
    vals = [r.get(col) for r in rows if r.get(col) is not None]
    if any(isinstance(v, str) for v in vals):
        return "string"
    if col in _TYPES:
        return _TYPES[col]
    if vals and all(isinstance(v, bool) for v in vals):
        return "bool_"
    return "float64" if any(isinstance(v, float) for v in vals) else "int64"


def _write_table(path: Path, rows: list[dict], cols: list[str]) -> Path:
    if path.suffix == ".csv":
        return write_atomic(path, _csv(rows, cols))
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {c: pa.array([r.get(c) for r in rows], type=getattr(pa, _arrow_type(c, rows))()) for c in cols}
    buf = pa.BufferOutputStream()
    pq.write_table(pa.table(arrays), buf)
    return write_atomic(path, buf.getvalue().to_pybytes())


def read_table(path: "str | os.PathLike") -> list[dict]:
    """A sweep's results table (``.csv`` or ``.parquet``) as a list of dicts (CSV cells as text).

    Example:
        >>> import pathlib, tempfile
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "t.csv"
        >>> _ = p.write_text("a,b\\n1,\\n")
        >>> read_table(p)
        [{'a': '1', 'b': ''}]
    """
    path = Path(path)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return pq.read_table(path).to_pylist()
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _load_shard(path: Path, sh: Shard) -> "tuple[dict | None, str]":
    """``(a shard file's result, "")`` if it is whole, this shard's and its rows are valid; else ``(None, why)``."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        return None, f"not readable JSON ({type(e).__name__})"
    ok = (isinstance(data, dict) and data.get("format") == SHARD_FORMAT and data.get("id") == sh.id
          and data.get("settings") == sh.settings and shard_id(data["settings"]) == sh.id
          and isinstance(data.get("table"), list) and len(data["table"]) == sh.n_rows)
    if not ok:
        return None, "not this shard's"
    why = check_shard_rows(data["table"], sh)
    return (None, why) if why else (data, "")


def _nat(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _length(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0


def check_shard_rows(table: list, sh: Shard) -> str:
    """Why a shard file's ``table`` cannot be this shard's result ("" if it can): every row names
    the shard, its algorithm, map, seed and its row in order, and holds values of the right
    kind (counts and cells ints >= 0, lengths finite >= 0, flags true or false, a reached row's
    path and only a reached row's).

    Example:
        >>> sh = Shard({"algo": "iql", "map": "m", "seed": 0, "rows": [0, 1], "episodes": 30}, "/m.map", {}, {})
        >>> row = {"shard": sh.id, "algo": "iql", "map": "m", "seed": 0, "row": 0, "env_seed": 0, "start_x": 0,
        ...        "start_y": 0, "goal_x": 1, "goal_y": 0, "optimum": 1.0, "trained": True, "reached": True,
        ...        "moves": 1, "octile": 1.0, "gap": 0.0, "converged": False, "converged_episode": None,
        ...        "episodes_run": 30, "env_steps": 90}
        >>> check_shard_rows([row], sh)
        ''
        >>> check_shard_rows([{**row, "reached": "banana", "moves": -7}], sh)
        "row 0: reached is 'banana', not true or false"
    """
    st = sh.settings
    episodes = st.get("episodes")
    for i, r in enumerate(table):
        if not isinstance(r, dict):
            return f"row {i} is a {type(r).__name__}, not a table row"
        want = {"shard": sh.id, "algo": st.get("algo"), "map": st.get("map"), "seed": st.get("seed"),
                "row": st["rows"][0] + i}
        if isinstance(want["seed"], int):
            want["env_seed"] = want["seed"] * ROW_SEED_STRIDE + want["row"]
        for k, v in want.items():
            if r.get(k) != v or type(r.get(k)) is not type(v):
                return f"row {i}: {k} is {r.get(k)!r}, not this shard's {v!r}"
        for k in ("trained", "reached", "converged"):
            if not isinstance(r.get(k), bool):
                return f"row {i}: {k} is {r.get(k)!r}, not true or false"
        for k in ("start_x", "start_y", "goal_x", "goal_y", "episodes_run", "env_steps"):
            if not _nat(r.get(k)):
                return f"row {i}: {k} is {r.get(k)!r}, not an int >= 0"
        if isinstance(episodes, int) and r["episodes_run"] > episodes:
            return f"row {i}: episodes_run is {r['episodes_run']}, more than the shard's {episodes} episodes"
        if not _length(r.get("optimum")):
            return f"row {i}: optimum is {r.get('optimum')!r}, not a finite length >= 0"
        ce = r.get("converged_episode")
        if ce is not None and not _nat(ce):
            return f"row {i}: converged_episode is {ce!r}, not an int >= 0 or null"
        path = {k: r.get(k) for k in ("moves", "octile", "gap")}
        if not r["reached"]:
            if any(v is not None for v in path.values()):
                return f"row {i}: an unreached row with a path ({path})"
            continue
        if not _nat(path["moves"]):
            return f"row {i}: moves is {path['moves']!r}, not an int >= 0"
        if not _length(path["octile"]):
            return f"row {i}: octile is {path['octile']!r}, not a finite length >= 0"
        g = path["gap"]
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not math.isfinite(g):
            return f"row {i}: gap is {g!r}, not a finite number"
    return ""


def summarise_sweep(rows: list[dict], by: "list[str] | tuple" = ()) -> list[dict]:
    """Per algorithm (and the axes ``by``) and map: runs, success, mean gap, episodes to convergence, env steps.

    ``success``: reached / trained rows; ``mean_gap``: over the successful rows;
    ``mean_converged_episode``: over the converged rows; ``mean_env_steps``: over the trained rows.

    Example:
        >>> rows = [{"algo": "iql", "map": "m", "trained": True, "reached": True, "gap": 0.5, "converged": True,
        ...          "converged_episode": 10, "env_steps": 100},
        ...         {"algo": "iql", "map": "m", "trained": True, "reached": False, "gap": None, "converged": False,
        ...          "converged_episode": None, "env_steps": 300}]
        >>> s = summarise_sweep(rows)[0]
        >>> s["success"], s["mean_gap"], s["converged"], s["mean_converged_episode"], s["mean_env_steps"]
        (0.5, 0.5, 1, 10.0, 200.0)
    """
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["algo"], *(r[k] for k in by), r["map"]), []).append(r)

    def mean(xs):
        return sum(xs) / len(xs) if xs else None

    out = []
    for key, rs in groups.items():
        tr = [r for r in rs if r["trained"]]
        ok = [r for r in tr if r["reached"]]
        conv = [r for r in rs if r["converged"]]
        out.append({"algo": key[0], **dict(zip(by, key[1:-1])), "map": key[-1], "runs": len(rs), "trained": len(tr),
                    "success": len(ok) / len(tr) if tr else None, "mean_gap": mean([r["gap"] for r in ok]),
                    "converged": len(conv), "mean_converged_episode": mean([r["converged_episode"] for r in conv]),
                    "mean_env_steps": mean([r["env_steps"] for r in tr])})
    return out


def format_sweep_summary(summary: list[dict]) -> str:
    """The summary as a plain-text table.

    Example:
        >>> print(format_sweep_summary([{"algo": "iql", "map": "m", "runs": 2, "trained": 2, "success": 0.5,
        ...     "mean_gap": 0.01, "converged": 1, "mean_converged_episode": 10.0, "mean_env_steps": 200.0}]))
        algo  map  runs  success  mean gap  converged  episodes to conv.  env steps
        ----  ---  ----  -------  --------  ---------  -----------------  ---------
         iql    m     2    50.0%     1.00%        1/2               10.0        200
    """
    extra = [k for k in (summary[0] if summary else {}) if k not in (
        "algo", "map", "runs", "trained", "success", "mean_gap", "converged", "mean_converged_episode",
        "mean_env_steps")]
    head = ["algo", *extra, "map", "runs", "success", "mean gap", "converged", "episodes to conv.", "env steps"]
    dash = "–"
    lines = [[s["algo"], *(_cell(s[k]) for k in extra), s["map"], str(s["runs"]),
              dash if s["success"] is None else f"{100 * s['success']:.1f}%",
              dash if s["mean_gap"] is None else f"{100 * s['mean_gap']:.2f}%", f"{s['converged']}/{s['runs']}",
              dash if s["mean_converged_episode"] is None else f"{s['mean_converged_episode']:.1f}",
              dash if s["mean_env_steps"] is None else f"{s['mean_env_steps']:.0f}"] for s in summary]
    widths = [max(len(x) for x in col) for col in zip(head, *lines)]
    fmt = lambda row: "  ".join(c.rjust(w) for c, w in zip(row, widths))  # noqa: E731
    return "\n".join([fmt(head), fmt(["-" * w for w in widths])] + [fmt(x) for x in lines])

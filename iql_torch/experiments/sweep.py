"""Run a sweep (``iql-torch sweep``): its shards in-process or as Ray tasks, resumably.

Each :class:`~iql_torch.experiments.Shard` is one batch (:func:`run_bench` on its rows, one
seed, one config). Its result goes to ``OUT/shards/<id>.json`` as it arrives and its rows are
appended to ``OUT/results.partial.csv``; at the end ``OUT/results.parquet`` (pyarrow
installed) or ``OUT/results.csv`` holds every finished shard's rows in the plan's order, and
``OUT/summary.csv`` the per algorithm and map summary. A finished shard is never run again
(``resume=True`` reuses every valid shard file; a damaged one is run again), and an env's
numbers depend only on its seed, so the final table is the same bytes however the sweep was
run, split, interrupted or resumed. A shard that fails is reported with its map and settings;
the others go on.

Example:
    >>> import pathlib, tempfile
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (d / "s.toml").write_text('maps = ["shipped:empty-8-8"]\\nalgos = ["iql"]\\nrows = 2\\nepisodes = 200\\n'
    ...                               'table = "csv"\\n')
    >>> res = run_sweep(d / "s.toml", d / "out", ray="none")
    >>> res.table.name, res.rows, [(r["algo"], r["map"], r["success"]) for r in res.summary]
    ('results.csv', 2, [('iql', 'empty-8-8', 1.0)])
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .atomic import check_out_dir, write_atomic
from .bench_maps import run_bench
from .sweep_spec import HYPER_KEYS, ROW_SEED_STRIDE, SHARD_FORMAT, Shard, SweepSpec, load_sweep, plan_shards, shard_id

__all__ = ["RAY_MISSING", "RAY_ABSENT_NOTE", "default_ray", "TABLE_COLUMNS_SWEEP", "SweepResult", "import_ray", "run_shard", "run_sweep", "read_table",
           "check_shard_rows", "summarise_sweep", "format_sweep_summary"]

#: the one-line error when Ray is asked for but not installed
RAY_MISSING = "Ray is not installed: pip install -e '.[ray]' from the checkout (or --ray none runs the shards in-process)"
#: the note when ``iql-torch sweep`` is given no ``--ray`` and Ray does not import
RAY_ABSENT_NOTE = ("Ray is not installed: the shards run in-process (--ray none); pip install -e '.[ray]' "
                   "from the checkout runs them on a local Ray")
_FIRST = ["shard", "algo", "alpha", "gamma", "q_init", "episodes", "repeat", "reward", "max_steps"]
_ROW = ["map", "seed", "row", "env_seed", "start_x", "start_y", "goal_x", "goal_y", "optimum", "scen_optimal",
        "trained", "reached", "moves", "octile", "gap", "converged", "converged_episode", "episodes_run", "env_steps"]
#: the results table's columns (the sweep's other hyperparameter axes come after ``max_steps``)
TABLE_COLUMNS_SWEEP = _FIRST + _ROW
_TYPES = {"shard": "string", "algo": "string", "reward": "string", "map": "string", "schedule": "string",
          "trained": "bool_", "reached": "bool_", "converged": "bool_", "alpha": "float64", "gamma": "float64",
          "q_init": "float64", "optimum": "float64", "scen_optimal": "float64", "octile": "float64", "gap": "float64",
          "eps_final": "float64", "eps0": "float64", "eps_min": "float64", "decay": "float64"}


def import_ray():
    """The ``ray`` module, or a ValueError with :data:`RAY_MISSING` (one line).

    Example:
        >>> try:
        ...     _ = import_ray()
        ... except ValueError as e:
        ...     assert str(e) == RAY_MISSING
    """
    try:
        import ray
    except ImportError:
        raise ValueError(RAY_MISSING) from None
    return ray


def default_ray() -> "tuple[str, str | None]":
    """Where a sweep runs when no ``--ray`` is given: ``("local", None)`` where Ray imports, else
    ``("none", RAY_ABSENT_NOTE)`` (in-process, with the note to print).

    Example:
        >>> where, note = default_ray()
        >>> (where, note) in {("local", None), ("none", RAY_ABSENT_NOTE)}
        True
    """
    try:
        import_ray()
    except ValueError:
        return "none", RAY_ABSENT_NOTE
    return "local", None


def _columns(spec: SweepSpec) -> list[str]:
    extra = [k for k in HYPER_KEYS if k in spec.axes and k not in _FIRST]
    return _FIRST + extra + _ROW


def _task(sh: Shard, spec: SweepSpec) -> dict:
    return {"id": sh.id, "settings": sh.settings, "map_path": sh.map_path, "hyper": sh.hyper,
            "overrides": sh.overrides, "backend": spec.backend, "device": spec.device,
            "threads": max(1, int(spec.ray.get("num_cpus", 1)))}


def run_shard(task: dict) -> dict:
    """Train one shard (a plain dict from the plan) and return its JSON-ready result; never raises.

    The result holds ``table`` (one dict per row, :data:`TABLE_COLUMNS_SWEEP` and the sweep's
    other axes), or ``error`` (``"ExceptionType: message"``) when the shard failed.

    Example:
        >>> from iql_torch.experiments import parse_sweep, plan_shards
        >>> spec = parse_sweep({"maps": ["shipped:empty-8-8"], "rows": 1, "episodes": 100})
        >>> sh = plan_shards(spec)[0]
        >>> r = run_shard({"id": sh.id, "settings": sh.settings, "map_path": sh.map_path, "hyper": sh.hyper,
        ...                "overrides": sh.overrides, "backend": "torch", "device": "cpu"})
        >>> r["table"][0]["reached"], r["table"][0]["env_seed"]
        (True, 0)
    """
    s, hp = task["settings"], task["hyper"]
    t0 = time.perf_counter()
    try:
        device = task.get("device", "cpu")
        if device == "auto":
            import torch

            device = "cuda" if torch.cuda.is_available() else "cpu"
        r0, r1 = s["rows"]
        res = run_bench(map_spec=task["map_path"], rows=r1 - r0, first_row=r0, algo=s["algo"], episodes=hp["episodes"],
                        seed=s["seed"] * ROW_SEED_STRIDE, repeat=hp["repeat"], alpha=hp["alpha"], gamma=hp["gamma"],
                        q_init=hp["q_init"], reward=hp["reward"], max_steps=hp.get("max_steps"), device=device,
                        backend=task.get("backend", "auto"), overrides=task["overrides"] or None)
    except Exception as e:  # noqa: BLE001 -- a shard's failure is reported, the sweep goes on
        msg = str(e).splitlines()[0] if str(e) else ""
        return {"format": SHARD_FORMAT, "id": task["id"], "error": f"{type(e).__name__}: {msg}",
                "wall_s": time.perf_counter() - t0}
    head = {"shard": task["id"], "algo": s["algo"], **hp, "max_steps": res["settings"]["max_steps"]}
    table = []
    for r in res["rows"]:
        table.append({**head, "map": s["map"], "seed": s["seed"], "row": r["row"], "env_seed": r["seed"],
                      "start_x": r["start"][0], "start_y": r["start"][1], "goal_x": r["goal"][0],
                      "goal_y": r["goal"][1], "optimum": r["optimum"], "scen_optimal": r["scen_optimal"],
                      "trained": r["trained"], "reached": r["reached"], "moves": r["moves"], "octile": r["octile"],
                      "gap": r["gap"], "converged": r["converged"], "converged_episode": r["converged_episode"],
                      "episodes_run": r["episodes"], "env_steps": r["env_steps"]})
    return {"format": SHARD_FORMAT, "id": task["id"], "settings": s, "table": table,
            "backend": res["settings"]["backend"], "device": str(device), "host": socket.gethostname(),
            "wall_s": time.perf_counter() - t0}


def _ray_task(task: dict) -> dict:
    """A Ray worker's entry: its threads set to the task's CPUs, then :func:`run_shard`."""
    import torch

    if torch.get_num_threads() != task["threads"]:
        torch.set_num_threads(task["threads"])
    return run_shard(task)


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


def _write_table(path: Path, rows: list[dict], cols: list[str]) -> Path:
    if path.suffix == ".csv":
        return write_atomic(path, _csv(rows, cols))
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {c: pa.array([r.get(c) for r in rows], type=getattr(pa, _TYPES.get(c, "int64"))()) for c in cols}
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


@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes:
        shards: shards in the plan.
        reused: shards finished before (``resume``).
        ran: shards run now.
        failed: one dict per failed shard (``id``, ``map``, ``map_path``, ``settings``, ``error``).
        table: the results table's path.
        rows: its rows.
        summary: :func:`summarise_sweep`.
        wall_s: seconds.
        rows_per_s: rows run now / wall_s.

    Example:
        >>> SweepResult(3, 1, 2, [], Path("r.csv"), 6, [], 2.0).rows_per_s
        0.0
    """

    shards: int
    reused: int
    ran: int
    failed: list
    table: Path
    rows: int
    summary: list
    wall_s: float
    rows_per_s: float = 0.0
    notes: list = field(default_factory=list)


def _fmt_s(s: float) -> str:
    return f"{s:.0f}s" if s < 120 else f"{s / 60:.1f}min" if s < 7200 else f"{s / 3600:.1f}h"


def run_sweep(sweep, out, *, ray: str = "local", resume: bool = False, workers: "int | None" = None,
              progress: "Callable[[float, str], None] | None" = None,
              on_failure: "Callable[[dict], None] | None" = None) -> SweepResult:
    """Run every missing shard of a sweep (a file or a :class:`SweepSpec`) and write the tables in ``out``.

    ``ray``: ``"none"`` (in-process, one shard after another), ``"local"`` (a local Ray with
    ``workers`` CPUs, default all; an already started Ray is used as it is), ``"auto"`` (the
    running cluster) or a cluster address. ``resume``: reuse the shard files in ``out``
    (without it, an ``out`` holding shard files is an error). ``progress(fraction, text)``
    after each shard; ``on_failure(failure)`` for each failed shard.

    Raises:
        ValueError: a bad sweep file (:class:`~iql_torch.experiments.ConfigError`), Ray
            asked for but not installed (:data:`RAY_MISSING`), shard files without ``resume``.

    Example:
        >>> import pathlib, tempfile
        >>> from iql_torch.experiments import parse_sweep
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> spec = parse_sweep({"maps": ["shipped:empty-8-8"], "rows": 2, "episodes": 100, "rows_per_shard": 1,
        ...                    "table": "csv"})
        >>> a = run_sweep(spec, d / "a", ray="none")
        >>> (d / "a" / "shards" / f"{plan_shards(spec)[1].id}.json").unlink()  # as if it never finished
        >>> b = run_sweep(spec, d / "a", ray="none", resume=True)
        >>> (b.reused, b.ran), (d / "a" / "results.csv").read_text() == _csv(read_table(a.table), _columns(spec))
        ((1, 1), True)
    """
    t0 = time.perf_counter()
    spec = sweep if isinstance(sweep, SweepSpec) else load_sweep(sweep)
    if not isinstance(ray, str) or not ray:
        raise ValueError(f"--ray: expected none, local, auto or an address, got {ray!r}")
    if workers is not None and ray != "local":
        raise ValueError(f"--workers {workers} sizes the local Ray (--ray local), not --ray {ray}")
    ray_mod = None if ray == "none" else import_ray()  # before any work
    out = check_out_dir(Path(out), "--out")
    shards = plan_shards(spec)
    cols = _columns(spec)
    sdir = out / "shards"
    have = {p.stem: p for p in sdir.glob("*.json")} if sdir.is_dir() else {}
    if have and not resume:
        raise ValueError(f"--out {out} already holds shard results: pass --resume to finish that sweep (only the "
                         "missing shards run), or choose another --out")
    sdir.mkdir(parents=True, exist_ok=True)
    fmt = spec.table
    if fmt == "auto":
        try:
            import pyarrow.parquet  # noqa: F401
            fmt = "parquet"
        except ImportError:
            fmt = "csv"
    done, notes = {}, []
    for sh in shards:
        if sh.id in have:
            data, why = _load_shard(have[sh.id], sh)
            if data is None:
                notes.append(f"shard {sh.id}: its file {have[sh.id]} is damaged or not this shard's ({why}); run again")
            else:
                done[sh.id] = data
    reused = len(done)
    write_atomic(out / "plan.json", json.dumps({"format": "iql_torch.sweep-plan/1", "sweep": spec.source,
                                                "shards": [{"id": s.id, "map_path": s.map_path, **s.settings}
                                                           for s in shards]}, indent=1) + "\n")
    partial = out / "results.partial.csv"
    write_atomic(partial, _csv([r for s in shards if s.id in done for r in done[s.id]["table"]], cols))
    todo = [s for s in shards if s.id not in done]
    total_rows = sum(s.n_rows for s in shards)
    state = {"rows": sum(s.n_rows for s in shards if s.id in done), "new": 0, "n": reused, "lost": 0}
    failed: list = []
    t_run = time.perf_counter()

    def handle(sh: Shard, res: dict) -> None:
        state["n"] += 1
        if "error" in res:
            f = {"id": sh.id, "map": sh.settings["map"], "map_path": sh.map_path, "error": res["error"],
                 "settings": {k: sh.settings[k] for k in ("algo", "seed", "rows")} | sh.hyper}
            failed.append(f)
            state["lost"] += sh.n_rows
            if on_failure is not None:
                on_failure(f)
        else:
            write_atomic(sdir / f"{sh.id}.json", json.dumps(res, indent=1) + "\n")
            with open(partial, "a", encoding="utf-8") as fh:
                fh.write(_csv(res["table"], cols, header=False))
            done[sh.id] = res
            state["rows"] += sh.n_rows
            state["new"] += sh.n_rows
        if progress is not None:
            secs = time.perf_counter() - t_run
            rate = state["new"] / secs if secs > 0 else 0.0
            left = total_rows - state["rows"] - state["lost"]
            eta = f", ETA {_fmt_s(left / rate)}" if rate > 0 and left > 0 else ""
            fails = f" ({len(failed)} failed)" if failed else ""
            progress(state["n"] / max(1, len(shards)), f"shards {state['n']}/{len(shards)}{fails}, rows "
                     f"{state['rows']}/{total_rows}, {rate:.1f} rows/s{eta}")

    if progress is not None:
        progress(state["n"] / max(1, len(shards)), f"shards {reused}/{len(shards)}{' (resumed)' if reused else ''}, rows "
                 f"{state['rows']}/{total_rows}")
    if ray_mod is None:
        for sh in todo:
            handle(sh, run_shard(_task(sh, spec)))
    else:
        _run_on_ray(ray_mod, ray, workers, spec, todo, handle)
    rows = [r for s in shards if s.id in done for r in done[s.id]["table"]]
    table = _write_table(out / f"results.{fmt}", rows, cols)
    summary = summarise_sweep(rows, [c for c in cols if c in spec.axes and len(spec.axes[c]) > 1])
    write_atomic(out / "summary.csv", _csv(summary, list(summary[0]) if summary else ["algo", "map"]))
    write_atomic(out / "failures.json", json.dumps(failed, indent=1) + "\n")
    partial.unlink()
    wall = time.perf_counter() - t0
    run_s = time.perf_counter() - t_run
    return SweepResult(len(shards), reused, len(todo) - len(failed), failed, table, len(rows), summary, wall,
                       state["new"] / run_s if run_s > 0 else 0.0, notes)


def _run_on_ray(ray, address: str, workers, spec: SweepSpec, todo: list, handle) -> None:
    """Submit the shards as Ray tasks (at most a few per CPU in flight) and hand each result over as it comes."""
    started = False
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        else:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
        started = True
    try:
        opts = {"num_cpus": spec.ray.get("num_cpus", 1), "num_gpus": spec.ray.get("num_gpus", 0),
                "max_retries": spec.ray.get("max_retries", 3)}
        if "memory" in spec.ray:
            opts["memory"] = spec.ray["memory"]
        have = ray.cluster_resources()
        for k, name in (("num_cpus", "CPU"), ("num_gpus", "GPU")):
            if address == "local" and opts[k] > have.get(name, 0):  # a local Ray cannot grow: the task would wait forever
                raise ValueError(f"[ray] {k} = {opts[k]:g}: more than the {have.get(name, 0):g} {name}s of the local Ray")
        remote = ray.remote(_ray_task).options(**opts)
        window = max(4, 4 * int(have.get("CPU", 1)))
        queue, pending = list(todo), {}
        while queue or pending:
            while queue and len(pending) < window:
                sh = queue.pop(0)
                pending[remote.remote(_task(sh, spec))] = sh
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                sh = pending.pop(ref)
                try:
                    res = ray.get(ref)
                except Exception as e:  # noqa: BLE001 -- a worker that died past its retries
                    msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
                    res = {"id": sh.id, "error": f"{type(e).__name__}: {msg}"}
                handle(sh, res)
    finally:
        if started:
            ray.shutdown()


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

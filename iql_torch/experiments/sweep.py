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

import json
import logging
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from iql_torch.core.schema import from_keys
from iql_torch.learn import AlgoConfig
from iql_torch.core.files import write_atomic
from iql_torch.train import TrainSettings

from .targets import check_out_dir
from .bench_maps import run_bench
from .sweep_spec import ROW_SEED_STRIDE, SHARD_FORMAT, Shard, SweepSpec, load_sweep, plan_shards
from .sweep_table import (
    TABLE_COLUMNS_SWEEP, _columns, _csv, _load_shard, _write_table, check_shard_rows, format_sweep_summary, read_table,
    summarise_sweep,
)

__all__ = ["RAY_MISSING", "RAY_ABSENT_NOTE", "default_ray", "SweepResult", "import_ray", "run_shard", "run_sweep"]

#: the one-line error when Ray is asked for but not installed
RAY_MISSING = "Ray is not installed: pip install -e '.[ray]' from the checkout (or --ray none runs the shards in-process)"
#: the note when ``iql-torch sweep`` is given no ``--ray`` and Ray does not import
RAY_ABSENT_NOTE = ("Ray is not installed: the shards run in-process (--ray none); pip install -e '.[ray]' "
                   "from the checkout runs them on a local Ray")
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
        res = run_bench(map_spec=task["map_path"], rows=r1 - r0, first_row=r0, algo=s["algo"],
                        seed=s["seed"] * ROW_SEED_STRIDE, learner=from_keys(AlgoConfig, hp),
                        train=from_keys(TrainSettings, hp), reward=hp["reward"], max_steps=hp.get("max_steps"),
                        device=device, backend=task.get("backend", "auto"), overrides=task["overrides"] or None)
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

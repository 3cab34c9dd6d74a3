"""Benchmark a learner on the rows of a Moving AI scenario file (``iql-torch bench-maps``).

Each of the first N rows of a ``.scen`` file becomes one batch element (its own start and
goal on the shared map, seed ``seed + row``); the whole batch is one batched run (one
native call on the native backend, so its progress shows the start and the end). Per row the
report gives the learned greedy path (moves and octile length), the exact optimum from the
planner (which should equal the file's ``optimal_length``), whether the greedy path reached
the goal and when the stop rule fired; overall, the success rate and the mean relative
optimality gap ``octile / optimum - 1`` over the successful rows.

Example:
    >>> res = run_bench(map_spec="empty-8-8", rows=3, train=TrainSettings(max_episodes=400))
    >>> res["overall"]["rows"], [r["optimum_matches_scen"] for r in res["rows"]]
    (3, [True, True, True])
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable

from iql_torch.learn import AlgoConfig
from iql_torch.train import TrainSettings, check_run_size, train_tabular
from iql_torch.world import (
    GridProblem, load_scenarios, path_length, resolve_scen, scenario_file_beside, shortest_path_lengths,
)

from .inputs import map_spec_for_scen, resolve_map
from .outputs import environment_info
from .run import algo_configs
from .settings import BENCH_DEFAULTS, LEARNER_OPTIONS, ReproduceSettings, dataclass_defaults, settings_record

_DEFAULTS = dataclass_defaults(ReproduceSettings)  # the run options (reward, device, backend, capture) as reproduce's

__all__ = ["resolve_bench_inputs", "run_bench", "format_bench", "scenario_warnings"]


def resolve_bench_inputs(map_spec=None, scen=None):
    """``(grid_map, scenarios, map_source, scen_source)`` from a map and/or a scenario file.

    * ``scen`` only: the map named in its first row, looked up beside the file, then
      among the shipped maps;
    * ``map_spec`` only: the map's own scenarios (shipped, or a ``.scen`` beside it, or
      for an ASCII map without one, the row its ``S`` and ``G`` markers make);
    * both: the given pair (sizes and endpoints are checked against the map).

    Example:
        >>> m, sc, _, _ = resolve_bench_inputs("random-32-32-10")
        >>> m.width, len(sc) > 0
        (32, True)
    """
    if map_spec is None and scen is None:
        raise ValueError("give --scen FILE and/or --map MAP")
    scen_path = None if scen is None else resolve_scen(scen)
    if map_spec is None:
        map_spec = map_spec_for_scen(scen_path)
    grid_map, own, map_source = resolve_map(map_spec)
    if scen_path is None:
        if not own:
            raise ValueError(f"map {grid_map.name!r} has no scenario file beside it: give --scen FILE")
        p = Path(map_source) if not map_source.startswith("shipped:") else None
        if p is None:
            scen_source = f"shipped:{grid_map.name}"
        else:
            beside = scenario_file_beside(p)
            scen_source = str(beside) if beside is not None else f"{map_source} (S/G markers)"
        return grid_map, own, map_source, scen_source
    return grid_map, load_scenarios(scen_path, grid_map), map_source, str(scen_path)


def run_bench(
    map_spec=None,
    scen=None,
    rows: int = BENCH_DEFAULTS["rows"],
    algo: str = BENCH_DEFAULTS["algo"],
    seed: int = BENCH_DEFAULTS["seed"],
    *,
    learner: "AlgoConfig | None" = None,
    train: "TrainSettings | None" = None,
    reward: str = _DEFAULTS["reward"],
    max_steps: int | None = None,
    device: str = _DEFAULTS["device"],
    backend: str = _DEFAULTS["backend"],
    capture: str = _DEFAULTS["capture"],
    progress: "Callable[[float, str], None] | None" = None,
    strict: bool = BENCH_DEFAULTS["strict"],
    keep_paths: bool = False,
    first_row: int = 0,
    overrides: "dict | None" = None,
) -> dict:
    """Train ``algo`` on the first ``rows`` scenarios as one batch; per-row and overall results.

    Returns a JSON-ready dict: ``settings``, ``map``, ``warnings`` (:func:`scenario_warnings`:
    rows naming another map, an ``optimal_length`` the planner disagrees with), ``rows`` (one
    dict per scenario row, with its own ``warning``) and ``overall`` (``success_rate`` and
    ``mean_gap`` over the trained rows, ...). A row whose start is its goal is solved
    trivially (0 moves, ``trained`` False) and not trained. ``strict``: any warning is a
    ValueError, before training. ``first_row``: start at this 0-based row (row i still uses seed
    ``seed + i``, so a row's numbers do not depend on where a run starts). ``learner``: an
    :class:`~iql_torch.learn.AlgoConfig` whose command-line settings (``alpha``, ``gamma``,
    ``q_init``, ``shaping``, ``trace_lambda``, ``planning_steps``, ``planning``, ...) the named
    ``algo`` takes, alpha rescaled as :func:`~iql_torch.experiments.algo_configs` does (None: the
    defaults); ``train``: the budgets and the stop rule, a :class:`~iql_torch.train.TrainSettings`
    (None: its defaults); ``overrides``: more AlgoConfig fields set after those (e.g.
    ``{"eps_final": 0.01, "schedule": {"eps0": 0.5}}``). ``keep_paths`` adds ``paths``: each
    row's greedy path as (x, y) cells (``[start]`` for a trivial row; not JSON output, for figures).

    Example:
        >>> res = run_bench(map_spec="empty-8-8", rows=2, train=TrainSettings(max_episodes=200))
        >>> [(r["start"], r["goal"], r["optimum"], r["reached"]) for r in res["rows"]]
        [([0, 0], [1, 0], 1.0, True), ([5, 3], [5, 6], 3.0, True)]
        >>> res["overall"]["success_rate"], res["map"]["scen"]
        (1.0, 'shipped:empty-8-8')
    """
    learner = AlgoConfig() if learner is None else learner
    train = TrainSettings() if train is None else train
    for name, v in (("rows", rows), ("seed", seed), ("max_steps", max_steps), ("first_row", first_row)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not -(2**63) <= v < 2**63):
            raise ValueError(f"{name} must be an integer in the int64 range, got {v!r}")
    if rows < 1:
        raise ValueError(f"rows must be >= 1, got {rows}")
    if first_row < 0:
        raise ValueError(f"first_row must be >= 0, got {first_row}")
    if seed + first_row + rows - 1 >= 2**63:
        raise ValueError(f"seed {seed} + rows {first_row + rows} - 1 is past the int64 range of seeds")
    t0 = time.perf_counter()
    grid_map, scenarios, map_source, scen_source = resolve_bench_inputs(map_spec, scen)
    if not scenarios:
        raise ValueError(f"{scen_source}: no scenario rows")
    if first_row + rows > len(scenarios):
        past = f"--rows {rows}" if not first_row else f"rows {first_row}..{first_row + rows - 1}"
        raise ValueError(f"{past}: more than the {len(scenarios)} rows of {scen_source}")
    sc = scenarios[first_row:first_row + rows]
    n = len(sc)
    starts = [s.start for s in sc]
    goals = [s.goal for s in sc]
    shared = {k: getattr(learner, k) for k in ("alpha", "gamma", "q_init", *LEARNER_OPTIONS)}
    one = algo_configs([algo], **shared)
    one = [one[0].replace(**overrides)] if overrides else one
    check_run_size(sum(1 for a, b in zip(starts, goals) if a != b), grid_map.height * grid_map.width, 8,
                   max_steps or 4 * grid_map.height * grid_map.width, train, one, option="--rows")  # before the optima
    opt = shortest_path_lengths(grid_map, starts, goals).tolist()
    warnings, row_warn = scenario_warnings(grid_map, sc, opt, scen_source, first_row)
    if strict and warnings:
        more = f" (and {len(warnings) - 1} more)" if len(warnings) > 1 else ""
        raise ValueError(f"{warnings[0]}{more}; --strict makes this an error")
    seeds = [seed + first_row + i for i in range(n)]
    todo = [i for i in range(n) if starts[i] != goals[i]]  # start == goal: trivially solved, not trained
    cap = max_steps
    if todo:
        problem = GridProblem.build(grid_map, starts=[starts[i] for i in todo], goals=[goals[i] for i in todo],
                                    reward=reward, max_steps=max_steps, device=device)
        batch = train_tabular(problem, one * len(todo), train, seed=[seeds[i] for i in todo], backend=backend, progress=progress,
                              capture=None if capture == "none" else capture)  # one batch ("none": the command line's)
        g, m = batch.greedy, batch.metrics
        cap, backend_used, wall = int(problem.max_steps.max()), batch.backend, batch.wall_time
    else:
        cap = 4 * grid_map.width * grid_map.height if max_steps is None else max_steps
        backend_used, wall = "none", 0.0
    k_of = {i: k for k, i in enumerate(todo)}
    out_rows = []
    for i, s in enumerate(sc):
        common = {"row": first_row + i, "bucket": s.bucket, "start": list(s.start), "goal": list(s.goal), "seed": seeds[i],
                  "scen_optimal": s.optimal_length, "optimum": opt[i],
                  "optimum_matches_scen": _lengths_match(opt[i], s.optimal_length), "warning": row_warn[i]}
        if i not in k_of:
            out_rows.append({**common, "trained": False, "reached": True, "moves": 0, "octile": 0.0, "gap": 0.0,
                             "converged": False, "converged_episode": None, "episodes": 0, "env_steps": 0})
            continue
        k = k_of[i]
        reached = bool(g.reached[k])
        octile = float(path_length(g.path(k, grid_map.width))) if reached else None  # exact float64
        gap = (octile / opt[i] - 1.0) if reached else None
        if gap is not None and abs(gap) < 1e-12:  # rounding between two float64 sums
            gap = 0.0
        out_rows.append({
            **common, "trained": True, "reached": reached, "moves": int(g.moves[k]) if reached else None,
            "octile": octile, "gap": gap, "converged": bool(m["converged"][k]),
            "converged_episode": int(m["converged_episode"][k]) if bool(m["converged"][k]) else None,
            "episodes": int(m["episodes"][k]), "env_steps": int(m["total_steps"][k]),
            **({"time_limited": bool(m["time_limited"][k])} if "time_limited" in m else {}),
        })
    trained = [r for r in out_rows if r["trained"]]
    ok = [r for r in trained if r["reached"]]
    overall = {
        "rows": n,
        "trained_rows": len(trained),
        "trivial_rows": n - len(trained),
        "successes": len(ok),
        "success_rate": len(ok) / len(trained) if trained else None,
        "mean_gap": (sum(r["gap"] for r in ok) / len(ok)) if ok else None,
        "optimal_rows": sum(1 for r in ok if r["gap"] is not None and r["gap"] < 1e-6),
        "within_1pct": sum(1 for r in ok if r["gap"] is not None and r["gap"] <= 0.01),
        "converged": sum(r["converged"] for r in out_rows),
        "optimum_matches_scen": sum(r["optimum_matches_scen"] for r in out_rows),
        "warnings": len(warnings),
        "batch_wall_s": wall,
        "total_s": time.perf_counter() - t0,
    }
    out = {
        "format": "iql_torch.bench-maps/1",
        "settings": {"algo": algo, "rows": n, "seed": seed, **settings_record(train), **shared, "reward": reward,
                     "max_steps": cap, "device": str(device), "backend": backend_used, "strict": strict},
        "map": {"name": grid_map.name, "source": map_source, "scen": scen_source, "width": grid_map.width,
                "height": grid_map.height, "blocked_fraction": grid_map.blocked_fraction},
        "warnings": warnings,
        "rows": out_rows,
        "overall": overall,
        "environment": environment_info(str(device), backend_used),
    }
    if keep_paths:
        out["paths"] = [g.path(k_of[i], grid_map.width) if i in k_of else [tuple(s.start)] for i, s in enumerate(sc)]
    return out


def _lengths_match(planned: float, stated: float) -> bool:
    return math.isclose(planned, stated, rel_tol=1e-6, abs_tol=1e-4)


def scenario_warnings(grid_map, scenarios, optimum, scen_source: str = "scenario file",
                      first_row: int = 0) -> tuple[list[str], list]:
    """What is wrong but usable in scenario rows: a map name other than ``grid_map``'s, and an
    ``optimal_length`` that differs from the planner's ``optimum`` (one float per row);
    ``scenarios[0]`` is the file's row ``first_row``.

    Returns ``(warnings, per_row)``: the warning lines, and per row its own warning or None.

    Example:
        >>> import torch
        >>> from iql_torch.world import GridMap, Scenario
        >>> m = GridMap(torch.zeros(1, 3, dtype=torch.bool), name="line")
        >>> w, per_row = scenario_warnings(m, [Scenario(0, "other.map", 3, 1, (0, 0), (2, 0), 99.0)], [2.0], "x.scen")
        >>> print("\\n".join(w))
        x.scen: its rows name map 'other', not the map used, 'line'
        x.scen row 0: optimal_length 99 differs from the map's shortest path 2.0000
        >>> per_row
        ["optimal_length 99 differs from the map's shortest path 2.0000"]
    """
    out, per_row = [], []
    others = sorted({s.map_stem for s in scenarios} - {grid_map.name})
    if others:
        out.append(f"{scen_source}: its rows name map {', '.join(repr(o) for o in others)}, not the map used, "
                   f"{grid_map.name!r}")
    for i, (s, o) in enumerate(zip(scenarios, optimum)):
        w = None if _lengths_match(o, s.optimal_length) else (
            f"optimal_length {s.optimal_length:g} differs from the map's shortest path {o:.4f}")
        per_row.append(w)
        if w is not None:
            out.append(f"{scen_source} row {first_row + i}: {w}")
    return out, per_row


def format_bench(res: dict) -> str:
    """A plain-text table of :func:`run_bench` output, with the overall line.

    Example:
        >>> res = {"map": {"name": "m", "scen": "m.scen"}, "settings": {"algo": "iql", "episodes": 9, "backend": "torch"},
        ...        "rows": [{"row": 0, "start": [0, 0], "goal": [1, 0], "moves": 1, "octile": 1.0, "optimum": 1.0,
        ...                  "scen_optimal": 1.0, "reached": True, "gap": 0.0, "converged_episode": 12}],
        ...        "overall": {"rows": 1, "successes": 1, "success_rate": 1.0, "mean_gap": 0.0, "optimal_rows": 1,
        ...                    "converged": 1, "batch_wall_s": 0.01}}
        >>> print(format_bench(res).splitlines()[-1])
        success 1/1 (100.0%), mean optimality gap 0.00% over successful rows, 1 optimal, 1 converged; batch 0.01 s on torch
    """
    head = ["row", "start", "goal", "moves", "octile", "optimum", "scen", "reached", "gap", "conv. ep."]
    lines = []
    for r in res["rows"]:
        conv = "trivial" if r.get("trained", True) is False else (
            "–" if r["converged_episode"] is None else str(r["converged_episode"]))
        lines.append([
            str(r["row"]), f"{r['start'][0]},{r['start'][1]}", f"{r['goal'][0]},{r['goal'][1]}",
            "–" if r["moves"] is None else str(r["moves"]), "–" if r["octile"] is None else f"{r['octile']:.3f}",
            f"{r['optimum']:.3f}", f"{r['scen_optimal']:.3f}" + (" !" if r.get("warning") else ""),
            "yes" if r["reached"] else "no", "–" if r["gap"] is None else f"{100 * r['gap']:.2f}%", conv,
        ])
    widths = [max(len(x) for x in col) for col in zip(head, *lines)]
    fmt = lambda row: "  ".join(c.rjust(w) for c, w in zip(row, widths))  # noqa: E731
    o, s = res["overall"], res["settings"]
    gap = "–" if o["mean_gap"] is None else f"{100 * o['mean_gap']:.2f}%"
    title = f"{s['algo']} on {res['map']['name']} ({res['map']['scen']}), up to {s['episodes']} episodes per row"
    n_tr = o.get("trained_rows", o["rows"])
    rate = "–" if o["success_rate"] is None else f"{100 * o['success_rate']:.1f}%"
    trivial = o.get("trivial_rows", 0)
    tail = [f"success {o['successes']}/{n_tr} ({rate}), mean optimality gap {gap} over successful rows, "
            f"{o['optimal_rows']} optimal, {o['converged']} converged; batch {o['batch_wall_s']:.2f} s on {s['backend']}"
            + (f"; {trivial} trivial row{'s' if trivial != 1 else ''} (start = goal, 0 moves, not trained)"
               if trivial else "")]
    warn = [f"warning: {w}" for w in res.get("warnings", [])]
    if any(r.get("warning") for r in res["rows"]):
        warn.append("(! marks a row whose scen optimum differs from the map's)")
    return "\n".join([title, fmt(head), fmt(["-" * w for w in widths])] + [fmt(x) for x in lines] + tail + warn)

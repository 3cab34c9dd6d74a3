"""``iql-torch bench-maps --maps 'envs/*.map'``: :func:`~iql_torch.experiments.run_bench` on many maps.

Each map is benchmarked on the first ``rows`` rows of its own scenario file (the shipped
one, or the ``.scen`` beside the map file), one batch per map, one map after another.
The result holds every map's :func:`run_bench` dict (as the single-map form writes it),
one summary record per map (success, mean optimality gap, env steps, wall time) and
the totals over the maps: successes, trained rows, env steps and wall times are sums,
the success rate is successes / trained rows and the mean gap the mean over every
successful row of every map.

Example:
    >>> from iql_torch.train import TrainSettings
    >>> res = run_bench_maps("empty-8-8,empty-16-16", rows=2, train=TrainSettings(max_episodes=200))
    >>> [m["map"] for m in res["per_map"]], res["totals"]["trained_rows"]
    (['empty-8-8', 'empty-16-16'], 4)
    >>> res["totals"]["successes"] == sum(m["successes"] for m in res["per_map"])
    True
"""

from __future__ import annotations

import glob
import os
import time
from typing import Callable

from .bench_maps import resolve_bench_inputs, run_bench
from .outputs import environment_info

__all__ = ["expand_maps", "run_bench_maps", "format_bench_maps"]

_MAGIC = set("*?[")


def expand_maps(spec: str) -> list[str]:
    """The maps of a ``--maps`` value: comma-separated glob patterns (each matching ``.map``
    files, sorted), paths or shipped map names, in order, each map once.

    Example:
        >>> from iql_torch.world import shipped_path
        >>> folder = os.path.dirname(shipped_path("empty-8-8.map"))
        >>> [os.path.basename(p) for p in expand_maps(os.path.join(folder, "empty-*.map"))]
        ['empty-16-16.map', 'empty-32-32.map', 'empty-8-8.map']
        >>> expand_maps("paper-25-25, empty-8-8")
        ['paper-25-25', 'empty-8-8']
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"--maps: expected comma-separated map files, glob patterns or shipped names, got {spec!r}")
    out: list[str] = []
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            raise ValueError(f"--maps {spec!r}: an empty entry between commas")
        if _MAGIC & set(part):
            found = sorted(p for p in glob.glob(os.path.expanduser(part)) if p.endswith(".map") and os.path.isfile(p))
            if not found:
                raise ValueError(f"--maps: no .map file matches {part!r}")
        else:
            found = [part]
        out += [p for p in found if p not in out]
    return out


def run_bench_maps(
    maps: str,
    rows: int = 10,
    algo: str = "iql",
    *,
    progress_for: "Callable[[str], Callable[[float, str], None] | None] | None" = None,
    **kwargs,
) -> dict:
    """:func:`~iql_torch.experiments.run_bench` on each map of ``maps`` (:func:`expand_maps`),
    each on the first ``rows`` rows of its own scenario file; per-map summaries and totals.

    Every map and its scenario file are resolved before any training: a map without a
    scenario file is a ValueError naming it. ``progress_for(map_name)`` gives each map's
    progress callback; ``kwargs`` go to :func:`run_bench` (``seed``, ``learner``,
    ``train``, ``backend``, ...).

    Example:
        >>> from iql_torch.train import TrainSettings
        >>> res = run_bench_maps("empty-8-8", rows=2, train=TrainSettings(max_episodes=100))
        >>> res["format"], len(res["maps"]), res["maps"][0]["overall"]["rows"]
        ('iql_torch.bench-maps-multi/1', 1, 2)
    """
    if kwargs.get("map_spec") is not None or kwargs.get("scen") is not None:
        raise ValueError("give --maps, or --map / --scen for one map, not both")
    kwargs.pop("map_spec", None), kwargs.pop("scen", None)
    if isinstance(rows, bool) or not isinstance(rows, int) or rows < 1:  # before it is compared with a row count
        raise ValueError(f"rows must be an int >= 1, got {rows!r}")
    t0 = time.perf_counter()
    names = expand_maps(maps)
    for spec in names:  # every map and its scenarios, before any training
        try:
            _, scenarios, _, scen_source = resolve_bench_inputs(spec)
        except ValueError as e:
            why = str(e).replace(": give --scen FILE", "")
            raise ValueError(f"--maps: {spec}: {why}" + ("; with --maps each map needs its own .scen beside it (bench "
                             "it alone with --map and --scen)" if "no scenario file" in why else "")) from None
        if len(scenarios) < rows:
            raise ValueError(f"--maps: {spec}: --rows {rows} is more than the {len(scenarios)} rows of {scen_source}")
    results, per_map = [], []
    for spec in names:
        res = run_bench(map_spec=spec, rows=rows, algo=algo,
                        progress=None if progress_for is None else progress_for(spec), **kwargs)
        results.append(res)
        per_map.append(_summary(res))
    totals = _totals(per_map, results)
    totals["total_s"] = time.perf_counter() - t0
    first = results[0]
    settings = {k: v for k, v in first["settings"].items() if k not in ("rows", "max_steps")}
    return {
        "format": "iql_torch.bench-maps-multi/1",
        "settings": {**settings, "rows": rows, "maps": maps},
        "maps": results,
        "per_map": per_map,
        "totals": totals,
        "environment": environment_info(str(first["settings"]["device"]), first["settings"]["backend"]),
    }


_COUNTS = ("rows", "trained_rows", "successes", "success_rate", "mean_gap", "optimal_rows", "within_1pct", "converged")


def _summary(res: dict) -> dict:
    o = res["overall"]
    return {"map": res["map"]["name"], "width": res["map"]["width"], "height": res["map"]["height"],
            **{k: o[k] for k in _COUNTS}, "env_steps": sum(r["env_steps"] for r in res["rows"]),
            "batch_wall_s": o["batch_wall_s"], "total_s": o["total_s"]}


def _totals(per_map: list[dict], results: list[dict]) -> dict:
    out = {"maps": len(per_map)}
    for k in (*_COUNTS, "env_steps", "batch_wall_s"):
        out[k] = sum(m[k] for m in per_map) if k not in ("success_rate", "mean_gap") else None
    gaps = [r["gap"] for res in results for r in res["rows"] if r["trained"] and r["reached"]]
    out["success_rate"] = out["successes"] / out["trained_rows"] if out["trained_rows"] else None
    out["mean_gap"] = sum(gaps) / len(gaps) if gaps else None
    return out


def format_bench_maps(res: dict) -> str:
    """A plain-text table of :func:`run_bench_maps` output: one line per map, then the totals.

    Example:
        >>> m = {"map": "m", "width": 8, "height": 8, "rows": 2, "trained_rows": 2, "successes": 1,
        ...      "success_rate": 0.5, "mean_gap": 0.01, "optimal_rows": 0, "within_1pct": 1, "converged": 1, "env_steps": 1234,
        ...      "batch_wall_s": 0.5, "total_s": 0.6}
        >>> res = {"settings": {"algo": "iql", "episodes": 9, "backend": "native", "q_init": 0.0},
        ...        "per_map": [m], "totals": {**m, "maps": 1, "total_s": 0.7}}
        >>> print(format_bench_maps(res).splitlines()[-1])
        total (1 map)           2      1/2  50.0%          1     1.00%      1,234     0.50     0.70
    """
    head = ["map", "size", "rows", "success", "rate", "within 1%", "mean gap", "env steps", "train s", "total s"]

    def line(name, size, m):
        rate = "–" if m["success_rate"] is None else f"{100 * m['success_rate']:.1f}%"
        gap = "–" if m["mean_gap"] is None else f"{100 * m['mean_gap']:.2f}%"
        return [name, size, str(m["rows"]), f"{m['successes']}/{m['trained_rows']}", rate, str(m["within_1pct"]), gap,
                f"{m['env_steps']:,}", f"{m['batch_wall_s']:.2f}", f"{m['total_s']:.2f}"]

    lines = [line(m["map"], f"{m['width']}x{m['height']}", m) for m in res["per_map"]]
    t = res["totals"]
    total = line(f"total ({t['maps']} map{'s' if t['maps'] != 1 else ''})", "", t)
    widths = [max(len(x) for x in col) for col in zip(head, *lines, total)]
    fmt = lambda row: "  ".join(c.ljust(w) if i == 0 else c.rjust(w)  # noqa: E731
                                for i, (c, w) in enumerate(zip(row, widths)))
    s = res["settings"]
    title = (f"{s['algo']} (q_init {s['q_init']}) on {len(res['per_map'])} maps, up to {s['episodes']} episodes per "
             f"row, {s['backend']} backend")
    return "\n".join([title, fmt(head), fmt(["-" * w for w in widths])] + [fmt(x) for x in lines]
                     + [fmt(["-" * w for w in widths]), fmt(total)])

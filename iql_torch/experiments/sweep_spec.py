"""A sweep file (``iql-torch sweep --config sweep.toml``) and the shards it is cut into.

A sweep file is a flat TOML table: every hyperparameter key takes one value or a list of
values (a list is an axis of the grid), ``maps`` lists map files, globs (``envs/*.map``,
relative to the current folder) or shipped names (``shipped:*`` globs them), ``rows`` the
scenario rows per map (the first N, or ``"all"``), ``seeds`` a count or a list of seeds; an
optional ``[ray]`` table sets each task's resources. Every key's type and range are checked
when the file is read: a bad one is a :class:`~iql_torch.experiments.ConfigError` naming it.

The grid ``algos x hyperparameters x maps x seeds`` is cut into :class:`Shard` s of at most
``rows_per_shard`` consecutive rows of one map with one seed: one batch each. A shard's id is
a hash of its canonical settings (with the map's and its scenario file's content hashes), so
the same shard has the same id on any machine, in any folder, in any sweep file.
Row ``r`` with seed ``s`` trains with the env seed ``s * ROW_SEED_STRIDE + r``.

Example:
    >>> import pathlib, tempfile
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "s.toml"
    >>> _ = p.write_text('maps = ["shipped:empty-8-8"]\\nalgos = ["cql", "iql"]\\nrows = 3\\nalpha = [0.1, 0.2]\\n')
    >>> spec = load_sweep(p)
    >>> shards = plan_shards(spec)
    >>> len(shards), shards[0].settings["algo"], shards[0].settings["rows"], len(shards[0].id)
    (4, 'cql', [0, 3], 16)
"""

from __future__ import annotations

import fnmatch
import glob as _glob
import hashlib
import itertools
import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from iql_torch.learn import ABLATIONS, ALGOS
from iql_torch.world import load_scenarios, scenario_file_beside, shipped_names, shipped_path

from .bench_maps import resolve_bench_inputs
from .configfile import ConfigError, load_config_file
from .run import algo_configs
from .settings import ReproduceSettings, dataclass_defaults

__all__ = ["SHARD_FORMAT", "ROW_SEED_STRIDE", "HYPER_KEYS", "SweepSpec", "Shard", "load_sweep", "parse_sweep",
           "plan_shards", "shard_id"]

#: the format tag of a shard's settings and of its JSON file
SHARD_FORMAT = "iql_torch.sweep-shard/1"
#: row r with seed s trains with env seed ``s * ROW_SEED_STRIDE + r`` (seed 0: row r's bench-maps seed)
ROW_SEED_STRIDE = 2**20
_REP = dataclass_defaults(ReproduceSettings)


def _num(lo=None, hi=None, lo_open=False, integer=False):
    """A checker: a TOML number (an integer where ``integer``) in [lo, hi] (``lo_open``: (lo, hi])."""
    def check(v):
        if isinstance(v, bool) or not isinstance(v, int if integer else (int, float)):
            got = f"the string {v!r}" if isinstance(v, str) else f"{type(v).__name__} {v!r}"
            raise ValueError(f"expected {'an integer' if integer else 'a number'}, got {got}")
        if not integer and not math.isfinite(v):
            raise ValueError(f"expected a finite number, got {v!r}")
        if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
            raise ValueError(f"must lie in {'(' if lo_open else '['}{lo}, {hi}], got {v!r}")
        return v if integer else float(v)
    return check


def _choice(*names):
    def check(v):
        if v not in names:
            raise ValueError(f"choose from {', '.join(names)}; got {v!r}")
        return v
    return check


#: the hyperparameter keys: each may be one value or a list (an axis); None = the algorithm's own
HYPER_KEYS = {
    "alpha": _num(0.0, 1.0, lo_open=True), "gamma": _num(0.0, 1.0), "q_init": _num(),
    "episodes": _num(1, 2**63 - 1, integer=True), "repeat": _num(1, 2**63 - 1, integer=True),
    "reward": _choice("octile", "paper"), "max_steps": _num(1, 2**63 - 1, integer=True),
    "eps_final": _num(0.0, 1.0), "heuristic_episodes": _num(0, 2**63 - 1, integer=True),
    "schedule": _choice("constant", "linear", "multiplicative", "inverse"),
    "eps0": _num(0.0, 1.0), "eps_min": _num(0.0, 1.0), "decay": _num(0.0, lo_open=True),
}
_HYPER_DEFAULTS = {"alpha": _REP["alpha"], "gamma": _REP["gamma"], "q_init": _REP["q_init"],
                   "episodes": _REP["episodes"], "repeat": _REP["repeat"], "reward": _REP["reward"]}
_OVERRIDES = ("eps_final", "heuristic_episodes")  # AlgoConfig fields; schedule/eps0/eps_min/decay: its Schedule's
_SCHEDULE = {"schedule": "kind", "eps0": "eps0", "eps_min": "eps_min", "decay": "decay"}
_RAY_KEYS = {"num_cpus": _num(0.0), "num_gpus": _num(0.0), "memory": _num(0, integer=True),
             "max_retries": _num(0, 100, integer=True)}
_OTHER = ("maps", "algos", "rows", "seeds", "rows_per_shard", "backend", "device", "table", "ray")


@dataclass
class SweepSpec:
    """A checked sweep file (:func:`load_sweep`).

    Attributes:
        maps: the ``maps`` entries as written.
        algos: algorithm names.
        axes: hyperparameter key -> tuple of values (one value: a tuple of one).
        rows: first N rows per map (None: all).
        seeds: the seeds.
        rows_per_shard: rows per shard.
        backend: where a shard trains (with ``device``).
        device: ``device = "auto"``: CUDA where the worker has a GPU.
        table: ``auto`` (Parquet if pyarrow imports, else CSV), ``csv`` or ``parquet``.
        ray: task options.
        base: the folder relative ``maps`` are read from.
        source: the file.

    Example:
        >>> parse_sweep({"maps": ["shipped:empty-8-8"], "seeds": 2}).seeds
        (0, 1)
    """

    maps: tuple
    algos: tuple = ("iql",)
    axes: dict = field(default_factory=dict)
    rows: "int | None" = 8
    seeds: tuple = (0,)
    rows_per_shard: int = 64
    backend: str = "auto"
    device: str = "cpu"
    table: str = "auto"
    ray: dict = field(default_factory=dict)
    base: str = "."
    source: str = "<sweep>"


def _err(src: str, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{src}: key {key!r}: {msg}")


def parse_sweep(data: dict, source: str = "<sweep>", base: "str | os.PathLike" = ".") -> SweepSpec:
    """A :class:`SweepSpec` from a sweep file's table (keys with dashes or underscores).

    Raises:
        ConfigError: an unknown key, or a value of the wrong type or range, naming the key.

    Example:
        >>> parse_sweep({"maps": ["x.map"], "alpha": "0.1"}, "s.toml")
        Traceback (most recent call last):
        ...
        iql_torch.experiments.configfile.ConfigError: s.toml: key 'alpha': expected a number, got the string '0.1'
    """
    d = {str(k).replace("-", "_"): v for k, v in data.items()}
    known = sorted([*HYPER_KEYS, *_OTHER])
    for k in d:
        if k not in known:
            raise ConfigError(f"{source}: unknown key {k!r} (known: {', '.join(known)})")
    if "maps" not in d:
        raise _err(source, "maps", "missing: give a list of map files, globs or shipped names")
    maps = [d["maps"]] if isinstance(d["maps"], str) else d["maps"]
    if not isinstance(maps, list) or not maps or not all(isinstance(m, str) and m for m in maps):
        raise _err(source, "maps", f"expected a list of map files, globs or shipped names, got {d['maps']!r}")
    algos = d.get("algos", ["iql"])
    algos = [algos] if isinstance(algos, str) else algos
    table = {**ALGOS, **ABLATIONS}
    if not isinstance(algos, list) or not algos or not all(isinstance(a, str) for a in algos):
        raise _err(source, "algos", f"expected a list of algorithm names, got {algos!r}")
    for a in algos:
        if a not in table:
            raise _err(source, "algos", f"unknown algorithm {a!r}; choose from {', '.join(table)}")
    if len(set(algos)) != len(algos):
        raise _err(source, "algos", f"an algorithm is listed twice: {algos!r}")
    axes = {}
    for k, check in HYPER_KEYS.items():
        if k not in d:
            continue
        vals = d[k] if isinstance(d[k], list) else [d[k]]
        if not vals:
            raise _err(source, k, "an empty list")
        try:
            axes[k] = tuple(check(v) for v in vals)
        except ValueError as e:
            raise _err(source, k, str(e)) from None
        if len(set(axes[k])) != len(axes[k]):
            raise _err(source, k, f"a value is listed twice: {d[k]!r}")
    rows = d.get("rows", 8)
    if rows != "all":
        try:
            rows = _num(1, 2**20, integer=True)(rows)
        except ValueError as e:
            raise _err(source, "rows", f"{e} (or \"all\")") from None
    seeds = d.get("seeds", 1)
    try:
        if isinstance(seeds, list):
            seeds = tuple(_num(0, 2**42, integer=True)(s) for s in seeds)
            if not seeds or len(set(seeds)) != len(seeds):
                raise ValueError(f"expected distinct seeds, got {list(seeds)!r}")
        else:
            seeds = tuple(range(_num(1, 2**20, integer=True)(seeds)))
    except ValueError as e:
        raise _err(source, "seeds", f"{e} (a count, or a list of seeds in [0, 2**42])") from None
    out = {}
    for k, check in (("rows_per_shard", _num(1, 2**20, integer=True)),
                     ("backend", _choice("auto", "torch", "native")), ("table", _choice("auto", "csv", "parquet"))):
        if k in d:
            try:
                out[k] = check(d[k])
            except ValueError as e:
                raise _err(source, k, str(e)) from None
    if "device" in d and (not isinstance(d["device"], str) or not d["device"]):
        raise _err(source, "device", f"expected a device name (cpu, cuda, auto), got {d['device']!r}")
    ray = d.get("ray", {})
    if not isinstance(ray, dict):
        raise _err(source, "ray", f"expected a table ([ray]), got {ray!r}")
    ray_opts = {}
    for k, v in ray.items():
        k2 = str(k).replace("-", "_")
        if k2 not in _RAY_KEYS:
            raise ConfigError(f"{source}: unknown key 'ray.{k}' (known: {', '.join(sorted(_RAY_KEYS))})")
        try:
            ray_opts[k2] = _RAY_KEYS[k2](v)
        except ValueError as e:
            raise ConfigError(f"{source}: key 'ray.{k}': {e}") from None
    spec = SweepSpec(tuple(maps), tuple(algos), axes, None if rows == "all" else rows, seeds, ray=ray_opts,
                     device=d.get("device", "cpu"), base=os.fspath(base), source=source, **out)
    for _ in _combos(spec, source):  # every config of the grid can be built
        pass
    return spec


def load_sweep(path: "str | os.PathLike") -> SweepSpec:
    """Read and check a sweep file (TOML; YAML if PyYAML is installed): :func:`parse_sweep`.

    Example:
        >>> import pathlib, tempfile
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "s.toml"
        >>> _ = p.write_text('maps = "shipped:empty-8-8"\\nseeds = [3, 5]\\n[ray]\\nnum_cpus = 2\\n')
        >>> s = load_sweep(p)
        >>> s.seeds, s.ray
        ((3, 5), {'num_cpus': 2.0})
    """
    return parse_sweep(load_config_file(path), str(path), ".")


def _combos(spec: SweepSpec, source: str):
    """``(algo, axis values, effective AlgoConfig)`` for every algorithm x hyperparameter point."""
    keys = list(spec.axes)
    for algo in spec.algos:
        for point in itertools.product(*(spec.axes[k] for k in keys)):
            hp = {**_HYPER_DEFAULTS, **dict(zip(keys, point))}
            over = {k: hp[k] for k in _OVERRIDES if k in hp}
            sched = {v: hp[k] for k, v in _SCHEDULE.items() if k in hp}
            if sched:
                over["schedule"] = sched
            try:
                cfg = algo_configs([algo], hp["alpha"], hp["gamma"], hp["q_init"])[0]
                cfg = cfg.replace(**over) if over else cfg
            except ValueError as e:
                raise ConfigError(f"{source}: keys {', '.join(keys) or 'algos'} give {algo} a bad config: {e}") from None
            yield algo, hp, over, cfg


def _file_hash(p: "Path | None") -> "str | None":
    return None if p is None else hashlib.sha256(p.read_bytes()).hexdigest()[:16]


def _expand_maps(spec: SweepSpec) -> list[tuple[Path, str]]:
    """``(path here, what a worker loads)`` per map: a shipped map by its name (its path differs between
    installs), a file by its absolute path."""
    found, seen = [], set()
    for m in spec.maps:
        if m.startswith("shipped:"):
            names = [n for n in shipped_names() if not n.endswith(".scen")]
            hits = [(shipped_path(n), n) for n in sorted(n for n in names if fnmatch.fnmatch(n, m[8:]))]
        elif any(c in m for c in "*?["):
            hits = [(Path(h), None) for h in sorted(_glob.glob(os.path.join(spec.base, m)))]
        elif os.path.isfile(os.path.join(spec.base, m)):
            hits = [(Path(spec.base, m), None)]
        elif "/" not in m and os.sep not in m and m in shipped_names() and not m.endswith(".scen"):
            hits = [(shipped_path(m), m)]
        else:
            raise _err(spec.source, "maps", f"{m!r} is neither a map file nor a shipped map name")
        if not hits:
            raise _err(spec.source, "maps", f"{m!r} matches no file")
        for h, name in hits:
            r = h.resolve()
            if r not in seen:
                seen.add(r)
                found.append((r, name or str(r)))
    return found


def _row_count(path: Path) -> "int | None":
    """The scenario rows a map has (its ``.scen`` file's, or 1 for an ASCII map's S/G markers); None: unknown."""
    scen = scenario_file_beside(path)
    try:
        if scen is not None:
            return len(load_scenarios(scen))
        return len(resolve_bench_inputs(str(path))[1])
    except (ValueError, OSError):
        return None  # the shard reports the error when it runs


def shard_id(settings: dict) -> str:
    """The first 16 hex digits of the SHA-256 of the canonical JSON of a shard's settings.

    Example:
        >>> shard_id({"a": 1, "b": [0.1, None]}) == shard_id({"b": [0.1, None], "a": 1})
        True
    """
    text = json.dumps(settings, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Shard:
    """One batch of a sweep: ``settings`` (what the numbers depend on, hashed into ``id``), the
    map as a worker loads it (``map_path``: a shipped map's name, or a file's absolute path), and
    the axis values and AlgoConfig overrides to run it with.

    Example:
        >>> s = Shard({"algo": "iql", "rows": [0, 2]}, "/m.map", {}, {})
        >>> s.id == shard_id(s.settings), s.n_rows
        (True, 2)
    """

    settings: dict
    map_path: str
    hyper: dict
    overrides: dict

    @property
    def id(self) -> str:
        """:func:`shard_id` of the settings.

        Example:
            >>> len(Shard({"x": 1}, "", {}, {}).id)
            16
        """
        return shard_id(self.settings)

    @property
    def n_rows(self) -> int:
        """The shard's table rows (scenario rows x its one seed).

        Example:
            >>> Shard({"rows": [4, 9]}, "", {}, {}).n_rows
            5
        """
        return self.settings["rows"][1] - self.settings["rows"][0]


def plan_shards(spec: SweepSpec) -> list[Shard]:
    """Every shard of the sweep, in the table's order: algorithm, hyperparameters, map, seed, rows.

    A map with fewer scenario rows than ``rows`` gives all it has. A map whose rows cannot
    be counted (e.g. a malformed file) gets one shard of ``rows`` rows, which reports the
    error when it runs.

    Example:
        >>> spec = parse_sweep({"maps": ["shipped:empty-8-8"], "rows": 5, "rows_per_shard": 2, "seeds": [7]})
        >>> [s.settings["rows"] for s in plan_shards(spec)], plan_shards(spec)[0].settings["seed"]
        ([[0, 2], [2, 4], [4, 5]], 7)
    """
    maps = []
    for p, load_as in _expand_maps(spec):
        n = _row_count(p)
        want = (n or 1) if spec.rows is None else spec.rows if n is None else min(spec.rows, n)
        step = want if n is None else spec.rows_per_shard  # uncountable rows: one shard, to report the error once
        maps.append((p, load_as, want, step, _file_hash(p), _file_hash(scenario_file_beside(p))))
    keys = set()
    out = []
    for algo, hp, over, cfg in _combos(spec, spec.source):
        run = {k: hp.get(k) for k in ("episodes", "repeat", "reward", "max_steps")}
        given = {k: hp[k] for k in spec.axes}
        for path, load_as, n, step, msha, ssha in maps:
            for seed in spec.seeds:
                for r0 in range(0, n, step):
                    settings = {"format": SHARD_FORMAT, "algo": algo, **_HYPER_DEFAULTS, **given, **run,
                                "config": asdict(cfg), "map": path.stem, "map_sha256": msha, "scen_sha256": ssha,
                                "seed": seed, "rows": [r0, min(n, r0 + step)]}
                    sh = Shard(settings, load_as, {**_HYPER_DEFAULTS, **given}, over)
                    if sh.id not in keys:  # one map file reached twice (a copy of it elsewhere): one shard
                        keys.add(sh.id)
                        out.append(sh)
    return out

"""A sweep file (``iql-torch sweep --config sweep.toml``) and the shards it is cut into.

docs/sweeps.md lists a sweep file's keys; every key's type and range are checked when the
file is read (a bad one is a :class:`~iql_torch.experiments.ConfigError` naming it). The grid
``algos x hyperparameters x maps x seeds`` is cut into :class:`Shard` s of at most
``rows_per_shard`` consecutive rows of one map with one seed: one batch each. A shard's id is a
hash of its canonical settings (with the map's and its scenario file's content hashes), the
same on any machine, in any folder, in any sweep file.

The grid's size is worked out from its axes before any per-shard list is built: past
:data:`MAX_SHARDS` shards or :data:`MAX_RUNS` runs (table rows) it is refused in one line
naming every axis and its length. Only regular files of at most :data:`MAX_MAP_BYTES` are
read as maps and scenario files (a FIFO or a device that a glob matches is named and refused).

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

import dataclasses
import fnmatch
import glob as _glob
import hashlib
import itertools
import json
import math
import os
import reprlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

from iql_torch.core.files import open_regular
from iql_torch.core.numeric import float32_problem
from iql_torch.core.schema import check_value, key_of, specs
from iql_torch.learn import ABLATIONS, ALGOS, AlgoConfig
from iql_torch.train import BACKENDS, TrainSettings
from iql_torch.world import load_scenarios, scenario_file_beside, shipped_names, shipped_path

from .bench_maps import resolve_bench_inputs
from .configfile import ConfigError, load_config_file
from .run import algo_configs
from .settings import ReproduceSettings, dataclass_defaults

__all__ = ["SHARD_FORMAT", "ROW_SEED_STRIDE", "HYPER_KEYS", "hyper_keys", "MAX_SHARDS", "MAX_RUNS", "MAX_MAP_BYTES", "SweepSpec",
           "Shard", "check_grid", "load_sweep", "parse_sweep", "plan_shards", "shard_id"]

#: the format tag of a shard's settings and of its JSON file
SHARD_FORMAT = "iql_torch.sweep-shard/1"
#: row r with seed s trains with env seed ``s * ROW_SEED_STRIDE + r`` (seed 0: row r's bench-maps seed)
ROW_SEED_STRIDE = 2**20
#: the most shards a sweep may have (the plan holds a dict per shard, and plan.json a line)
MAX_SHARDS = 100_000
#: the most runs (results table rows, all held in memory at the end) a sweep may have
MAX_RUNS = 1_000_000
#: the largest map or scenario file a sweep reads
MAX_MAP_BYTES = 64 << 20
_REP = dataclass_defaults(ReproduceSettings)
_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxlist, _SHORT.maxstring, _SHORT.maxother = 3, 8, 60, 60


def _r(v) -> str:
    """``repr(v)``, cut short (a hostile file's value may be huge or deeply nested)."""
    return _SHORT.repr(v)


def _num(lo=None, hi=None, lo_open=False, integer=False):
    """A checker: a TOML number (an integer where ``integer``) in [lo, hi] (``lo_open``: (lo, hi])."""
    def check(v):
        if isinstance(v, bool) or not isinstance(v, int if integer else (int, float)):
            got = f"the string {_r(v)}" if isinstance(v, str) else f"{type(v).__name__} {_r(v)}"
            raise ValueError(f"expected {'an integer' if integer else 'a number'}, got {got}")
        if not integer and not math.isfinite(v if isinstance(v, float) or abs(v) < 2**1023 else math.inf):
            raise ValueError(f"expected a finite number, got {_r(v)}")
        if not integer and float32_problem(v):  # every learning setting becomes a float32 tensor
            raise ValueError(f"{_r(v)} is {float32_problem(v)}")
        if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
            raise ValueError(f"must lie in {'(' if lo_open else '['}{lo}, {hi}], got {_r(v)}")
        return v if integer else float(v)
    return check


def _choice(*names):
    def check(v):
        if v not in names:
            raise ValueError(f"choose from {', '.join(names)}; got {_r(v)}")
        return v
    return check


_SCHEDULE_KEYS = {"schedule": _choice("constant", "linear", "multiplicative", "inverse"),
                  "eps0": _num(0.0, 1.0), "eps_min": _num(0.0, 1.0), "decay": _num(0.0, lo_open=True)}
_RUN_KEYS = ("alpha", "gamma", "q_init")  # given to algo_configs; the learner's other fields are overrides


def hyper_keys(algo_cls=AlgoConfig) -> dict:
    """The hyperparameter keys of a sweep file, each with its checker (one value -> the value, or a
    ValueError): every declared sweepable setting of ``algo_cls`` (:class:`~iql_torch.learn.AlgoConfig`
    or a subclass), :class:`~iql_torch.train.TrainSettings` and :class:`~iql_torch.experiments.ReproduceSettings`
    (checked by its declaration), then the epsilon schedule's keys.

    Example:
        >>> keys = hyper_keys()
        >>> [k for k in ("alpha", "planning_steps", "episodes", "reward", "eps0") if k in keys]
        ['alpha', 'planning_steps', 'episodes', 'reward', 'eps0']
        >>> keys["alpha"](1.5)
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: alpha must be a number in (0, 1], got 1.5
    """
    out = {}
    for cls in (algo_cls, TrainSettings, ReproduceSettings):
        for name, (spec, _) in specs(cls).items():
            if spec.sweep:
                key = key_of(cls, name)
                out[key] = lambda v, _spec=spec, _key=key: check_value(_spec, _key, v)
    return {**out, **_SCHEDULE_KEYS}


#: the hyperparameter keys: each may be one value or a list (an axis); None = the algorithm's own
HYPER_KEYS = hyper_keys()
_HYPER_DEFAULTS = {"alpha": _REP["alpha"], "gamma": _REP["gamma"], "q_init": _REP["q_init"],
                   "episodes": _REP["episodes"], "repeat": _REP["repeat"], "reward": _REP["reward"]}
_SCHEDULE = {"schedule": "kind", "eps0": "eps0", "eps_min": "eps_min", "decay": "decay"}  # the Schedule's fields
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
        algo_cls: the learner's config class whose fields are the sweep's learner keys.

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
    algo_cls: type = field(default=AlgoConfig, repr=False)


def _err(src: str, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{src}: key {key!r}: {msg}")


def _axes(d: dict, hyper: dict, source: str) -> dict:
    """The hyperparameter axes of a sweep file's table: key -> tuple of checked, distinct values."""
    axes = {}
    for k, check in hyper.items():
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
            raise _err(source, k, f"a value is listed twice: {_r(d[k])}")
    return axes


def parse_sweep(data: dict, source: str = "<sweep>", base: "str | os.PathLike" = ".",
                algo_cls: type = AlgoConfig) -> SweepSpec:
    """A :class:`SweepSpec` from a sweep file's table (keys with dashes or underscores; the learner's
    keys are ``algo_cls``' declared fields, :func:`hyper_keys`).

    Raises:
        ConfigError: an unknown key, or a value of the wrong type or range, naming the key.

    Example:
        >>> parse_sweep({"maps": ["x.map"], "alpha": "0.1"}, "s.toml")
        Traceback (most recent call last):
        ...
        iql_torch.experiments.configfile.ConfigError: s.toml: key 'alpha': alpha must be a number in (0, 1], got the string '0.1'
    """
    d = {str(k).replace("-", "_"): v for k, v in data.items()}
    hyper = hyper_keys(algo_cls)
    known = sorted([*hyper, *_OTHER])
    for k in d:
        if k not in known:
            raise ConfigError(f"{source}: unknown key {k!r} (known: {', '.join(known)})")
    if "maps" not in d:
        raise _err(source, "maps", "missing: give a list of map files, globs or shipped names")
    maps = [d["maps"]] if isinstance(d["maps"], str) else d["maps"]
    if not isinstance(maps, list) or not maps or not all(isinstance(m, str) and m for m in maps):
        raise _err(source, "maps", f"expected a list of map files, globs or shipped names, got {_r(d['maps'])}")
    algos = d.get("algos", ["iql"])
    algos = [algos] if isinstance(algos, str) else algos
    table = {**ALGOS, **ABLATIONS}
    if not isinstance(algos, list) or not algos or not all(isinstance(a, str) for a in algos):
        raise _err(source, "algos", f"expected a list of algorithm names, got {_r(algos)}")
    for a in algos:
        if a not in table:
            raise _err(source, "algos", f"unknown algorithm {a!r}; choose from {', '.join(table)}")
    if len(set(algos)) != len(algos):
        raise _err(source, "algos", f"an algorithm is listed twice: {_r(algos)}")
    axes = _axes(d, hyper, source)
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
                raise ValueError(f"expected distinct seeds, got {_r(list(seeds))}")
        else:
            seeds = tuple(range(_num(1, 2**20, integer=True)(seeds)))
    except ValueError as e:
        raise _err(source, "seeds", f"{e} (a count, or a list of seeds in [0, 2**42])") from None
    out = {}
    for k, check in (("rows_per_shard", _num(1, 2**20, integer=True)),
                     ("backend", _choice(*BACKENDS)), ("table", _choice("auto", "csv", "parquet"))):
        if k in d:
            try:
                out[k] = check(d[k])
            except ValueError as e:
                raise _err(source, k, str(e)) from None
    if out.get("table") == "parquet":
        try:
            import pyarrow.parquet  # noqa: F401
        except ImportError:
            raise _err(source, "table", "'parquet' needs pyarrow, not installed here: from the checkout, "
                                        ".venv/bin/pip install -e \".[parquet]\" (or table = \"csv\")") from None
    if "device" in d and (not isinstance(d["device"], str) or not d["device"]):
        raise _err(source, "device", f"expected a device name (cpu, cuda, auto), got {_r(d['device'])}")
    ray = d.get("ray", {})
    if not isinstance(ray, dict):
        raise _err(source, "ray", f"expected a table ([ray]), got {_r(ray)}")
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
                     device=d.get("device", "cpu"), base=os.fspath(base), source=source, algo_cls=algo_cls, **out)
    check_grid(spec)  # before the grid's configs are built one by one
    for _ in _combos(spec, source):  # every config of the grid can be built
        pass
    return spec


def check_grid(spec: SweepSpec, maps: "list[tuple[int, int]] | None" = None) -> tuple[int, int]:
    """``(shards, runs)`` of the grid, or a :class:`ConfigError` past :data:`MAX_SHARDS` or :data:`MAX_RUNS`
    naming every axis and its length.

    ``maps``: ``(rows, shards per seed)`` of each map found; None: before the ``maps`` entries
    are expanded, so each counts as one map of one row (the counts are lower bounds).

    Example:
        >>> spec = parse_sweep({"maps": ["shipped:empty-8-8"], "alpha": [0.1, 0.2], "seeds": 3})
        >>> check_grid(spec, [(8, 1), (5, 1)])
        (12, 78)
        >>> check_grid(parse_sweep({"maps": ["x.map"]}), [(10**6, 1)] * 2)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.experiments.configfile.ConfigError: <sweep>: the grid has 2 shards but 2,000,000 runs (algos 1 x maps 2 x seeds 1 x 2,000,000 rows in 2 shards per seed), more than a sweep may have ...
    """
    combos = len(spec.algos) * math.prod(len(v) for v in spec.axes.values())
    lower = maps is None
    rows, chunks = (len(spec.maps), len(spec.maps)) if lower else (sum(m[0] for m in maps), sum(m[1] for m in maps))
    shards, runs = combos * len(spec.seeds) * chunks, combos * len(spec.seeds) * rows
    if shards > MAX_SHARDS or runs > MAX_RUNS:
        axes = [f"algos {len(spec.algos)}", *(f"{k} {len(v)}" for k, v in spec.axes.items()),
                f"maps {'entries ' if lower else ''}{len(spec.maps) if lower else len(maps)}", f"seeds {len(spec.seeds)}"]
        axes.append(f"rows {'all' if spec.rows is None else spec.rows} per map, {spec.rows_per_shard} per shard" if lower
                    else f"{rows:,} rows in {chunks:,} shards per seed")
        least = "at least " if lower else ""
        raise ConfigError(f"{spec.source}: the grid has {least}{shards:,} shards {'and' if shards > MAX_SHARDS else 'but'} "
                          f"{least}{runs:,} runs ({' x '.join(axes)}), more than a sweep may have ({MAX_SHARDS:,} "
                          f"shards, {MAX_RUNS:,} runs): shorten an axis or split the sweep into several files")
    return shards, runs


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
    try:
        data = load_config_file(path)
    except RecursionError:  # the TOML parser recurses once per level of nesting
        raise ConfigError(f"{path}: nested too deeply for a sweep file (its values are numbers, names or lists of them)") from None
    return parse_sweep(data, str(path), ".")


def _combos(spec: SweepSpec, source: str):
    """``(algo, axis values, effective AlgoConfig)`` for every algorithm x hyperparameter point."""
    keys = list(spec.axes)
    learner = [key_of(spec.algo_cls, n) for n, (s, _) in specs(spec.algo_cls).items() if s.sweep]
    overrides = [k for k in learner if k not in _RUN_KEYS]
    for algo in spec.algos:
        for point in itertools.product(*(spec.axes[k] for k in keys)):
            hp = {**_HYPER_DEFAULTS, **dict(zip(keys, point))}
            over = {k: hp[k] for k in overrides if k in hp}
            sched = {v: hp[k] for k, v in _SCHEDULE.items() if k in hp}
            if sched:
                over["schedule"] = sched
            try:
                cfg = algo_configs([algo], hp["alpha"], hp["gamma"], hp["q_init"])[0]
                if type(cfg) is not spec.algo_cls:  # a subclass with more fields: its defaults for them
                    cfg = spec.algo_cls(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)})
                cfg = cfg.replace(**over) if over else cfg
            except ValueError as e:
                raise ConfigError(f"{source}: keys {', '.join(keys) or 'algos'} give {algo} a bad config: {e}") from None
            yield algo, hp, over, cfg


def _file_hash(p: "Path | None", what: str, source: str) -> "str | None":
    """The content hash of a map or scenario file, read only if it is a regular file of at most MAX_MAP_BYTES."""
    if p is None:
        return None
    try:
        with open_regular(p, what, MAX_MAP_BYTES) as f:
            return hashlib.sha256(f.read(MAX_MAP_BYTES + 1)).hexdigest()[:16]
    except ValueError as e:  # not a regular file, or too large
        raise _err(source, "maps", str(e)) from None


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
        elif os.path.exists(os.path.join(spec.base, m)) and not os.path.isdir(os.path.join(spec.base, m)):
            hits = [(Path(spec.base, m), None)]  # a FIFO or a device too: refused, by name, when read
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
    found = _expand_maps(spec)
    check_grid(spec, [(1, 1)] * len(found))  # before any file is read
    maps = []
    for p, load_as in found:
        msha = _file_hash(p, "map file", spec.source)
        ssha = _file_hash(scenario_file_beside(p), "scenario file", spec.source)
        n = _row_count(p)
        want = (n or 1) if spec.rows is None else spec.rows if n is None else min(spec.rows, n)
        step = want if n is None else spec.rows_per_shard  # uncountable rows: one shard, to report the error once
        maps.append((p, load_as, want, step, msha, ssha))
    check_grid(spec, [(m[2], -(-m[2] // m[3])) for m in maps])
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

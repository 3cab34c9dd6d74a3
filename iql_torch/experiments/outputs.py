"""What a reproduction writes: ``results.json``, the tables, ``config.toml``, ``history.npz``
and the figures (Figs. 2-5, the value heatmap and the greedy arrows), each file written atomically.

* :func:`write_outputs` -- every file into one folder;
* :func:`results_dict` -- the content of ``results.json`` (format ``iql_torch.reproduce/1``),
  made JSON-safe by :func:`json_clean`; :func:`environment_info` -- versions and machine;
* :func:`copy_config_file` -- the config file given, saved verbatim beside the results.

Every file is written by :func:`~iql_torch.core.files.write_atomic` (a failure
names the file and leaves no temporary file).

Example:
    >>> import json, tempfile
    >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
    >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("iql",)))
    >>> out = Path(tempfile.mkdtemp())
    >>> _ = write_outputs(rep, out, figures=False)
    >>> json.loads((out / "results.json").read_text())["format"]
    'iql_torch.reproduce/1'
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import platform
import subprocess
from pathlib import Path

import torch

from iql_torch.learn import ABLATIONS

from iql_torch.core.files import write_atomic
from .configfile import loads_toml, write_toml
from .figures import plot_paths, plot_policies, plot_steps
from .inputs import map_digest
from .run import Reproduction, algo_configs
from .tables import csv_text, markdown_report, table_rows

__all__ = ["results_dict", "environment_info", "write_outputs", "json_clean", "copy_config_file"]


def _git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def environment_info(device: str, backend: str) -> dict:
    """Versions and machine facts recorded with every result.

    Example:
        >>> sorted(environment_info("cpu", "torch"))[:3]
        ['backend', 'device', 'git_commit']
    """
    try:  # the installed version, without importing torchrl (slow to import)
        from importlib.metadata import version

        trl = version("torchrl")
    except Exception:  # pragma: no cover - torchrl is a dependency, but never fail a report on it
        trl = None
    return {
        "iql_torch": _pkg_version(),
        "torch": torch.__version__,
        "torchrl": trl,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "device": str(device),
        "backend": backend,
        "threads": torch.get_num_threads(),
        "git_commit": _git_commit(),
        "git_dirty": _git_dirty(),
    }


def _pkg_version() -> str | None:
    try:
        from importlib.metadata import version
        return version("iql_torch")
    except Exception:  # not installed: a source checkout on PYTHONPATH
        pass
    try:
        return loads_toml((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())["project"]["version"]
    except Exception:
        return None


def _git_dirty() -> bool | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        return bool(out.stdout.strip()) if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def results_dict(rep: Reproduction) -> dict:
    """The content of ``results.json`` (timings only under ``"timing"``).

    Example:
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30, algos=("iql",)))
        >>> d = results_dict(rep)
        >>> d["format"], d["map"]["start"], d["map"]["goal"], len(d["runs"])
        ('iql_torch.reproduce/1', [0, 0], [1, 0], 2)
    """
    s = rep.settings
    m = rep.grid_map
    configs = algo_configs(s.algo_names(), s.alpha, s.gamma, s.q_init, **s.learner_options())
    return {
        "format": "iql_torch.reproduce/1",
        "settings": {**s.as_dict(), "algo_names": s.algo_names(), "max_steps_effective": rep.max_steps},
        "algo_configs": {a: dataclasses.asdict(c) for a, c in zip(s.algo_names(), configs)},
        "map": {"name": m.name, "source": rep.map_source, "width": m.width, "height": m.height,
                "blocked_fraction": m.blocked_fraction, "sha256_16": map_digest(m),
                "start": list(rep.start), "goal": list(rep.goal)},
        "optimum": rep.optimum,
        "summary": rep.summary,
        "ablation_summary": rep.ablation_summary,
        "runs": rep.runs,
        "environment": environment_info(s.device, rep.result.backend),
        "timing": rep.timing,
    }


def json_clean(obj):
    """A JSON-safe copy of nested dicts, lists and tuples: NaN and infinities become None,
    tuples lists, and dict keys strings (so ``json.dumps`` writes strict JSON).

    Example:
        >>> json_clean({"a": float("nan"), 1: (2.5, float("inf")), "b": [True, None]})
        {'a': None, '1': [2.5, None], 'b': [True, None]}
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_clean(v) for v in obj]
    return obj


def copy_config_file(out_dir, name: str, content: bytes) -> Path:
    """Save the bytes of the config file a run was given, verbatim, as ``out_dir / config_used<suffix>``.

    The suffix is the one of ``name`` (``config_used.toml`` for a name without one);
    written atomically (:func:`write_atomic`). Returns the written path.

    Example:
        >>> import tempfile
        >>> p = copy_config_file(tempfile.mkdtemp(), "mine.yaml", b"seeds: 2\\n")
        >>> p.name, p.read_bytes()
        ('config_used.yaml', b'seeds: 2\\n')
        >>> copy_config_file(p.parent, "settings", b"seeds = 2\\n").name
        'config_used.toml'
    """
    return write_atomic(Path(out_dir) / f"config_used{Path(name).suffix or '.toml'}", content)


def write_outputs(rep: Reproduction, out_dir, *, config: dict | None = None, figures: bool = True,
                  config_file: "tuple[str, bytes] | None" = None) -> list[Path]:
    """Write tables, ``results.json``, ``config.toml``, ``history.npz`` and figures into ``out_dir``.

    ``config`` is the effective configuration to save (default: the settings).
    ``config_file`` is ``(name, content)`` of the config file the run was given (read
    when the run started); it is copied verbatim as ``config_used<suffix of name>``
    (``config_used.toml`` for a name without a suffix). Returns the written paths.

    Example:
        >>> import tempfile
        >>> from iql_torch.experiments import ReproduceSettings, run_reproduction
        >>> rep = run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=30))
        >>> files = write_outputs(rep, tempfile.mkdtemp(), config_file=("my.yaml", b"seeds: 2\\n"))
        >>> [f.name for f in files]  # doctest: +NORMALIZE_WHITESPACE
        ['table1.md', 'table1.csv', 'results.json', 'config_used.yaml', 'config.toml', 'history.npz',
         'fig2_paths.png', 'fig3_5_steps.png', 'fig_values.png', 'fig_policy.png']
        >>> files[3].read_bytes()
        b'seeds: 2\\n'
    """
    import numpy as np

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise type(e)(e.errno, f"cannot make the output folder {out}: {e.strerror or e}") from None
    written = []
    paper = rep.grid_map.name == "paper-25-25"
    write_atomic(out / "table1.md", markdown_report(rep, rep.summary, "Table I (reproduction)", paper))
    write_atomic(out / "table1.csv", csv_text(table_rows(rep, rep.summary)))
    written += [out / "table1.md", out / "table1.csv"]
    if rep.ablation_summary:
        write_atomic(out / "ablations.md", markdown_report(rep, rep.ablation_summary, "Ablations", False))
        write_atomic(out / "ablations.csv", csv_text(table_rows(rep, rep.ablation_summary)))
        written += [out / "ablations.md", out / "ablations.csv"]
    write_atomic(out / "results.json", json.dumps(json_clean(results_dict(rep)), indent=1) + "\n")
    written.append(out / "results.json")
    header = "effective configuration (defaults < config file < flags)\nrerun with: iql-torch reproduce --config config.toml"
    if config_file is not None:
        used = copy_config_file(out, *config_file)
        written.append(used)
        header += f"\nthe config file given, {config_file[0]}, is copied verbatim as {used.name}"
    cfg = config if config is not None else rep.settings.as_dict()
    write_toml(out / "config.toml", cfg, header=header)
    written.append(out / "config.toml")
    m = rep.result.metrics
    if "steps_history" in m:
        buf = io.BytesIO()
        np.savez_compressed(
            buf, steps=m["steps_history"].numpy(), success=m["success_history"].numpy(),
            episodes=m["episodes"].numpy(), algos=np.array(rep.result.algos), seeds=np.array(rep.seeds),
        )
        write_atomic(out / "history.npz", buf.getvalue())
        written.append(out / "history.npz")
    if figures:
        written.append(plot_paths(rep, out / "fig2_paths.png"))
        main = [a for a in rep.settings.algo_names() if a not in ABLATIONS]
        written.append(plot_steps(rep, out / "fig3_5_steps.png", main))
        abl = [a for a in rep.settings.algo_names() if a in ABLATIONS]
        if abl:
            refs = [a for a in ("iql", "cql") if a in main]  # reference panels above the ablations
            written.append(plot_steps(rep, out / "fig_ablations_steps.png", abl, references=refs))
        written += plot_policies(rep, out)  # value heatmap and greedy arrows
    return written

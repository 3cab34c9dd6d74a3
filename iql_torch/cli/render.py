"""``iql-torch render``: pictures of a saved run (:func:`cmd_render`), and the inputs it draws from.

A saved run (``reproduce`` / ``train --out DIR``) keeps its settings and per-run records in
``results.json`` but no Q-tables, so :func:`run_from_results` trains it again: the numbers
are a function of the settings and seeds (on either backend), and the re-run's records
are checked against the saved ones. A checkpoint (``train --checkpoint FILE``) holds the
Q-tables themselves (:func:`run_from_checkpoint`).

Example:
    >>> import tempfile
    >>> from pathlib import Path
    >>> d = Path(tempfile.mkdtemp())
    >>> from iql_torch.cli import main
    >>> main(["train", "--map", "empty-8-8", "--episodes", "20", "--seeds", "2", "--out", str(d), "--quiet"])
    ... # doctest: +ELLIPSIS
    empty-8-8: iql, ...
    0
    >>> src = run_from_results(d)
    >>> src.problem.batch, src.labels
    (2, ['iql, seed 0', 'iql, seed 1'])
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from iql_torch.experiments import RESULT_KEYS, ReproduceSettings

from .options import PROG

__all__ = ["RunSource", "run_from_results", "run_from_checkpoint", "cmd_render"]

_KEEP = RESULT_KEYS  # the settings that determine the numbers (a time limit does not: it is left out)


@dataclass
class RunSource:
    """What ``render`` draws from: the prepared batch (``prep``: problem, configs, seeds,
    train settings), its Q-tables ``q`` [B, S, A] (None: not trained yet) and a label per env.

    Example:
        >>> RunSource(None, None, ["iql, seed 0"]).labels
        ['iql, seed 0']
    """

    prep: object
    q: "torch.Tensor | None"
    labels: list
    records: "list | None" = None  # the saved per-run records (results.json's "runs")
    where: str = "results.json"

    @property
    def problem(self):
        """The batch's :class:`~iql_torch.world.GridProblem`."""
        return self.prep.problem

    def train(self, progress=None) -> "torch.Tensor":
        """Train the prepared batch again; its Q-tables (``q``), after checking that the
        re-run's per-run records equal the saved ``records`` (ValueError if not)."""
        from iql_torch.experiments import finish, json_clean
        from iql_torch.train import train_tabular

        prep = self.prep
        batch = train_tabular(prep.problem, prep.configs, prep.train_settings, seed=prep.seeds, progress=progress)
        runs = json.loads(json.dumps(json_clean(finish(prep, batch).runs)))
        if self.records is not None and runs != self.records:
            raise ValueError(f"{self.where}: training the run again gave other per-run records than the saved "
                             "ones (another version of iql_torch, or an edited file)")
        self.q = batch.q
        return self.q


def _labels(prep) -> list[str]:
    return [f"{c.name}, seed {s}" for c, s in zip(prep.configs, prep.seeds)]


def _check_digest(prep, want, where: str) -> None:
    from iql_torch.experiments import map_digest

    if want is not None and map_digest(prep.grid_map) != want:
        raise ValueError(f"{where}: the map {prep.grid_map.name!r} is not the one the run used (its obstacles "
                         f"differ); give the run's map with --map")


def run_from_results(run_dir, *, train: bool = True, progress=None, map_spec=None) -> RunSource:
    """The run saved in ``run_dir/results.json``, prepared and (``train``) trained again.

    ``map_spec`` names the map where the saved one (a shipped name or a path, as given to
    the run) is not found from here. ValueError when the folder has no readable
    ``results.json`` or its map is not found (or is not the run's: the digests differ);
    :meth:`RunSource.train` (called here with ``train``) when the re-run's per-run records
    differ from the saved ones.

    Example:
        >>> import tempfile
        >>> run_from_results(tempfile.mkdtemp())  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: --run ...: no results.json there (give a folder written by reproduce or train)
    """
    from iql_torch.experiments import prepare

    run_dir = Path(run_dir)
    f = run_dir / "results.json"
    if not f.is_file():
        raise ValueError(f"--run {run_dir}: no results.json there (give a folder written by reproduce or train)")
    try:
        data = json.loads(f.read_text())
        s, m = data["settings"], data["map"]
        kw = {k: (tuple(s[k]) if isinstance(s[k], list) else s[k]) for k in _KEEP if k in s}
        source = str(m["source"]).removeprefix("shipped:")
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{f}: not a results.json of reproduce or train ({type(e).__name__}: {e})") from None
    try:
        prep = prepare(ReproduceSettings(map=map_spec or source, **kw))
    except FileNotFoundError:
        if map_spec is not None:
            raise
        raise ValueError(f"{f}: the run's map {source!r} is not found from here; give it with --map") from None
    _check_digest(prep, m.get("sha256_16"), str(f))
    src = RunSource(prep, None, _labels(prep), data.get("runs"), str(f))
    if train:
        src.train(progress)
    return src


def run_from_checkpoint(path, map_spec=None) -> RunSource:
    """The Q-tables of a ``train`` checkpoint with the batch they belong to.

    ``map_spec`` names the map where the checkpoint's (its name) is not a shipped map.

    Example:
        >>> import tempfile
        >>> run_from_checkpoint(Path(tempfile.mkdtemp()) / "none.pt")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        FileNotFoundError: no checkpoint at .../none.pt
    """
    import torch

    from iql_torch.experiments import prepare
    from iql_torch.train import load_checkpoint

    data = load_checkpoint(path)
    cfg = data["config"]
    kw = {k: (tuple(cfg[k]) if isinstance(cfg[k], list) else cfg[k]) for k in _KEEP if k in cfg}
    prep = prepare(ReproduceSettings(map=map_spec or cfg.get("map"), **kw))
    _check_digest(prep, cfg.get("map_sha256_16"), f"--checkpoint {path}")
    q = data["state"].get("q")
    want = (prep.problem.batch, prep.problem.n_cells, prep.problem.n_actions)
    if not isinstance(q, torch.Tensor) or tuple(q.shape) != want:
        raise ValueError(f"--checkpoint {path}: its Q-table is {getattr(q, 'shape', q)!r}, not {want}")
    bad = ~torch.isfinite(q) if q.is_floating_point() else None
    if bad is not None and bool(bad.any()):
        i = int(bad.flatten().nonzero()[0])
        raise ValueError(f"{path}: checkpoint entry q holds {float(q.flatten()[i])} at flat index {i} (Q-tables must "
                         f"be finite): a damaged or edited file")
    return RunSource(prep, q, _labels(prep))


#: the most panels one picture draws (``--envs``: one panel each)
MAX_PANELS = 64

_SUFFIXES = {"heatmap": (".png", ".svg"), "arrows": (".png", ".svg"), "paths": (".png", ".svg"),
             "episode": (".gif",), "learning": (".gif",)}


def cmd_render(opts: dict, config_file=None) -> int:
    """Run ``iql-torch render`` with resolved options; returns 0.

    Example:
        >>> from iql_torch.cli import resolve_options
        >>> opts, _ = resolve_options("render", {"out": "x.png"})
        >>> cmd_render(opts)
        Traceback (most recent call last):
        ...
        ValueError: give --run DIR or --checkpoint FILE
    """
    import iql_torch.viz as viz
    from iql_torch.experiments import ProgressBar, check_out_file

    what = opts["what"]
    if (opts["run"] is None) == (opts["checkpoint"] is None):
        raise ValueError("give --run DIR or --checkpoint FILE" + (", not both" if opts["run"] else ""))
    if opts["out"] is None:
        raise ValueError(f"give --out FILE ({' or '.join(_SUFFIXES[what])})")
    out = Path(opts["out"])
    if out.suffix.lower() not in _SUFFIXES[what]:
        raise ValueError(f"--out {out}: --what {what} writes {' or '.join(_SUFFIXES[what])}")
    check_out_file(out, "--out")  # before any training
    envs = list(opts["envs"])
    if len(envs) > MAX_PANELS:
        raise ValueError(f"--envs: {len(envs)} envs, one panel each; a picture draws at most {MAX_PANELS}")
    if what in ("episode", "learning") and len(envs) != 1:
        raise ValueError(f"--what {what} draws one env; give one index with --envs")
    if opts["checkpoint"] is not None:
        src = run_from_checkpoint(opts["checkpoint"], opts["map"])
    else:
        src = run_from_results(opts["run"], train=False, map_spec=opts["map"])
    p = src.problem.to("cpu")
    envs = viz.env_list(envs, p.batch)  # before any training
    if src.q is None and what != "learning":
        bar = ProgressBar("render", quiet=opts["quiet"])
        src.train(bar)
        bar.close()
    labels = [src.labels[b] for b in envs]
    if what == "heatmap":
        viz.save_figure(viz.heatmap_figure(src.q, p, envs, labels=labels), out)
    elif what == "arrows":  # arrows only where the learner updated Q (the rest kept the initial table)
        from iql_torch.learn import init_q

        q0 = init_q(src.prep.configs, p.n_cells, p.n_actions, problem=p)
        visited = (src.q.detach().cpu() != q0.cpu()).any(-1)
        viz.save_figure(viz.arrows_figure(src.q, p, envs, labels=labels, visited=visited), out)
    elif what == "paths":
        viz.save_figure(viz.path_figure(p, envs, source=src.q, labels=labels), out)
    elif what == "episode":
        viz.episode_gif(src.q, p, out, envs[0])
    else:
        prep = src.prep
        snaps = viz.learning_snapshots(p, prep.configs, prep.train_settings, prep.seeds, envs[0], opts["every"])
        viz.learning_gif(snaps, p, out, envs[0], label=labels[0])
        if not opts["quiet"]:
            sys.stderr.write(f"{PROG}: env {envs[0]} trained again on its own, a frame every {opts['every']} "
                             f"episodes ({len(snaps)} frames)\n")
    print(f"wrote {out} ({what} of {'; '.join(labels)})")
    return 0

"""The map-conditioned planner benchmark (``benchmarks/neural_planner.py``): its settings, runs and reports.

* :data:`COMMON`, :data:`SIZES`, :data:`VARIANTS`, :data:`NAMED_ONLY` -- the settings of every
  run, per map size and per variant (net + algorithm, curricula);
* :func:`grid`, :func:`run_one` -- the runs of one call, and one ``train_neural`` run (a
  curriculum's first stages too);
* :func:`summary`, :func:`print_table`, :func:`load_records`, :func:`plot_curves` -- the
  table and the figure of docs/neural-results.md from the run records.

Example:
    >>> grid([8], {8: [0]})[:2]
    [(8, 'Conv + DQN', 0), (8, 'VIN (default init) + DQN', 0)]
"""

from __future__ import annotations

import fnmatch
import json
import math
import statistics
import tempfile
import time
from pathlib import Path

BUNDLE_FORMAT = "iql_torch.bundle/1"

#: shared by every run (train-neural options: NeuralSettings.from_options)
COMMON = dict(envs=16, frames_per_batch=64, updates_per_batch=16, lr=1e-3, gamma=0.99, target_update=100,
              eps_start=1.0, eps_end=0.05, eps_decay=0.5, n_eval=200)
#: per map size: train-neural options (frames, the VIN's iterations >= the longest path in moves, the step cap),
#: the default seeds and the variants left out by default (what fitted the CPU time we had)
SIZES = {8: dict(settings=dict(frames=8192, vin_k=16, max_steps=64), seeds=(0, 1),
                 skip=("VIN + neural IQL from 8x8",)),
         16: dict(settings=dict(frames=4096, vin_k=32, max_steps=128), seeds=(0,), skip=("VIN (default init) + DQN",)),
         32: dict(settings=dict(frames=8192, vin_k=64, max_steps=256), seeds=(0,),
                  skip=("VIN (default init) + DQN",))}
#: the VIN-Bellman net (train-neural options)
BELLMAN = dict(net="vin", vin_init="shifts", vin_boundary="frame", vin_terminal="goal", vin_kernel="fixed",
               vin_discount=COMMON["gamma"])


def _from_8x8_32k(first: str, **net) -> dict:
    """The 32k + 4k curriculum's 16x16 stage: 4096 frames from the net of ``first``'s 32 768-frame 8x8 run, fine-tuned
    gently (learning rate 2e-4, epsilon from 0.5); ``net``: the net and algorithm (those of ``first``)."""
    return dict(net, lr=2e-4, eps_start=0.5, frames=4096, sizes=(16,), first=dict(size=8, variant=first, frames=32768))


#: label -> train-neural option overrides (and ``frames``: the run's, instead of the size's; ``evals``: held-out
#: evaluations after the one at frame 0, default 4; ``first``: a curriculum's previous stage; ``sizes``: the
#: only map sizes it runs at, named or not)
VARIANTS = {
    "Conv + DQN": dict(net="conv", algo="dqn"),
    "VIN (default init) + DQN": dict(net="vin", algo="dqn", vin_init="default"),
    "VIN + DQN": dict(net="vin", algo="dqn", vin_init="shifts"),
    "VIN + neural IQL": dict(net="vin", algo="iql", vin_init="shifts"),
    # a curriculum: a longer 8x8 run of "VIN + neural IQL" (same seed), then this size from its net (init_from),
    # fine-tuned gently (a lower learning rate, epsilon from 0.5: the net already plans); frames and wall count
    # both stages; the curve's first point is the 8x8 net on these maps, untrained here
    "VIN + neural IQL from 8x8": dict(net="vin", algo="iql", vin_init="shifts", lr=2e-4, eps_start=0.5,
                                        first=dict(size=8, variant="VIN + neural IQL", frames=32768)),
    # "VIN-Bellman": VINQNet(boundary="frame", terminal="goal", kernel="fixed", discount=gamma): no floor under V and
    # every pass a discounted Bellman backup over the learned reward image (docs/neural.md, "the VIN-Bellman
    # options"); a curriculum 8x8 -> 16x16 -> 32x32 of it, each stage from the last one's net
    "VIN (frame + goal) + neural IQL": dict(net="vin", algo="iql", vin_init="shifts", vin_boundary="frame",
                                           vin_terminal="goal", sizes=(8,)),
    "VIN-Bellman + DQN": dict(BELLMAN, algo="dqn", frames=16384, sizes=(8,)),
    "VIN-Bellman + neural IQL": dict(BELLMAN, algo="iql", frames=16384, sizes=(8,)),
    "VIN-Bellman + DQN from 8x8": dict(BELLMAN, algo="dqn", lr=2e-4, eps_start=0.5, frames=2048, sizes=(16,),
                                       first=dict(size=8, variant="VIN-Bellman + DQN", frames=16384)),
    "VIN-Bellman + neural IQL from 8x8": dict(BELLMAN, algo="iql", lr=2e-4, eps_start=0.5, frames=2048, sizes=(16,),
                                              first=dict(size=8, variant="VIN-Bellman + neural IQL", frames=16384)),
    # the frames of the pad VIN's curriculum ("VIN + neural IQL from 8x8"): 32 768 on 8x8, then 4096 on 16x16
    "VIN-Bellman + neural IQL from 8x8 (32k + 4k)": _from_8x8_32k("VIN-Bellman + neural IQL", **BELLMAN, algo="iql"),
    "VIN-Bellman + DQN from 8x8 (32k + 4k)": _from_8x8_32k("VIN-Bellman + DQN", **BELLMAN, algo="dqn"),
    # EBU: neural IQL's backward update with plain epsilon-greedy exploration (no staged exploration)
    "VIN-Bellman + EBU": dict(BELLMAN, algo="ebu", frames=16384, sizes=(8,)),
    "VIN-Bellman + EBU from 8x8 (32k + 4k)": _from_8x8_32k("VIN-Bellman + EBU", **BELLMAN, algo="ebu"),
    # the reactive conv net (three 3x3 layers: it sees 7x7 around each cell) through the same curriculum
    "Conv + neural IQL": dict(net="conv", algo="iql", sizes=(8,)),
    "Conv + EBU": dict(net="conv", algo="ebu", sizes=(8,)),
    "Conv + DQN from 8x8 (32k + 4k)": _from_8x8_32k("Conv + DQN", net="conv", algo="dqn"),
    "Conv + neural IQL from 8x8 (32k + 4k)": _from_8x8_32k("Conv + neural IQL", net="conv", algo="iql"),
    "Conv + EBU from 8x8 (32k + 4k)": _from_8x8_32k("Conv + EBU", net="conv", algo="ebu"),
    "VIN-Bellman + neural IQL from 16x16": dict(
        BELLMAN, algo="iql", lr=2e-4, eps_start=0.5, frames=1024, evals=1, sizes=(32,),
        first=dict(size=16, variant="VIN-Bellman + neural IQL from 8x8", frames=2048)),
}
#: run only when named in --variants (the default grid stays the table it was)
NAMED_ONLY = tuple(v for v in VARIANTS if v.startswith(("VIN (frame", "VIN-Bellman")) or "(32k + 4k)" in v
                   or v in ("Conv + neural IQL", "Conv + EBU"))


def grid(sizes: list[int], seeds: dict[int, list[int]], variants: list[str] | None = None) -> list[tuple]:
    """The runs of one call, ``(size, variant, seed)`` in order: the named ``variants`` at the sizes each runs at,
    or (None) the default table's, every variant but a size's ``skip`` and :data:`NAMED_ONLY`.

    Example:
        >>> grid([8, 16], {8: [0], 16: [1]}, ["Conv + EBU"])
        [(8, 'Conv + EBU', 0)]
    """
    named = variants is not None
    return [(size, v, s) for size in sizes for s in seeds[size] for v in (variants if named else VARIANTS)
            if size in VARIANTS[v].get("sizes", (size,))
            and (named or (v not in SIZES[size]["skip"] and v not in NAMED_ONLY))]


def run_dir(root: Path, size: int, variant: str, frames: int, seed: int) -> Path:
    """Where a run keeps its train-neural directory under ``root`` (``--out``).

    Example:
        >>> run_dir(Path("runs"), 8, "VIN + DQN", 8192, 0).as_posix()
        'runs/8x8-VIN_+_DQN-8192f-seed0'
    """
    return root / f"{size}x{size}-{variant.replace(' ', '_')}-{frames}f-seed{seed}"


def stage_frames(size: int, variant: str, frames_scale: float = 1.0, frames: int | None = None) -> int:
    """The frames a run makes: ``frames``, else its variant's, else its size's (times ``frames_scale``),
    at least one batch.

    Example:
        >>> stage_frames(8, "VIN + DQN"), stage_frames(8, "VIN-Bellman + DQN", 0.5)
        (8192, 8192)
        >>> stage_frames(16, "Conv + DQN", 1e-9), stage_frames(16, "Conv + DQN", frames=100)
        (64, 100)
    """
    n = frames or VARIANTS[variant].get("frames") or SIZES[size]["settings"]["frames"]
    return max(COMMON["frames_per_batch"], int(n * frames_scale))


def run_one(size: int, variant: str, seed: int, frames_scale: float = 1.0, frames: int | None = None,
            firsts: dict | None = None, out: Path | None = None, stages: Path | None = None) -> dict:
    """One train_neural run on ``random:{size}x{size}:0.2``; its record (also ``out/record.json``).

    A variant with ``first=dict(size=, variant=, frames=)`` starts from the net of that run (same seed),
    trained first (or taken from ``firsts``, ``{(size, variant, frames, seed): (record,
    checkpoint)}``, where it is also kept) in its :func:`run_dir` under ``stages`` (a temporary
    one if None; a directory that holds the stage's ``record.json`` and checkpoint from an
    earlier call is reused); its record counts every stage's frames and wall time. ``out``:
    the run's directory (its checkpoint), None for none.

    Example (one batch of frames and 200 held-out maps: seconds, so not run here; the
    tests run such calls):
        >>> rec = run_one(8, "Conv + DQN", 0, frames=64)  # doctest: +SKIP
        >>> rec["size"], rec["variant"], rec["frames"], rec["first"]  # doctest: +SKIP
        (8, 'Conv + DQN', 64, None)
    """
    import torch

    from iql_torch.rl import NeuralSettings, train_neural

    torch.set_num_threads(1)
    firsts = {} if firsts is None else firsts
    sz = dict(SIZES[size]["settings"])
    sz["frames"] = stage_frames(size, variant, frames_scale, frames)
    var = {k: v for k, v in VARIANTS[variant].items() if k not in ("frames", "evals", "sizes")}
    kw = {**COMMON, **sz, **var, "pool": f"random:{size}x{size}:0.2", "seed": seed,
          "eval_every": max(1, sz["frames"] // VARIANTS[variant].get("evals", 4))}
    first = kw.pop("first", None)
    base = None
    if first is not None:
        eff = stage_frames(first["size"], first["variant"], frames_scale, first["frames"])  # the frames it runs
        key = (first["size"], first["variant"], eff, seed)
        if key not in firsts:
            if stages is None:
                stages = Path(tempfile.mkdtemp(prefix="neural-planner-"))
            d = run_dir(stages, first["size"], first["variant"], eff, seed)
            done = d / "record.json"  # a first stage a run before this one finished (under --out): reused
            if done.is_file() and (d / "checkpoint.pt").is_file():
                print(f"  reusing the first stage in {d}", flush=True)
                firsts[key] = (json.loads(done.read_text()), d / "checkpoint.pt")
            else:
                # (the first stage runs its own frames, whatever --frames says for this one)
                firsts[key] = (run_one(first["size"], first["variant"], seed, frames_scale, first["frames"], firsts,
                                       out=d, stages=stages), d / "checkpoint.pt")
        base, kw["init_from"] = firsts[key][0], str(firsts[key][1])
    if kw["net"] != "vin":
        kw.pop("vin_k")
    t0, c0 = time.perf_counter(), time.process_time()
    r = train_neural(NeuralSettings.from_options(kw), out=out)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rec = r.to_json()
    gap = "-" if math.isnan(r.final_gap) else f"{100 * r.final_gap:.1f} %"
    total_frames = r.frames + (base["frames"] if base else 0)
    total_wall = wall + (base["wall_s"] if base else 0.0)
    # CPU time (this process, one thread): what the run costs whatever else shares the machine (None where a
    # first stage was recorded without it)
    total_cpu = None if base and base.get("cpu_s") is None else cpu + (base["cpu_s"] if base else 0.0)
    print(f"  {size}x{size} {variant:26} seed {seed}: success {r.final_success:.3f} (random {r.random_success:.3f}), "
          f"gap {gap}, {total_frames} frames, {total_wall:.0f} s"
          + ("" if total_cpu is None else f" ({total_cpu:.0f} s CPU)"), flush=True)
    record = {"size": size, "variant": variant, "seed": seed, "curve": rec["curve"], "final_success": r.final_success,
              "final_gap": rec["final_gap"], "random_success": r.random_success, "frames": total_frames,
              "wall_s": total_wall, "cpu_s": total_cpu, "updates": r.updates + (base["updates"] if base else 0),
              "settings": rec["settings"],
              "first": None if base is None else {"size": base["size"], "variant": base["variant"],
                                                   "frames": base["frames"], "wall_s": base["wall_s"],
                                                   "cpu_s": base.get("cpu_s"),
                                                   "final_success": base["final_success"], "first": base["first"]}}
    if out is not None:
        firsts[(size, variant, sz["frames"], seed)] = (record, Path(out) / "checkpoint.pt")
        (Path(out) / "record.json").write_text(json.dumps(record, indent=1) + "\n")
    return record


def summary(records: list[dict]) -> list[dict]:
    """Per (size, variant): success and gap mean / std over seeds, the random policy, frames, wall and CPU time
    per run (CPU None where a record has none).

    Example:
        >>> rec = dict(size=8, variant="VIN + DQN", final_gap=None, random_success=0.2, frames=64, wall_s=1.0)
        >>> (row,) = summary([dict(rec, seed=0, final_success=0.5, cpu_s=1.0), dict(rec, seed=1, final_success=0.7)])
        >>> round(row["success"], 3), row["seeds"], row["cpu_s"]
        (0.6, 2, None)
    """
    rows = []
    for size in sorted({r["size"] for r in records}):
        for v in VARIANTS:
            rs = [r for r in records if r["size"] == size and r["variant"] == v]
            if not rs:
                continue
            fs = [r["final_success"] for r in rs]
            gs = [r["final_gap"] for r in rs if r["final_gap"] is not None]
            rows.append({"size": size, "variant": v, "seeds": len(rs), "success": statistics.mean(fs),
                         "success_std": statistics.stdev(fs) if len(fs) > 1 else 0.0,
                         "gap": statistics.mean(gs) if gs else None,
                         "random": statistics.mean(r["random_success"] for r in rs), "frames": rs[0]["frames"],
                         "wall_s": statistics.mean(r["wall_s"] for r in rs),
                         "cpu_s": None if any(r.get("cpu_s") is None for r in rs)
                         else statistics.mean(r["cpu_s"] for r in rs)})
    return rows


def print_table(rows: list[dict]) -> None:
    """Print :func:`summary` rows as the Markdown table of docs/neural-results.md.

    Example:
        >>> print_table([dict(size=8, variant="A", success=0.5, success_std=0.0, gap=0.1, seeds=1, random=0.2,
        ...                   frames=64, wall_s=3.0, cpu_s=None)])  # doctest: +ELLIPSIS
        | maps | net + algo | ...
        | --- | ...
        | 8x8 | A | 0.500 ± 0.000 | 10.0 % | 1 | 0.200 | 64 | 3 s | - |
    """
    print("| maps | net + algo | held-out success (mean ± std) | mean gap | seeds | random policy | frames | wall / run "
          "| CPU / run |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        gap = "-" if r["gap"] is None else f"{100 * r['gap']:.1f} %"
        print(f"| {r['size']}x{r['size']} | {r['variant']} | {r['success']:.3f} ± {r['success_std']:.3f} | {gap} | "
              f"{r['seeds']} | {r['random']:.3f} | {r['frames']} | {r['wall_s']:.0f} s | "
              + ("-" if r["cpu_s"] is None else f"{r['cpu_s']:.0f} s") + " |")


def _runs(d: dict) -> list[dict] | None:
    """A benchmark JSON's ``runs``, or a run's ``record.json`` as a list of one; None for anything else."""
    if "runs" in d:
        return d["runs"]
    return [d] if {"size", "variant", "seed", "curve"} <= d.keys() else None


def load_records(paths) -> list[dict]:
    """The run records in result files: a benchmark JSON's ``runs``, one run's ``record.json`` (a curriculum's
    first stage under ``--out``, e.g. the 8x8 stage of a 16x16 run), or a ``bundle.py`` summary
    (``FILE.json``: every run record in it; ``FILE.json:GLOB``: those of the files whose names match).

    Example:
        >>> f = Path(tempfile.mkdtemp()) / "record.json"
        >>> _ = f.write_text(json.dumps({"size": 8, "variant": "A", "seed": 0, "curve": []}))
        >>> [(r["size"], r["variant"]) for r in load_records([f])]
        [(8, 'A')]
    """
    records = []
    for p in paths:
        path, pattern = (str(p).split(".json:", 1)[0] + ".json", str(p).split(".json:", 1)[1]) \
            if ".json:" in str(p) else (str(p), "")
        d = json.loads(Path(path).read_text())
        if d.get("format") == BUNDLE_FORMAT:
            found = [r for name, f in d["files"].items() if fnmatch.fnmatch(name, pattern or "*")
                     for r in (_runs(f) or [])]
            if not found:
                raise SystemExit(f"{p}: no neural_planner.py runs in that summary")
            records += found
            continue
        if _runs(d) is None:
            raise SystemExit(f"{p}: neither a neural_planner.py result (runs) nor a run's record.json")
        records += _runs(d)
    return records


def plot_curves(records: list[dict], path: Path):
    """Held-out success against frames, one panel per map size, a line per (variant, seed).

    A curriculum stage's line starts at the frames of the stages before it (its first point
    is the previous stage's net on this size's maps, untrained here); the dotted line is the
    random policy. Returns the matplotlib figure.

    Example:
        >>> rec = dict(size=8, variant="A", seed=0, frames=10, curve=[[0, 0.1, None], [10, 0.5, 0.1]],
        ...            random_success=0.2)
        >>> fig = plot_curves([rec], Path(tempfile.mkdtemp()) / "c.png")
        >>> [ax.get_title() for ax in fig.axes]
        ['random:8x8:0.2']
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted({r["size"] for r in records})
    # one colour per net + algorithm across the panels (a curriculum's stages share it)
    family = lambda v: v.split(" from ")[0]  # noqa: E731
    colours = {f: f"C{i}" for i, f in enumerate(dict.fromkeys(family(r["variant"]) for r in records))}
    fig, axes = plt.subplots(1, len(sizes), figsize=(5 * len(sizes), 4), squeeze=False)
    for ax, size in zip(axes[0], sizes):
        rs = sorted((r for r in records if r["size"] == size), key=lambda r: (r["variant"], r["seed"]))
        seen = set()
        for r in rs:
            before = r["frames"] - r["curve"][-1][0]  # the earlier stages' frames
            label = None if r["variant"] in seen else f"{r['variant']} ({sum(x['variant'] == r['variant'] for x in rs)} seeds)"
            seen.add(r["variant"])
            ax.plot([before + c[0] for c in r["curve"]], [c[1] for c in r["curve"]], marker="o", ms=3,
                    color=colours[family(r["variant"])], label=label)
        if rs:
            ax.axhline(statistics.mean(r["random_success"] for r in rs), color="grey", ls=":", label="random policy")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("frames (all stages)")
        ax.set_ylabel(f"held-out success, fresh {size}x{size} maps")
        ax.set_title(f"random:{size}x{size}:0.2")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return fig

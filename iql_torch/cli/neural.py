"""``iql-torch train-neural`` (:func:`cmd_train_neural`: one run, or a ``--recipe``'s stages) and ``evaluate``'s
passes of a VIN policy (:func:`vin_passes`).

Example:
    >>> from iql_torch.cli import OPTIONS
    >>> [o.flag for o in OPTIONS["train-neural"] if o.dest == "recipe"]
    ['--recipe']
"""

from __future__ import annotations

import sys
from pathlib import Path

from .options import OPTIONS, PROG
from .report import command_line, neural_summary

__all__ = ["cmd_train_neural", "vin_passes", "evaluation_notes"]


def vin_passes(policy, opts: dict):
    """``evaluate``'s passes of a VIN policy: ``--vin-k`` fixed, else until the values converge (``--vin-tol``,
    ``--vin-max-k``). None for other nets, else a function of the pool giving the JSON's record after the run.

    Example:
        >>> from iql_torch.rl import VINQ
        >>> net = VINQ(8, k=3)
        >>> vin_passes(net, {"vin_k": None, "vin_tol": None, "vin_max_k": None, "checkpoint": "v.pt"}) is not None
        True
        >>> net.module.tol
        0.001
    """
    name, tol, cap = type(policy).__name__, opts["vin_tol"], opts["vin_max_k"]
    if opts.get("vin_legal"):
        if not hasattr(policy, "legal_moves"):
            raise ValueError(f"--vin-legal applies to a VIN policy; {opts['checkpoint']} holds a {name}")
        policy.legal_moves()
    legal = {"legal": True} if opts.get("vin_legal") else {}  # (the JSON's record: --vin-legal given)
    if opts["vin_k"] is not None:
        if not hasattr(policy, "with_k"):
            raise ValueError(f"--vin-k applies to a VIN or GPPN policy; {opts['checkpoint']} holds a {name}")
        if tol is not None or cap is not None:
            raise ValueError("--vin-tol and --vin-max-k set the passes when --vin-k does not: give one or the other")
        policy.with_k(opts["vin_k"])
        return lambda pool: {"rule": "fixed", "k": opts["vin_k"], **legal}
    if not hasattr(policy, "until_converged"):
        if tol is not None or cap is not None:
            raise ValueError(f"--vin-tol and --vin-max-k apply to a VIN policy; {opts['checkpoint']} holds a {name}")
        return None
    policy.until_converged(1e-3 if tol is None else tol, cap)

    def record(pool) -> dict:
        used, net = policy.module.passes_used, policy.module
        top = 4 * (pool.height + pool.width) if cap is None else cap
        return {"rule": "converge", "tol": net.tol, "max_k": top, "trained_k": net.k, "plans": len(used), **legal,
                "min": min(used, default=None), "max": max(used, default=None),
                "mean": sum(used) / len(used) if used else None, "capped": sum(1 for u in used if u >= top)}

    return record


_NEURAL_RUN_ONLY = ("out", "resume", "tensorboard", "threads", "quiet", "recipe")


def _neural_resume_command(opts: dict) -> str:
    """The command line that continues this train-neural run: its non-default options and --resume."""
    return command_line("train-neural", OPTIONS["train-neural"], opts, ("resume", "quiet"), ["--resume"])


def evaluation_notes(res: dict, passes, pool) -> list[str]:
    """Add ``by_length`` (success by optimal length) and a VIN's ``settings.vin_passes`` (``passes``: what
    :func:`vin_passes` returned) to ``evaluate``'s result ``res``; the lines ``evaluate`` prints for them.

    Example:
        >>> res = {"rows": [{"optimum": 3.0, "reached": True, "gap": 0.0}], "settings": {}}
        >>> evaluation_notes(res, None, None), res["by_length"][0]["bucket"]
        (['success by optimal length: 0-16 1/1'], '0-16')
    """
    from iql_torch.experiments import success_by_length

    res["by_length"] = buckets = success_by_length(res["rows"])
    lines = ["success by optimal length: " + ", ".join(f"{b['bucket']} {b['successes']}/{b['rows']}"
                                                      for b in buckets if b["rows"])]
    if passes is not None:
        res["settings"]["vin_passes"] = p = passes(pool)
        if p["rule"] == "converge" and p["plans"]:
            lines.append(f"VIN passes until the values converge (tol {p['tol']:g}): {p['min']} to {p['max']}, mean "
                         f"{p['mean']:.1f} over {p['plans']} plans" +
                         (f", {p['capped']} at the cap" if p["capped"] else ""))
    return lines


def cmd_train_neural(opts: dict, config_file: "tuple[str, bytes] | None" = None) -> int:
    """``iql-torch train-neural``: one run into ``--out``, or the stages of ``--recipe`` (0, 130 if interrupted).

    Example:
        >>> from iql_torch.cli import resolve_options
        >>> opts, _ = resolve_options("train-neural", {"recipe": "planner", "resume": True})
        >>> cmd_train_neural(opts)
        Traceback (most recent call last):
        ...
        ValueError: --resume continues one run: give the stage's own command (printed when a stage is interrupted), not --recipe
    """
    import torch

    given = set(opts.pop("given", ()))
    torch.set_num_threads(opts["threads"])
    if opts["recipe"] is None:
        return _train_neural_run(opts)
    from iql_torch.experiments import check_out_dir

    from .recipe import recipe_stages

    if opts["resume"]:
        raise ValueError("--resume continues one run: give the stage's own command (printed when a stage is "
                         "interrupted), not --recipe")
    check_out_dir(opts["out"], "--out")
    stages = recipe_stages(opts["recipe"], opts, given, OPTIONS["train-neural"])
    from iql_torch.rl import check_neural_size

    for i, (_, stage) in enumerate(stages):  # a later stage's bad settings, size or folder: refused before training
        try:
            check_neural_size(_stage_settings(stage))
            _check_fresh(stage)
        except ValueError as e:
            raise ValueError(f"--recipe {opts['recipe']}, stage {i + 1} ({stage['pool']}): {e}") from None
    for i, (where, stage) in enumerate(stages):
        if not opts["quiet"]:
            sys.stderr.write(f"{PROG}: --recipe {opts['recipe']}: stage {i + 1} of {len(stages)}: {stage['pool']}, "
                             f"{stage['frames']} frames, into {where}\n")
        code = _train_neural_run(stage)
        if code:
            return code
    return 0


def _check_fresh(opts: dict) -> None:
    """Refuse a run into an ``--out`` that holds a checkpoint, unless it resumes it."""
    ck = Path(opts["out"]) / "checkpoint.pt"
    if ck.exists() and not opts["resume"]:
        raise ValueError(f"checkpoint {ck} exists: pass --resume to continue it, or choose another --out")


def _stage_settings(opts: dict):
    """The :class:`~iql_torch.rl.NeuralSettings` of train-neural's resolved options (the run-only ones left out)."""
    from iql_torch.rl import NeuralSettings

    return NeuralSettings.from_options({k: v for k, v in opts.items() if k not in _NEURAL_RUN_ONLY})


def _train_neural_run(opts: dict) -> int:
    """One train-neural run of ``opts`` (into ``opts["out"]``): 0, or 130 when interrupted (its resume line)."""
    from iql_torch.experiments import ProgressBar, check_out_dir
    from iql_torch.rl import train_neural
    from iql_torch.train import TrainingInterrupted

    out = check_out_dir(opts["out"], "--out")
    settings = _stage_settings(opts)
    _check_fresh(opts)
    bar = ProgressBar("train-neural", quiet=opts["quiet"])
    try:
        r = train_neural(settings, out, resume=opts["resume"], progress=bar, tensorboard=opts["tensorboard"])
    except TrainingInterrupted as e:
        bar.close()
        sys.stderr.write(f"\n{PROG}: interrupted after {e.steps_done} frames; checkpoint {e.checkpoint} written; "
                         f"continue with:\n  {_neural_resume_command(opts)}\n")
        return 130
    bar.close()
    print("\n".join(neural_summary(settings, r, out)))
    return 0

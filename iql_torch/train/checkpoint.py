"""Checkpoints of the torch loop: atomic writes, format checks and checkpointed training."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import torch

from iql_torch.world import GridProblem

from .backend import capture_kwargs
from .batch import _done_text, _torch_progress
from .loop import FusedTrainer
from .results import TrainResult
from .settings import TrainSettings, per_env_seeds

__all__ = ["CHECKPOINT_FORMAT", "save_checkpoint", "load_checkpoint", "check_checkpoint_config", "train_checkpointed"]

# 2: compact chain/visit dtypes, ended flags; 3: sweep_pos; 4: the LoopState fields (one phase per env)
CHECKPOINT_FORMAT = "iql_torch.train-checkpoint/4"


def save_checkpoint(path, trainer: FusedTrainer, config: dict) -> Path:
    """Write the trainer's ``state_dict()`` and the run's config atomically (tmp file, then rename).

    Example:
        >>> import tempfile, torch
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
        >>> t = FusedTrainer(p, "iql", backend="torch"); _ = t.run(max_steps=5)
        >>> f = save_checkpoint(Path(tempfile.mkdtemp()) / "ck.pt", t, {"algo": "iql"})
        >>> load_checkpoint(f)["state"]["steps_done"]
        5
    """
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": CHECKPOINT_FORMAT, "config": config, "state": trainer.state_dict()}, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint` (ValueError if it is not one).

    Returns ``{"format", "config", "state"}``. FileNotFoundError if there is no file.

    Example:
        >>> import tempfile
        >>> bad = Path(tempfile.mkdtemp()) / "ck.pt"
        >>> _ = bad.write_text("not a checkpoint")
        >>> load_checkpoint(bad)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: ...ck.pt: not a readable checkpoint (...)
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for a bad file
        raise ValueError(f"{path}: not a readable checkpoint ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an iql-torch train checkpoint")
    return data


def check_checkpoint_config(saved: dict, current: dict, path="checkpoint") -> None:
    """Raise ValueError naming every setting that differs between a checkpoint and this run.

    Example:
        >>> check_checkpoint_config({"alpha": 0.1}, {"alpha": 0.2}, "ck.pt")
        Traceback (most recent call last):
        ...
        ValueError: ck.pt was written by a different run: alpha is 0.1 there and 0.2 now
    """
    diffs = [f"{k} is {saved.get(k)!r} there and {current.get(k)!r} now"
             for k in sorted(set(saved) | set(current)) if saved.get(k) != current.get(k)]
    if diffs:
        raise ValueError(f"{path} was written by a different run: {'; '.join(diffs)}")


def train_checkpointed(
    problem: GridProblem,
    configs,
    settings: TrainSettings,
    seeds,
    *,
    checkpoint,
    every: int,
    run_config: dict,
    resume: bool = False,
    stop_after: int | None = None,
    progress: "Callable[[float, str], None] | None" = None,
    capture: str = "none",
) -> tuple[TrainResult | None, FusedTrainer]:
    """Train on the torch backend, writing a checkpoint every ``every`` lockstep steps.

    With ``resume`` the trainer starts from ``checkpoint`` (whose config must equal
    ``run_config``); the final numbers equal an uninterrupted run's exactly.
    ``stop_after`` stops after that many steps in this call (an interruption, for tests);
    the result is then None.

    Example:
        >>> import tempfile, torch
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
        >>> s = TrainSettings(max_episodes=20); ck = Path(tempfile.mkdtemp()) / "ck.pt"
        >>> r0, _ = train_checkpointed(p, ["iql"], s, 0, checkpoint=ck, every=25, run_config={}, stop_after=60)
        >>> r1, _ = train_checkpointed(p, ["iql"], s, 0, checkpoint=ck, every=50, run_config={}, resume=True)
        >>> ref = FusedTrainer(p, "iql", s, seed=0, backend="torch").run()
        >>> r0 is None, bool(torch.equal(r1.q, ref.q))
        (True, True)
    """
    if every < 1:
        raise ValueError(f"checkpoint-every must be >= 1 step, got {every}")
    trainer = FusedTrainer(problem, configs, settings, seed=per_env_seeds(seeds, problem.batch).tolist(), backend="torch",
                           **capture_kwargs(capture, "torch"))
    if resume:
        data = load_checkpoint(checkpoint)
        check_checkpoint_config(data["config"], run_config, checkpoint)
        trainer.load_state_dict(data["state"])
    cb = None
    if progress is not None:
        def cb(tr):
            progress(*_torch_progress(tr))
        cb(trainer)
    done_here = 0
    while not trainer.done:
        n = every if stop_after is None else min(every, stop_after - done_here)
        if n <= 0:
            break
        before = trainer.steps_done
        trainer.run(max_steps=n, progress=cb)
        done_here += trainer.steps_done - before
        save_checkpoint(checkpoint, trainer, run_config)
    if not trainer.done:
        return None, trainer
    save_checkpoint(checkpoint, trainer, run_config)
    if progress is not None:
        progress(1.0, _done_text(trainer.tracker.converged, problem.batch))
    return trainer.result(), trainer

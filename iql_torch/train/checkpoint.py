"""Checkpoints of either backend: atomic writes and format checks.

A checkpoint holds one backend's state: the torch loop's (:meth:`TorchLoop.state_dict`)
or the native loop's (:meth:`~iql_torch.train.native.NativeLoop.state_dict`); the other
backend refuses it. :func:`~iql_torch.train.train_tabular` with a ``checkpoint`` writes
them every so many steps, and on Ctrl-C a last one before raising :class:`TrainingInterrupted`.
"""

from __future__ import annotations

import contextlib
import io
import signal
import threading
from pathlib import Path

import torch

from iql_torch.core.files import load_torch_file, write_atomic
from iql_torch.world import GridProblem

from .loop import TorchLoop
from .native import STATE_COLUMNS, NativeLoop
from .settings import TrainSettings

__all__ = ["CHECKPOINT_FORMAT", "save_checkpoint", "load_checkpoint", "check_checkpoint_config",
           "TrainingInterrupted", "validate_state", "q_init_record"]

# 2: compact chain/visit dtypes, ended flags; 3: sweep_pos; 4: the LoopState fields (one phase per env);
# 5: the backend ("torch" or "native") and the native run's state
CHECKPOINT_FORMAT = "iql_torch.train-checkpoint/5"

class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped a checkpointed :func:`~iql_torch.train.train_tabular`; a checkpoint of the state was written first.

    Attributes: ``checkpoint`` (its path) and ``steps_done`` (steps trained so far).

    Example:
        >>> e = TrainingInterrupted(Path("ck.pt"), 120)
        >>> isinstance(e, KeyboardInterrupt), str(e)
        (True, 'interrupted after 120 steps; checkpoint ck.pt written')
    """

    def __init__(self, checkpoint: Path, steps_done: int):
        super().__init__(f"interrupted after {steps_done} steps; checkpoint {checkpoint} written")
        self.checkpoint, self.steps_done = checkpoint, steps_done


def _backend_of(trainer) -> str:
    return "native" if isinstance(trainer, NativeLoop) else "torch"


def save_checkpoint(path, trainer: "TorchLoop | NativeLoop", config: dict) -> Path:
    """Write the trainer's ``state_dict()``, its backend, the run's config and its configs' ``q_init``
    (:func:`q_init_record`) atomically.

    The file is written beside ``path`` under a temporary name, then renamed
    (:func:`~iql_torch.core.files.write_atomic`); a failed write removes the temporary file
    and raises OSError ``cannot write PATH: reason``.

    Example:
        >>> import tempfile, torch
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
        >>> t = TorchLoop(p, "iql"); _ = t.run(max_steps=5)
        >>> f = save_checkpoint(Path(tempfile.mkdtemp()) / "ck.pt", t, {"algo": "iql"})
        >>> d = load_checkpoint(f); d["backend"], d["state"]["steps_done"]
        ('torch', 5)
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(21, "is a directory, not a checkpoint file", str(path))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise type(e)(e.errno, f"cannot write {path}: {e.strerror or e}") from None
    data = {"format": CHECKPOINT_FORMAT, "backend": _backend_of(trainer), "config": config,
            "q_init": q_init_record(trainer.configs), "state": trainer.state_dict()}
    buf = io.BytesIO()
    torch.save(data, buf)
    return write_atomic(path, buf.getvalue())


def q_init_record(configs) -> list:
    """The distinct ``q_init`` values of a run's configs, in order (what a checkpoint records of its
    initial Q-tables: a heuristic table is rebuilt from it on resume, so it must not change).

    Example:
        >>> from iql_torch.learn import ALGOS
        >>> q_init_record([ALGOS["cql"], ALGOS["iql"].replace(q_init="octile"), ALGOS["sarsa"]])
        [0.0, 'octile']
    """
    out: list = []
    for c in configs:
        if not any(type(v) is type(c.q_init) and v == c.q_init for v in out):
            out.append(c.q_init)
    return out


def load_checkpoint(path) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint` (ValueError if it is not one).

    Returns ``{"format", "backend", "config", "q_init", "state"}`` (no ``q_init`` in a file written
    before it was recorded). FileNotFoundError if there is
    no file, IsADirectoryError for a directory.

    Example:
        >>> import tempfile
        >>> bad = Path(tempfile.mkdtemp()) / "ck.pt"
        >>> _ = bad.write_text("not a checkpoint")
        >>> load_checkpoint(bad)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.core.files.FileRefused: ...ck.pt: not a readable checkpoint (...)
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(21, "is a directory, not a checkpoint file (give the checkpoint's file name)", str(path))
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    data = load_torch_file(path, "checkpoint")  # plain data only: a file that needs arbitrary unpickling is refused
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        old = isinstance(data, dict) and str(data.get("format", "")).startswith("iql_torch.train-checkpoint/")
        raise ValueError(f"{path}: not an iql-torch train checkpoint" +
                         (f" of this version ({data['format']}, expected {CHECKPOINT_FORMAT})" if old else ""))
    if data.get("backend") not in ("torch", "native") or not isinstance(data.get("state"), dict) \
            or not isinstance(data.get("config"), dict):
        raise ValueError(f"{path}: a damaged checkpoint (backend, config or state missing)")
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


# (lowest, highest) of a checkpoint's integer entries; "S": cells, "A": actions, "E": episodes, "L": chain slots;
# entries not named here are >= 0 (integers) or finite (floats)
_TORCH_RANGES = {
    "cell": (0, "S-1"), "phase": (0, 5), "sweep_pos": (-1, "L"), "tracker.episode": (1, "E"),
    "tracker.prev_action": (0, "A-1"), "tracker.converged_episode": (-1, "E"), "tracker.last_moves": (-1, None),
    "tracker.path.h1": (0, None), "learner.memory.states": (0, "S-1"), "learner.memory.actions": (0, "A-1"),
    "learner.memory.length": (0, "L"), "learner.pending_state": (0, "S-1"), "learner.pending_action": (0, "A-1"),
    "learner.rule": (0, 2), "learner.trace.states": (0, "S-1"), "learner.trace.actions": (0, "A-1"),
    "learner.trace.index": (-1, None), "learner.trace.enter": (-1, None),
    "learner.planner.next": (-1, "S-1"), "learner.planner.visited": (0, "K-1"), "learner.planner.count": (0, "K"),
}
_NATIVE_PLAN_RANGES = {"plan.next": (-1, "S-1"), "plan.visited": (0, "K-1"), "plan.count": (0, "K")}
_NATIVE_RANGES = {
    "converged": (0, 1), "converged_episode": (-1, "E"), "episode": (1, "E"), "last_moves": (-1, None),
    "cell": (0, "S-1"), "finished": (0, 1),
}
_NAN_OK = {"tracker.last_octile", "octile"}  # NaN: no successful path yet


def _check_tensor(path, key: str, v: torch.Tensor, lo, hi) -> None:
    if v.dtype == torch.bool or v.numel() == 0:
        return
    if v.is_floating_point():
        bad = ~torch.isfinite(v)
        if key in _NAN_OK:
            bad &= ~torch.isnan(v)
        if bool(bad.any()):
            i = int(bad.flatten().nonzero()[0])
            raise ValueError(f"{path}: checkpoint entry {key} holds {float(v.flatten()[i])} at flat index {i} "
                             f"(Q-tables and rewards must be finite): a damaged or edited file")
        return
    flat = v.flatten().to(torch.int64)
    bad = flat < lo if hi is None else (flat < lo) | (flat > hi)
    if bool(bad.any()):
        i = int(bad.nonzero()[0])
        want = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise ValueError(f"{path}: checkpoint entry {key} is {int(flat[i])} at flat index {i}, outside its range "
                         f"({want}): a damaged or edited file")


def validate_state(backend: str, state: dict, problem: GridProblem, settings: TrainSettings, path="checkpoint") -> None:
    """Raise ValueError naming the first entry of a loaded checkpoint state out of range.

    Every tensor: floats finite (Q-tables, rewards; NaN allowed where it means "none yet"),
    integers within their range (cells within the map, actions, phases, episodes within the
    budget, counters >= 0); ``steps_done`` / ``episodes_done`` >= 0; ``wall_time`` finite.
    Dtypes and shapes are checked by the trainer's ``load_state_dict``.

    Example:
        >>> import torch
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
        >>> t = TorchLoop(p, "iql"); _ = t.run(max_steps=5)
        >>> st = t.state_dict(); st["cell"][0] = 9
        >>> validate_state("torch", st, p, TrainSettings(), "ck.pt")
        Traceback (most recent call last):
        ...
        ValueError: ck.pt: checkpoint entry cell is 9 at flat index 0, outside its range (in 0..8): a damaged or edited file
    """
    s, a, e = problem.n_cells, problem.n_actions, settings.max_episodes
    cap = int(problem.max_steps.max()) if problem.batch else 1
    sizes = {"S-1": s - 1, "A-1": a - 1, "E": e, "L": cap + 1, "K-1": s * a - 1, "K": s * a}
    size = lambda h: sizes.get(h, h)  # noqa: E731 -- a name, or a number / None as it is
    for k in ("steps_done", "episodes_done"):
        if k in state:
            v = state[k]
            if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (k == "episodes_done" and v > e):
                raise ValueError(f"{path}: checkpoint entry {k} is {v!r}, not an int in 0..{'' if k == 'steps_done' else e}"
                                 f": a damaged or edited file")
    w = state.get("wall_time")
    if not isinstance(w, (int, float)) or isinstance(w, bool) or not w >= 0 or w == float("inf"):
        raise ValueError(f"{path}: checkpoint entry wall_time is {w!r}, not a finite number >= 0")
    for k, v in state.items():
        if not isinstance(v, torch.Tensor) or k == "seed":  # seeds: any int64, compared with the run's on load
            continue
        if backend == "native" and k == "state":
            if v.dim() != 2 or v.shape[1] != len(STATE_COLUMNS):
                continue  # load_state_dict names the shape
            for j, name in enumerate(STATE_COLUMNS):
                lo, hi = _NATIVE_RANGES.get(name, (0, None))
                _check_tensor(path, f"state[:, {j}] ({name})", v[:, j], lo, size(hi))
            unfinished = v[:, STATE_COLUMNS.index("finished")] == 0
            nxt = v[:, STATE_COLUMNS.index("episode")][unfinished]
            done = state.get("episodes_done")
            if isinstance(done, int) and bool((nxt != done + 1).any()):
                raise ValueError(f"{path}: checkpoint entry state (episode) disagrees with episodes_done {done}: "
                                 "a damaged or edited file")
            continue
        lo, hi = (_TORCH_RANGES if backend == "torch" else _NATIVE_PLAN_RANGES).get(k, (0, None))
        _check_tensor(path, k, v, lo, size(hi))


#: state entries the run's settings fix (the torch loop's per-env alpha, gamma, update rule, backtracking)
_FIXED_ENTRIES = ("learner.alpha", "learner.gamma", "learner.rule", "learner.backtrack")


def _check_fixed_entries(saved: dict, fresh: dict, path) -> None:
    """A checkpoint's entries that the settings fix must be what this run's settings give (an edit is refused)."""
    for k in _FIXED_ENTRIES:
        a, b = saved.get(k), fresh.get(k)
        if not isinstance(b, torch.Tensor):
            continue
        if not isinstance(a, torch.Tensor) or a.shape != b.shape or not torch.equal(a.to(b.dtype), b.cpu()):
            got = a.tolist() if isinstance(a, torch.Tensor) and a.numel() <= 8 else type(a).__name__
            raise ValueError(f"{path}: checkpoint entry {k} is {got}, not the {b.tolist() if b.numel() <= 8 else b.shape} "
                             f"this run's settings give: a damaged or edited file")


@contextlib.contextmanager
def _deferred_sigint():
    """Ctrl-C (SIGINT) sets a flag instead of raising, so training stops between two chunks
    with a consistent state; a second Ctrl-C raises at once. Yields the flag (a list)."""
    flag: list = []
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not \
            signal.default_int_handler:
        yield flag
        return

    def handler(signum, frame):
        if flag:
            raise KeyboardInterrupt
        flag.append(signum)

    old = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, old)

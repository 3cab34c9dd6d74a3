"""The neural driver: :func:`train_neural` (DQN, EBU or neural IQL over a TorchRL ``Collector``).

The settings are parts (:class:`NeuralSettings`: task, net, algorithm, exploration, collection,
evaluation, I/O); the task at run time (:func:`~iql_torch.rl.tasks.task_run`: one map's pairs, a
fixed goal or a map pool) builds the env, the held-out evaluation and the random baseline. The loop::

    env = TransformedEnv(task.make_env(B, max_steps), EpisodeTracking)   # a pair or a pool draw per episode
    policy = make_pipeline(env, ..., q_module=net, exploration=FrameEpsilon(...)).policy
    for td in Collector(env, policy, frames_per_batch, total_frames=-1):  # td [B, T]   collect
        learner.extend(backtracking(td))         # every ended episode, whole           cut chains
        for _ in range(updates_per_batch): learner.update()   # once the buffer holds a batch: learn
        every eval_every frames: task.evaluate(greedy policy)                          # evaluate
        every checkpoint_every frames: out/checkpoint.pt                               # checkpoint

On a pool the replay stores the map channels per transition (``"map"`` and ``("next", "map")``:
``6 * H * W`` bytes, allocated for the whole capacity at the first write).

Checkpoints (``out/checkpoint.pt``, written atomically every ``checkpoint_every`` frames, at
the end and on Ctrl-C) hold the learner (nets, optimizer, target, replay, sampler), the
chains still running (:class:`Backtracking`), the episode tracker, the env's state and the
global torch RNG: ``train_neural(resume=True)`` continues bit for bit (N frames = N/2,
checkpoint, N/2 more, on the CPU), its CSV logs cut back to the checkpoint's frame first.
A checkpoint is plain data (tensors, dicts, lists, numbers, strings), read with
``torch.load(weights_only=True)`` and checked (:func:`~iql_torch.rl.netfiles.read_neural_checkpoint`)
before a resume uses it. One run at a time holds an out folder (:func:`~iql_torch.rl.rundir.out_lock`).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch

from iql_torch.core.files import FileRefused, write_atomic
from iql_torch.learn import MemoryLimitError
from iql_torch.train import NeuralSettings, TrainingInterrupted, TrainSettings, available_memory, check_neural_run

from .exploration import FrameEpsilon
from .nets import GoalMLP, OneHotQ
from .netfiles import (NEURAL_CHECKPOINT_FORMAT, POLICY_FORMAT, check_neural_state, load_start_weights,
                       load_tracker_state, read_net_file, read_neural_checkpoint, tracker_state)
from .neural import DEFAULT_CAPACITY, NeuralLearner
from .pipeline import make_pipeline
from .gated import DilatedConvQ, GPPNQ
from .planners import ConvQ, VINQ
from .rundir import out_lock, prepare_logs
from .tasks import task_run

__all__ = ["NeuralSettings", "NeuralResult", "train_neural", "check_neural_size", "make_net", "read_net_file",
           "load_start_weights", "CHECKPOINT_NAME", "NEURAL_CHECKPOINT_FORMAT", "POLICY_FORMAT"]

CHECKPOINT_NAME = "checkpoint.pt"


@dataclass
class NeuralResult:
    """What :func:`train_neural` reports (also written as ``results.json``).

    ``curve``: ``[(frames, success, gap), ...]`` of the greedy policy on the held-out
    pairs (gap: mean ``length / optimum - 1`` over the successes, nan if none);
    ``random_success``: a uniformly random policy's success rate on the same pairs;
    ``frames``, ``wall`` (seconds, resumed runs included), ``fps`` (frames / wall),
    ``final_success``, ``final_gap``, ``updates`` and the ``settings`` (a dict).

    Example:
        >>> NeuralResult([(0, 0.0, float("nan")), (64, 0.5, 0.1)], 0.25, 64, 2.0, 32.0, 3, {}).final_success
        0.5
    """

    curve: list
    random_success: float
    frames: int
    wall: float
    fps: float
    updates: int
    settings: dict
    final_success: float = field(init=False)
    final_gap: float = field(init=False)

    def __post_init__(self):
        last = self.curve[-1] if self.curve else (0, float("nan"), float("nan"))
        self.final_success, self.final_gap = float(last[1]), float(last[2])

    def to_json(self) -> dict:
        """A JSON-ready dict (nan -> None)."""
        fix = lambda v: None if isinstance(v, float) and math.isnan(v) else v  # noqa: E731
        d = dataclasses.asdict(self)
        d["curve"] = [[int(f), fix(float(s)), fix(float(g))] for f, s, g in self.curve]
        d["final_gap"] = fix(d["final_gap"])
        d["settings"] = _plain(self.settings)
        return d


def _plain(v):
    """Tuples as lists, all the way down (JSON's shape of a settings record)."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return [_plain(x) for x in v] if isinstance(v, (tuple, list)) else v


# ---------------------------------------------------------------------- sizes and nets

def _replay(s: NeuralSettings) -> str:
    """The replay's unit: ``"dqn"`` (transitions) or ``"ebu"`` (whole episodes: EBU, neural IQL)."""
    return "dqn" if s.algo.kind == "dqn" else "ebu"


def replay_bytes(s: NeuralSettings, height: int, width: int, max_steps: int) -> int:
    """About what the replay's storage takes when full (bytes): every stored step keeps the map
    channels twice (``map``, ``("next", "map")``, ``6 * H * W`` bytes on a pool) and about 256
    bytes of positions, actions, rewards and flags; DQN stores ``capacity`` transitions (default
    100 000), EBU / neural IQL ``capacity`` episodes of ``max_steps`` (default 1000).

    Example:
        >>> from iql_torch.train import NeuralIQL, PoolTask, VINNet
        >>> s = NeuralSettings(task=PoolTask("random:32x32:0.2"), net=VINNet(), algo=NeuralIQL(capacity=1000))
        >>> round(replay_bytes(s, 32, 32, 256) / 1e9, 2)
        1.64
    """
    algo = _replay(s)
    capacity = s.algo.capacity or DEFAULT_CAPACITY[algo]
    return capacity * (1 if algo == "dqn" else max_steps) * _step_bytes(s, height, width)


def _step_bytes(s: NeuralSettings, height: int, width: int) -> int:
    return 256 + (6 * height * width if s.task.kind == "pool" else 0)


def check_replay_memory(s: NeuralSettings, height: int, width: int, max_steps: int, checkpoints: bool = True,
                        limit: int | None = None) -> int:
    """Refuse (:class:`~iql_torch.learn.MemoryLimitError`, naming ``capacity``) a replay that cannot fit.

    The storage fills page by page, but a checkpoint serialises it whole, and into memory
    first: with ``checkpoints`` the run needs about three times :func:`replay_bytes`.
    ``limit``: bytes (default :func:`~iql_torch.train.available_memory`). Returns the estimate.

    Example:
        >>> from iql_torch.train import NeuralIQL, PoolTask, VINNet
        >>> s = NeuralSettings(task=PoolTask("random:32x32:0.2"), net=VINNet(), algo=NeuralIQL(capacity=20_000))
        >>> check_replay_memory(s, 32, 32, 256, limit=8 * 2**30)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.learn.tracker.MemoryLimitError: train_neural: the replay needs about 33 GB (capacity 20000 episodes of ...
    """
    need = replay_bytes(s, height, width, max_steps)
    total = 3 * need if checkpoints else need
    avail, where = (limit, "the limit given") if limit is not None else available_memory()
    if avail is not None and total > avail:
        algo = _replay(s)
        capacity = s.algo.capacity or DEFAULT_CAPACITY[algo]
        what = f"{capacity} transitions" if algo == "dqn" else f"{capacity} episodes of up to {max_steps} steps"
        also = f", about {total / 1e9:.0f} GB while a checkpoint is written" if checkpoints else ""
        raise MemoryLimitError(f"train_neural: the replay needs about {need / 1e9:.0f} GB (capacity {what}, "
                               f"{_step_bytes(s, height, width)} bytes a step{also}) but "
                               f"{avail / 1e9:.1f} GB is available ({where}): lower capacity (--capacity) or max_steps")
    return need


def make_net(s: NeuralSettings, height: int, width: int):
    """The Q-network of ``s.net`` for ``height x width`` maps (fresh weights from the global torch RNG).

    Example:
        >>> from iql_torch.train import PoolTask, VINNet
        >>> type(make_net(NeuralSettings(task=PoolTask("random:8x8:0.2"), net=VINNet(k=5)), 8, 8)).__name__
        'VINQ'
    """
    net, a = s.net, s.collection.n_actions
    if net.kind == "mlp":
        return GoalMLP(height, width, a, hidden=net.hidden)
    if net.kind == "conv":
        return ConvQ(a, channels=net.channels)
    if net.kind == "vin":
        return VINQ(a, k=net.k, hidden=net.hidden, init=net.init, boundary=net.boundary, terminal=net.terminal,
                    kernel=net.kernel, discount=net.discount)
    if net.kind == "gppn":
        return GPPNQ(a, k=net.k, hidden=net.hidden, kernel=net.kernel)
    if net.kind == "dilated":
        return DilatedConvQ(a, channels=net.channels, dilations=net.dilations, pool=net.pool)
    return OneHotQ(height * width, a, goal_width=width)


# ---------------------------------------------------------------------- checkpoints

def _restore_failed(path, e: Exception) -> FileRefused:
    first = str(e).strip().splitlines()
    return FileRefused(f"{path}: an invalid or tampered train-neural checkpoint: its state does not fit this run "
                       f"({type(e).__name__}: {' '.join(x.strip() for x in first[:2])})")


@contextmanager
def _deferred_sigint():
    """Ctrl-C sets a flag (checked between batches) instead of raising mid-update; main thread only."""
    hit = []
    if threading.current_thread() is not threading.main_thread():
        yield hit
        return
    old = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, lambda signum, frame: hit.append(signum))
    try:
        yield hit
    finally:
        signal.signal(signal.SIGINT, old)


# ---------------------------------------------------------------------- the driver

def train_neural(settings: NeuralSettings | None = None, out=None, *, resume: bool = False,
                 progress: Callable[[float, str], None] | None = None, tensorboard: bool = False,
                 stop_after: int | None = None, q_module=None, loss_module=None) -> NeuralResult:
    """Train a Q-network with a TorchRL ``Collector``; evaluate it on held-out pairs (see the module docstring).

    Args:
        settings: the run (:class:`NeuralSettings`; default: the defaults).
        out: a directory for ``results.json``, the CSV log (``log/scalars/*.csv``, TorchRL's
            ``CSVLogger``), TensorBoard events (``tensorboard=True``, when installed) and
            ``checkpoint.pt``; None: nothing is written (and no checkpoints).
        resume: continue from ``out/checkpoint.pt`` (the same settings but ``collection.frames``,
            ``evaluation.every``, ``io.checkpoint_every``).
        progress: called as ``progress(fraction, text)`` at the start, after every
            evaluation and at the end (``iql_torch.experiments.ProgressBar`` is one).
        stop_after: stop at the first batch past this many frames, write the checkpoint and
            return the result so far (an interruption on purpose; ``resume=True`` continues
            it exactly). Changing ``collection.frames`` on resume is allowed, but the epsilon schedule
            follows ``frames``, so only the same settings continue bit for bit.
        q_module: your own Q-network instead of ``settings.net``'s: any
            ``TensorDictModule`` writing ``"action_value"`` ``[B, A]`` from the keys the env
            emits (``"observation"``, ``"position"``, ``"goal"``; ``"map"`` on a pool). It is
            trained in place (fresh weights are yours to set, e.g. ``torch.manual_seed``
            before building it). ``results.json`` names its class (``settings.net.kind``, e.g.
            ``"MyQNet"``: the wrapped module's for a ``TensorDictModule``). A resume needs the
            same module again (its weights come from the checkpoint, a state_dict).
        loss_module: your own TorchRL ``LossModule`` over ``q_module`` (default: DQN's
            ``DQNLoss`` over the legal-action max, or EBU's :class:`EBULoss`, by
            ``settings.algo``, which still picks the replay: transitions for dqn, whole
            episodes otherwise). Its output's ``"loss"`` (else the sum of its ``"loss_*"``
            entries) is minimised over its parameters; a loss with target parameters
            follows ``settings.algo.target_update``. ``results.json`` names its class
            (``settings.loss``).

    Raises ``TrainingInterrupted`` (a ``KeyboardInterrupt``) on Ctrl-C, after writing a
    checkpoint (with ``out``).

    Raises ``ValueError`` naming the folder when another run holds ``out`` (a lock file in it),
    ``TypeError`` / ``ValueError`` for a ``q_module`` that is no ``TensorDictModule`` writing
    ``"action_value"`` or a ``loss_module`` that is no ``LossModule``.

    Example:
        >>> from iql_torch.train import DQN, Collection, Evaluation, MLPNet
        >>> tiny = dict(collection=Collection(frames=256, num_envs=4, frames_per_batch=32), algo=DQN(batch_size=8))
        >>> r = train_neural(NeuralSettings(net=MLPNet(hidden=(16,)), evaluation=Evaluation(n_eval=8, every=128),
        ...                                 **tiny))
        >>> [f for f, _, _ in r.curve], r.frames, 0.0 <= r.final_success <= 1.0
        ([0, 128, 256], 256, True)
        >>> from tensordict.nn import TensorDictModule
        >>> class MyQNet(torch.nn.Embedding):
        ...     pass
        >>> mine = TensorDictModule(MyQNet(64, 8), in_keys=["observation"], out_keys=["action_value"])
        >>> s = NeuralSettings(collection=Collection(frames=64, num_envs=4, frames_per_batch=32),
        ...                    evaluation=Evaluation(n_eval=4), algo=DQN(batch_size=8))
        >>> r = train_neural(s, q_module=mine)
        >>> r.settings["net"], r.frames
        ({'kind': 'MyQNet'}, 64)
    """
    s = settings or NeuralSettings()
    modules = _user_modules(q_module, loss_module, s)
    out = None if out is None else Path(out)
    if (resume or s.io.checkpoint_every) and out is None:
        raise ValueError("train_neural: resume and checkpoint_every need an out directory")
    if out is None:
        return _train(s, None, resume, progress, tensorboard, stop_after, modules)
    out.mkdir(parents=True, exist_ok=True)
    with out_lock(out):
        return _train(s, out, resume, progress, tensorboard, stop_after, modules)


def _module_name(module) -> str:
    """The class name a run records for a user module (the wrapped module's for a ``TensorDictModule``)."""
    inner = getattr(module, "module", None)
    return type(inner if isinstance(inner, torch.nn.Module) else module).__name__


def _user_modules(q_module, loss_module, s: NeuralSettings) -> dict:
    """Check a user's Q module and loss; ``{"q": module, "loss": module, "names": {...}}`` (None: the built-ins)."""
    from tensordict.nn import TensorDictModuleBase
    from torchrl.objectives import LossModule

    if q_module is not None:
        if not isinstance(q_module, TensorDictModuleBase):
            raise TypeError(f"train_neural: q_module must be a TensorDictModule writing 'action_value', got "
                            f"{type(q_module).__name__} (wrap a network: TensorDictModule(net, in_keys=[...], "
                            "out_keys=['action_value']))")
        if "action_value" not in q_module.out_keys:
            raise ValueError(f"train_neural: q_module must write 'action_value', it writes {list(q_module.out_keys)}")
        if s.io.init_from is not None:
            raise ValueError("train_neural: init_from loads a built-in net's file; set q_module's weights yourself")
    if loss_module is not None:
        if not isinstance(loss_module, LossModule):
            raise TypeError(f"train_neural: loss_module must be a TorchRL LossModule, got {type(loss_module).__name__}")
        if q_module is None:
            raise ValueError("train_neural: a loss_module needs the q_module it is built on (q_module=...)")
    names = {"q_module": None if q_module is None else _module_name(q_module),
             "loss_module": None if loss_module is None else type(loss_module).__name__}
    return {"q": q_module, "loss": loss_module, "names": names}


def _recorded_settings(s: NeuralSettings, names: dict) -> dict:
    """The settings as results.json records them: ``net`` / ``loss`` name the user's modules when given."""
    d = s.to_record()
    if names["q_module"] is not None:
        d["net"] = {"kind": names["q_module"]}
    if names["loss_module"] is not None:
        d["loss"] = names["loss_module"]
    return d


def _q_net(s: NeuralSettings, modules: dict, saved: dict | None, height: int, width: int, device):
    """The run's Q-network: the user's or ``s.net``'s (``init_from``'s weights on a fresh run)."""
    net = (make_net(s, height, width) if modules["q"] is None else modules["q"]).to(device)
    if saved is not None:
        then = {k: saved.get(k) for k in modules["names"]}
        if then != modules["names"]:
            raise ValueError(f"resume: the checkpoint was trained with {then}, this run has {modules['names']}: "
                             "pass the same q_module / loss_module again")
    if s.io.init_from is not None and saved is None:  # (a resumed run has its own weights)
        load_start_weights(net, s.io.init_from, s.net.kind)
    return net


def check_neural_size(s: NeuralSettings, checkpoints: bool = True) -> None:
    """Refuse a run of ``s`` whose work or memory estimate passes its limit, as :func:`train_neural` does
    before any work (``checkpoints``: the run writes checkpoints; ``WorkLimitError`` / ``MemoryLimitError``
    naming the option to lower).

    Example:
        >>> from iql_torch.train import GPPNNet, PoolTask, VINNet
        >>> check_neural_size(NeuralSettings(task=PoolTask("random:8x8:0.2"), net=VINNet()))
        >>> check_neural_size(NeuralSettings(task=PoolTask("random:8x8:0.2"), net=GPPNNet()))  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.train.limits.WorkLimitError: --updates-per-batch: 625 batches x 4 updates x 64 maps ...
    """
    _sized_task(s, checkpoints)


def _sized_task(s: NeuralSettings, checkpoints: bool):
    """``(the run-time task, the episodes' step cap, the evaluations' step cap)`` of ``s``, its work and replay
    memory checked."""
    task = task_run(s)
    h, w = task.height, task.width
    max_steps = s.collection.max_steps or 4 * (h + w)
    eval_steps = s.evaluation.max_steps or max_steps
    check_neural_run(s, h, w, max_steps, eval_steps, s.algo.capacity or DEFAULT_CAPACITY[_replay(s)])
    check_replay_memory(s, h, w, max_steps, checkpoints=checkpoints)
    return task, max_steps, eval_steps


class _Run:
    """One run's live parts (task, env, net, pipeline, learner) and counters (frames, wall, curve)."""

    def __init__(self, s: NeuralSettings, modules: dict, saved: dict | None, checkpoints: bool):
        self.s, self.names, dev = s, modules["names"], torch.device(s.io.device)
        task, self.max_steps, eval_steps = _sized_task(s, checkpoints)
        self.task = task
        h, w, c, b = task.height, task.width, s.collection, s.collection.num_envs
        torch.manual_seed(s.seed)
        self.env = task.make_env(b, self.max_steps, dev)
        self.net = _q_net(s, modules, saved, h, w, dev)
        e, staged = s.exploration, s.resolved_exploration() == "staged"
        self.explore = FrameEpsilon(e.eps_start, e.eps_end, max(1.0, e.eps_decay * c.frames / b), staged=staged,
                                    heuristic_episodes=e.heuristic_episodes, batch=b, width=w, n_actions=c.n_actions,
                                    device=dev)
        tsettings = TrainSettings(max_episodes=2**62, stop_on_converge=False, history=False)
        self.pipe = make_pipeline(self.env, "iql" if staged else "cql", tsettings, q_module=self.net,
                                  exploration=self.explore, backtracking=True)
        self.learner = NeuralLearner(self.net, **s.algo.learner_kwargs(), max_len=self.max_steps, seed=s.seed,
                                     device=dev, loss=modules["loss"])
        task.prepare_eval(eval_steps, dev)
        self.frames, self.wall, self.curve, self.reported = 0, 0.0, [], -1
        self.t0 = time.perf_counter()

    def begin(self) -> None:
        """A fresh run: the random baseline and the evaluation at frame 0."""
        self.random_rate = self.task.random_rate()
        self.curve.append((0, *self.task.evaluate(self.pipe.policy)))

    def restore(self, saved: dict, path) -> None:
        """Continue a checkpoint: every state back, bit for bit (FileRefused naming ``path`` if it does not fit)."""
        check_neural_state(saved, path, self.task.height * self.task.width, self.max_steps)
        try:
            self.learner.load_state_dict(saved["learner"])
            self.pipe.backtracking.load_state_dict(saved["backtracking"])
            load_tracker_state(self.pipe.tracking.tracker, saved["tracker"], path)
            self.pipe.tracking.resume(self.pipe.tracking.tracker)
            self.task.restore(self.env, saved)
            torch.set_rng_state(saved["torch_rng"])
        except FileRefused:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError) as e:
            raise _restore_failed(path, e) from None
        self.frames, self.wall = int(saved["frames"]), float(saved["wall"])
        self.curve, self.random_rate = [tuple(c) for c in saved["curve"]], float(saved["random_success"])

    def collector(self):
        """The pipeline's collector (``collection.collector``), continuing at ``frames`` (None: nothing left)."""
        c = self.s.collection
        if self.frames >= c.frames:
            return None
        col = self.pipe.collector(c.frames_per_batch, c.collector)
        self.explore.frames = self.frames // c.num_envs  # each env's steps so far (the set-up may call the policy)
        return col

    def learn(self, td, loggers) -> None:
        """One collected batch: its ended episodes' chains into the replay, then the updates."""
        self.learner.extend(self.pipe.backtracking(td))
        if self.learner.ready():
            for _ in range(self.s.algo.updates_per_batch):
                loss = self.learner.update()
            for lg in loggers:
                lg.log_scalar("loss", loss, step=self.frames + td.numel())
        b = self.s.collection.num_envs
        last = td[:, -1]["next"]
        self.moved = torch.where(last["done"].reshape(b), 0.0, last["moved"].reshape(b))
        self.frames += td.numel()

    def evaluate(self, loggers) -> None:
        """The greedy policy on the held-out set now: a point of the curve."""
        self.curve.append((self.frames, *self.task.evaluate(self.pipe.policy)))
        _log(loggers, self.curve[-1], self.frames)

    def tick(self) -> None:
        """Add the time since the last tick to ``wall``."""
        now = time.perf_counter()
        self.wall, self.t0 = self.wall + now - self.t0, now

    def state(self) -> dict:
        """The checkpoint: plain data (tensors, dicts, lists, numbers, strings)."""
        tracking = self.pipe.tracking
        return {"format": NEURAL_CHECKPOINT_FORMAT, "settings": self.s.to_record(), "frames": self.frames,
                "wall": self.wall, "curve": self.curve, "random_success": self.random_rate,
                "learner": self.learner.state_dict(), "backtracking": self.pipe.backtracking.state_dict(),
                "tracker": tracker_state(tracking.tracker), "env_state": self.env.state._asdict(),
                "moved": self.moved.clone(), "torch_rng": torch.get_rng_state(), **self.task.env_state(self.env),
                "net": {k: v.detach().clone() for k, v in self.net.state_dict().items()}, **self.names}

    def checkpoint(self, path) -> None:
        """Write :meth:`state` to ``path`` atomically ("cannot write PATH: reason", no temporary file left)."""
        if path is not None:
            buf = io.BytesIO()
            torch.save(self.state(), buf)
            write_atomic(path, buf.getvalue())

    def report(self, progress) -> None:
        """``progress(fraction, text)`` once per frame count."""
        if progress is not None and self.reported != self.frames:
            self.reported, total, succ = self.frames, self.s.collection.frames, self.curve[-1][1]
            progress(min(1.0, self.frames / total), f"frames {self.frames}/{total}, held-out success {succ:.2f} "
                                                    f"(random {self.random_rate:.2f})")

    def result(self) -> NeuralResult:
        """What the run reports."""
        return NeuralResult(self.curve, self.random_rate, self.frames, self.wall,
                            self.frames / self.wall if self.wall > 0 else float("nan"), self.learner.updates,
                            _recorded_settings(self.s, self.names))


def _next(frames: int, every: int | None) -> int | None:
    return None if every is None else (frames // every + 1) * every


def _train(s: NeuralSettings, out: Path | None, resume: bool, progress, tensorboard: bool, stop_after,
           modules: dict) -> NeuralResult:
    ck_path = None if out is None else out / CHECKPOINT_NAME
    saved = read_neural_checkpoint(ck_path, s) if resume else None
    run = _Run(s, modules, saved, checkpoints=out is not None)
    run.restore(saved, ck_path) if saved is not None else run.begin()
    if out is not None:
        prepare_logs(out, None if saved is None else run.frames)
    loggers = _loggers(out, tensorboard)
    if saved is None:
        _log(loggers, run.curve[-1], 0)
    run.moved = torch.zeros(s.collection.num_envs, device=torch.device(s.io.device))
    run.report(progress)
    total, ck_every = s.collection.frames, s.io.checkpoint_every
    eval_every = s.evaluation.every or max(total // 10, s.collection.frames_per_batch)
    next_eval, next_ck = _next(run.frames, eval_every), _next(run.frames, ck_every)
    run.t0 = time.perf_counter()
    collector = run.collector()
    try:
        with _deferred_sigint() as sigint:
            batches = iter(collector) if collector is not None else iter(())
            stop = total if stop_after is None else min(total, int(stop_after))
            while run.frames < stop:
                run.learn(next(batches), loggers)
                if run.frames >= next_eval or run.frames >= total:
                    run.evaluate(loggers)
                    next_eval = _next(run.frames, eval_every)
                    run.report(progress)
                if next_ck is not None and next_ck <= run.frames < total:
                    run.tick()
                    run.checkpoint(ck_path)
                    next_ck = _next(run.frames, ck_every)
                if sigint:
                    if ck_path is None:
                        raise KeyboardInterrupt(f"interrupted after {run.frames} frames (no out directory: no "
                                                "checkpoint)")
                    run.tick()
                    run.checkpoint(ck_path)
                    raise TrainingInterrupted(ck_path, run.frames)
    finally:
        if collector is not None:
            collector.shutdown()
    run.tick()
    if run.curve[-1][0] != run.frames and run.frames >= total:
        run.evaluate([])
    run.checkpoint(ck_path)
    result = run.result()
    if out is not None:
        write_atomic(out / "results.json", (json.dumps(result.to_json(), indent=2) + "\n").encode())
    run.report(progress)
    return result


def _loggers(out: Path | None, tensorboard: bool) -> list:
    if out is None:
        return []
    from torchrl.record.loggers import CSVLogger

    loggers = [CSVLogger("log", log_dir=str(out))]
    if tensorboard:
        try:
            from torchrl.record.loggers import TensorboardLogger

            loggers.append(TensorboardLogger("tb", log_dir=str(out)))
        except (ImportError, ModuleNotFoundError, AttributeError) as e:
            raise ValueError(f"tensorboard logging asked for but unavailable ({e}); pip install tensorboard") from None
    return loggers


def _log(loggers, point, frames: int) -> None:
    _, succ, gap = point
    for lg in loggers:
        lg.log_scalar("eval_success", succ, step=frames)
        if not math.isnan(gap):
            lg.log_scalar("eval_gap", gap, step=frames)

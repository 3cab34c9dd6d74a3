"""The neural driver: :func:`train_neural` (DQN, EBU or neural IQL over a TorchRL ``Collector``).

One dataclass holds the run (:class:`NeuralSettings`, CleanRL style). The loop::

    env = TransformedEnv(GridWorldEnv(map, pairs=train_pairs), EpisodeTracking)   # a pair per episode
    policy = make_pipeline(env, ..., q_module=net, exploration=FrameEpsilon(...)).policy
    for td in Collector(env, policy, frames_per_batch, total_frames=-1):          # td [B, T]
        learner.extend(backtracking(td))         # every ended episode, whole (chains)
        for _ in range(updates_per_batch): learner.update()      # once the buffer holds a batch
        every eval_every frames: the greedy policy on the held-out pairs (env.rollout)

With ``settings.pool`` the env is a :class:`MapPoolEnv` (every reset draws a map, start and
goal; ``net`` ``"conv"`` or ``"vin"``) and the evaluation plays ``n_eval`` held-out draws
(:func:`evaluate_pool_greedy`, env i seeded ``seed + EVAL_SEED_OFFSET + i``: no training
env's stream). The replay then stores the map channels per transition (``"map"`` and
``("next", "map")``: ``6 * H * W`` bytes, allocated for the whole capacity at the first write).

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
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType

from iql_torch.core.files import FileRefused, write_atomic
from iql_torch.learn import MemoryLimitError
from iql_torch.train import NeuralSettings, TrainingInterrupted, TrainSettings, available_memory, check_neural_run
from iql_torch.world import (GridMap, load_map, load_scenarios, load_shipped, parse_pool, shipped_path,
                             shortest_path_lengths, split_pairs)

from .chains import Backtracking
from .env import EnvState, GridWorldEnv
from .evaluation import (EVAL_SEED_OFFSET, evaluate_greedy, evaluate_pool_greedy, pool_optimum, random_policy,
                         random_success_rate)
from .exploration import FrameEpsilon
from .nets import GoalMLP, OneHotQ
from .netfiles import (NEURAL_CHECKPOINT_FORMAT, POLICY_FORMAT, check_neural_state, load_start_weights,
                       load_tracker_state, read_net_file, read_neural_checkpoint, tracker_state)
from .neural import DEFAULT_CAPACITY, NeuralLearner
from .pipeline import make_pipeline
from .planners import ConvQ, VINQ
from .pool_env import MapPoolEnv
from .rundir import out_lock, prepare_logs

__all__ = ["NeuralSettings", "NeuralResult", "train_neural", "make_net", "read_net_file", "load_start_weights",
           "CHECKPOINT_NAME", "NEURAL_CHECKPOINT_FORMAT", "POLICY_FORMAT"]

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
        d["settings"] = {k: list(v) if isinstance(v, tuple) else v for k, v in self.settings.items()}
        return d


# ---------------------------------------------------------------------- inputs

def _load_grid(name: str) -> GridMap:
    p = Path(name)
    if p.suffix == ".map" and p.is_file():
        return load_map(p)
    try:
        return load_shipped(name)[0]
    except FileNotFoundError as e:
        raise ValueError(f"NeuralSettings.map: {name!r} is neither a .map file nor a shipped map ({e})") from None


def make_pairs(settings: NeuralSettings, grid: GridMap) -> tuple[torch.Tensor, torch.Tensor]:
    """(train, held-out) (start, goal) pairs [., 2, 2] of (x, y) for ``settings``.

    Example:
        >>> s = NeuralSettings(n_eval=10, frames=64)
        >>> train, held_out = make_pairs(s, _load_grid(s.map))
        >>> train.shape[0] + held_out.shape[0], held_out.shape    # 64 cells: 64 * 63 pairs
        (4032, torch.Size([10, 2, 2]))
    """
    s = settings
    if s.goal is not None:
        return None, fixed_goal_pairs(s, grid)
    if s.scen is None:
        return split_pairs(grid, s.n_eval, s.pairs_seed, n_train=s.n_train, n_actions=s.n_actions,
                           corner_cutting=s.corner_cutting)
    path = Path(s.scen) if Path(s.scen).is_file() else shipped_path(s.scen)
    rows = load_scenarios(path, grid)
    pairs = torch.tensor([[sc.start, sc.goal] for sc in rows if sc.start != sc.goal], dtype=torch.int64)
    need = s.n_eval + (s.n_train or 1)
    if pairs.shape[0] < need:
        raise ValueError(f"NeuralSettings.scen: {path.name} has {pairs.shape[0]} usable pairs, fewer than n_eval + "
                         f"n_train = {need}")
    order = torch.randperm(pairs.shape[0], generator=torch.Generator().manual_seed(s.pairs_seed))
    pairs = pairs[order]
    end = None if s.n_train is None else s.n_eval + s.n_train
    return pairs[s.n_eval:end], pairs[:s.n_eval]


def fixed_goal_pairs(settings: NeuralSettings, grid: GridMap) -> torch.Tensor:
    """The evaluation pairs [E, 2, 2] of the fixed-goal task (``settings.goal``): ``settings.start``
    alone when given, else ``n_eval`` of the starts that reach the goal (all when fewer), drawn with
    ``pairs_seed``, in cell order.

    Example:
        >>> s = NeuralSettings(goal=(7, 7), n_eval=3, frames=64)
        >>> fixed_goal_pairs(s, _load_grid(s.map)).tolist()
        [[[1, 4], [7, 7]], [[5, 6], [7, 7]], [[6, 7], [7, 7]]]
        >>> fixed_goal_pairs(NeuralSettings(goal=(7, 7), start=(0, 0), frames=64), _load_grid(s.map)).tolist()
        [[[0, 0], [7, 7]]]
    """
    s, goal = settings, tuple(settings.goal)
    if s.start is not None:
        return torch.tensor([[s.start, goal]], dtype=torch.int64)
    w = grid.width
    free = grid.free.flatten().nonzero().flatten().tolist()
    cells = [(c % w, c // w) for c in free if (c % w, c // w) != goal]
    if not cells or not 0 <= goal[0] < w or not 0 <= goal[1] < grid.height or (goal[1] * w + goal[0]) not in free:
        raise ValueError(f"NeuralSettings.goal {goal} is not a free cell of {s.map} ({w}x{grid.height})")
    lengths = shortest_path_lengths(grid, cells, [goal] * len(cells), diagonal=s.n_actions == 8,
                                    corner_cutting=s.corner_cutting)
    starts = [c for c, d in zip(cells, lengths.tolist()) if math.isfinite(d)]
    if not starts:
        raise ValueError(f"NeuralSettings.goal {goal}: no cell of {s.map} reaches it")
    order = torch.randperm(len(starts), generator=torch.Generator().manual_seed(s.pairs_seed))[:s.n_eval]
    return torch.tensor([[starts[i], goal] for i in sorted(order.tolist())], dtype=torch.int64)


def replay_bytes(s: NeuralSettings, height: int, width: int, max_steps: int) -> int:
    """About what the replay's storage takes when full (bytes): every stored step keeps the map
    channels twice (``map``, ``("next", "map")``, ``6 * H * W`` bytes on a pool) and about 256
    bytes of positions, actions, rewards and flags; DQN stores ``capacity`` transitions (default
    100 000), EBU / neural IQL ``capacity`` episodes of ``max_steps`` (default 1000).

    Example:
        >>> s = NeuralSettings(pool="random:32x32:0.2", net="vin", algo="iql", capacity=1000)
        >>> round(replay_bytes(s, 32, 32, 256) / 1e9, 2)
        1.64
    """
    algo = "dqn" if s.algo == "dqn" else "ebu"
    capacity = s.capacity or DEFAULT_CAPACITY[algo]
    return capacity * (1 if algo == "dqn" else max_steps) * _step_bytes(s, height, width)


def _step_bytes(s: NeuralSettings, height: int, width: int) -> int:
    return 256 + (6 * height * width if s.pool is not None else 0)


def check_replay_memory(s: NeuralSettings, height: int, width: int, max_steps: int, checkpoints: bool = True,
                        limit: int | None = None) -> int:
    """Refuse (:class:`~iql_torch.learn.MemoryLimitError`, naming ``capacity``) a replay that cannot fit.

    The storage fills page by page, but a checkpoint serialises it whole, and into memory
    first: with ``checkpoints`` the run needs about three times :func:`replay_bytes`.
    ``limit``: bytes (default :func:`~iql_torch.train.available_memory`). Returns the estimate.

    Example:
        >>> s = NeuralSettings(pool="random:32x32:0.2", net="vin", algo="iql", capacity=20_000)
        >>> check_replay_memory(s, 32, 32, 256, limit=8 * 2**30)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.learn.tracker.MemoryLimitError: train_neural: the replay needs about 33 GB (capacity 20000 episodes of ...
    """
    need = replay_bytes(s, height, width, max_steps)
    total = 3 * need if checkpoints else need
    avail, where = (limit, "the limit given") if limit is not None else available_memory()
    if avail is not None and total > avail:
        what = f"{s.capacity or DEFAULT_CAPACITY['dqn']} transitions" if s.algo == "dqn" else \
            f"{s.capacity or DEFAULT_CAPACITY['ebu']} episodes of up to {max_steps} steps"
        also = f", about {total / 1e9:.0f} GB while a checkpoint is written" if checkpoints else ""
        raise MemoryLimitError(f"train_neural: the replay needs about {need / 1e9:.0f} GB (capacity {what}, "
                               f"{_step_bytes(s, height, width)} bytes a step{also}) but "
                               f"{avail / 1e9:.1f} GB is available ({where}): lower capacity (--capacity) or max_steps")
    return need


def make_net(s: NeuralSettings, height: int, width: int):
    """The Q-network of ``s.net`` for ``height x width`` maps (fresh weights from the global torch RNG).

    Example:
        >>> type(make_net(NeuralSettings(pool="random:8x8:0.2", net="vin", vin_k=5, frames=64), 8, 8)).__name__
        'VINQ'
    """
    if s.net == "mlp":
        return GoalMLP(height, width, s.n_actions, hidden=s.hidden)
    if s.net == "conv":
        return ConvQ(s.n_actions, channels=s.conv_channels)
    if s.net == "vin":
        return VINQ(s.n_actions, k=s.vin_k, hidden=s.vin_hidden, init=s.vin_init, boundary=s.vin_boundary,
                    terminal=s.vin_terminal, kernel=s.vin_kernel, discount=s.vin_discount)
    return OneHotQ(height * width, s.n_actions, goal_width=width)


# ---------------------------------------------------------------------- checkpoints

def _settings_dict(s: NeuralSettings) -> dict:
    return dataclasses.asdict(s)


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
        resume: continue from ``out/checkpoint.pt`` (the same settings but ``frames``,
            ``eval_every``, ``checkpoint_every``).
        progress: called as ``progress(fraction, text)`` at the start, after every
            evaluation and at the end (``iql_torch.experiments.ProgressBar`` is one).
        stop_after: stop at the first batch past this many frames, write the checkpoint and
            return the result so far (an interruption on purpose; ``resume=True`` continues
            it exactly). Changing ``frames`` on resume is allowed, but the epsilon schedule
            follows ``frames``, so only the same settings continue bit for bit.
        q_module: your own Q-network instead of ``settings.net``'s: any
            ``TensorDictModule`` writing ``"action_value"`` ``[B, A]`` from the keys the env
            emits (``"observation"``, ``"position"``, ``"goal"``; ``"map"`` on a pool). It is
            trained in place (fresh weights are yours to set, e.g. ``torch.manual_seed``
            before building it). ``results.json`` names its class (``settings.net``, e.g.
            ``"MyQNet"``: the wrapped module's for a ``TensorDictModule``). A resume needs the
            same module again (its weights come from the checkpoint, a state_dict).
        loss_module: your own TorchRL ``LossModule`` over ``q_module`` (default: DQN's
            ``DQNLoss`` over the legal-action max, or EBU's :class:`EBULoss`, by
            ``settings.algo``, which still picks the replay: transitions for dqn, whole
            episodes otherwise). Its output's ``"loss"`` (else the sum of its ``"loss_*"``
            entries) is minimised over its parameters; a loss with target parameters
            follows ``settings.target_update``. ``results.json`` names its class
            (``settings.loss``).

    Raises ``TrainingInterrupted`` (a ``KeyboardInterrupt``) on Ctrl-C, after writing a
    checkpoint (with ``out``).

    Raises ``ValueError`` naming the folder when another run holds ``out`` (a lock file in it),
    ``TypeError`` / ``ValueError`` for a ``q_module`` that is no ``TensorDictModule`` writing
    ``"action_value"`` or a ``loss_module`` that is no ``LossModule``.

    Example:
        >>> r = train_neural(NeuralSettings(frames=256, num_envs=4, frames_per_batch=32, n_eval=8, eval_every=128,
        ...                                 hidden=(16,), batch_size=8))
        >>> [f for f, _, _ in r.curve], r.frames, 0.0 <= r.final_success <= 1.0
        ([0, 128, 256], 256, True)
        >>> from tensordict.nn import TensorDictModule
        >>> class MyQNet(torch.nn.Embedding):
        ...     pass
        >>> mine = TensorDictModule(MyQNet(64, 8), in_keys=["observation"], out_keys=["action_value"])
        >>> r = train_neural(NeuralSettings(frames=64, num_envs=4, frames_per_batch=32, n_eval=4, batch_size=8),
        ...                  q_module=mine)
        >>> r.settings["net"], r.frames
        ('MyQNet', 64)
    """
    s = settings or NeuralSettings()
    modules = _user_modules(q_module, loss_module, s)
    out = None if out is None else Path(out)
    if (resume or s.checkpoint_every) and out is None:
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
        if s.init_from is not None:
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
    d = _settings_dict(s)
    if names["q_module"] is not None:
        d["net"] = names["q_module"]
    if names["loss_module"] is not None:
        d["loss"] = names["loss_module"]
    return d


def _train(s: NeuralSettings, out: Path | None, resume: bool, progress, tensorboard: bool, stop_after,
           modules: dict) -> NeuralResult:
    from torchrl.collectors import Collector

    ck_path = None if out is None else out / CHECKPOINT_NAME
    saved = read_neural_checkpoint(ck_path, s) if resume else None
    dev = torch.device(s.device)
    rules = dict(n_actions=s.n_actions, corner_cutting=s.corner_cutting)
    pool = None if s.pool is None else parse_pool(s.pool, **rules)
    if pool is None:
        grid = _load_grid(s.map)
        train_pairs, eval_pairs = make_pairs(s, grid)
        h, w = grid.height, grid.width
    else:
        h, w = pool.height, pool.width
    max_steps = s.max_steps or 4 * (h + w)
    eval_steps = s.eval_max_steps or max_steps
    b = s.num_envs
    check_neural_run(s, h, w, max_steps, eval_steps, s.capacity or DEFAULT_CAPACITY["dqn" if s.algo == "dqn" else "ebu"])
    check_replay_memory(s, h, w, max_steps, checkpoints=out is not None)

    torch.manual_seed(s.seed)
    if pool is None:
        task = dict(pairs=train_pairs) if s.goal is None else dict(starts=s.start, goals=s.goal)
        base = GridWorldEnv(grid, **task, batch_size=b, max_steps=max_steps, seed=s.seed, device=dev, **rules)
    else:
        base = MapPoolEnv(pool, batch_size=b, max_steps=max_steps, seed=s.seed, device=dev)
    net = (make_net(s, h, w) if modules["q"] is None else modules["q"]).to(dev)
    if saved is not None:
        then = {k: saved.get(k) for k in modules["names"]}
        if then != modules["names"]:
            raise ValueError(f"resume: the checkpoint was trained with {then}, this run has {modules['names']}: "
                             "pass the same q_module / loss_module again")
    if s.init_from is not None and saved is None:  # (a resumed run has its own weights)
        load_start_weights(net, s.init_from, s.net)
    algo = "dqn" if s.algo == "dqn" else "ebu"
    staged = s.resolved_exploration() == "staged"
    explore = FrameEpsilon(s.eps_start, s.eps_end, max(1.0, s.eps_decay * s.frames / b), staged=staged,
                           heuristic_episodes=s.heuristic_episodes, batch=b, width=w, n_actions=s.n_actions, device=dev)
    tsettings = TrainSettings(max_episodes=2**62, stop_on_converge=False, history=False)
    pipe = make_pipeline(base, "iql" if staged else "cql", tsettings, q_module=net, exploration=explore,
                         backtracking=True)
    bt = pipe.backtracking
    learner = NeuralLearner(net, algo=algo, gamma=s.gamma, beta=s.beta, lr=s.lr, optimizer=s.optimizer,
                            batch_size=s.resolved_batch_size(), capacity=s.capacity, max_len=max_steps,
                            target_update=s.target_update, double_dqn=s.double_dqn, seed=s.seed, device=dev,
                            loss=modules["loss"],
                            prioritized=(s.priority_alpha, s.priority_beta) if s.prioritized else None)
    greedy = pipe.policy
    if pool is None:
        optimum = shortest_path_lengths(grid, eval_pairs[:, 0], eval_pairs[:, 1], diagonal=s.n_actions == 8,
                                        corner_cutting=s.corner_cutting)
    else:  # held-out draws: env i seeded seed + EVAL_SEED_OFFSET + i, map counter 0 (no training env's stream)
        eval_seed = s.seed + EVAL_SEED_OFFSET
        optimum = pool_optimum(pool, episodes=s.n_eval, seed=eval_seed)

    def evaluate() -> tuple[float, float]:
        if pool is None:
            ev = evaluate_greedy(grid, eval_pairs, greedy, max_steps=eval_steps, device=dev, optimum=optimum, **rules)
        else:
            ev = evaluate_pool_greedy(pool, greedy, episodes=s.n_eval, seed=eval_seed, max_steps=eval_steps,
                                      device=dev, optimum=optimum)
        return ev.success, ev.gap

    def random_rate_now() -> float:
        if pool is None:
            return random_success_rate(grid, eval_pairs, max_steps=eval_steps, seed=s.seed, repeats=4, **rules)
        seeds = (eval_seed + torch.arange(s.n_eval)).repeat(4)
        return evaluate_pool_greedy(pool, random_policy(s.seed), episodes=4 * s.n_eval, seed=seeds,
                                    max_steps=eval_steps, device=dev, optimum=optimum.repeat(4),
                                    exploration_type=ExplorationType.RANDOM).success

    eval_every = s.eval_every or max(s.frames // 10, s.frames_per_batch)
    frames, wall, curve = 0, 0.0, []
    if saved is not None:
        check_neural_state(saved, ck_path, h * w, max_steps)
        try:
            learner.load_state_dict(saved["learner"])
            bt.load_state_dict(saved["backtracking"])
            load_tracker_state(pipe.tracking.tracker, saved["tracker"], ck_path)
            pipe.tracking.resume(pipe.tracking.tracker)
            if pool is None:
                base.restore(EnvState(**saved["env_state"]), saved["moved"])
            else:
                base.restore(EnvState(**saved["env_state"]), saved["moved"], map_counter=saved["map_counter"])
            torch.set_rng_state(saved["torch_rng"])
        except FileRefused:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError) as e:
            raise _restore_failed(ck_path, e) from None
        frames, wall, curve = int(saved["frames"]), float(saved["wall"]), [tuple(c) for c in saved["curve"]]
        random_rate = float(saved["random_success"])
    else:
        random_rate = random_rate_now()
        curve.append((0, *evaluate()))
    if out is not None:
        prepare_logs(out, None if saved is None else frames)
    loggers = _loggers(out, tensorboard)
    if saved is None:
        _log(loggers, curve[-1], 0)
    moved = torch.zeros(b, device=dev)

    def state() -> dict:
        return {"format": NEURAL_CHECKPOINT_FORMAT, "settings": _settings_dict(s), "frames": frames, "wall": wall,
                "curve": curve, "random_success": random_rate, "learner": learner.state_dict(),
                "backtracking": bt.state_dict(), "tracker": tracker_state(pipe.tracking.tracker),
                "env_state": base.state._asdict(), "moved": moved.clone(), "torch_rng": torch.get_rng_state(),
                "map_counter": None if pool is None else base.map_counter.clone(),
                "net": {k: v.detach().clone() for k, v in net.state_dict().items()}, **modules["names"]}

    def checkpoint() -> None:
        if ck_path is not None:
            buf = io.BytesIO()
            torch.save(state(), buf)
            write_atomic(ck_path, buf.getvalue())  # "cannot write PATH: reason", no temporary file left

    reported = [-1]

    def report() -> None:
        if progress is not None and reported[0] != frames:
            reported[0] = frames
            f, succ, gap = curve[-1]
            progress(min(1.0, frames / s.frames), f"frames {frames}/{s.frames}, held-out success {succ:.2f} "
                                                   f"(random {random_rate:.2f})")

    report()
    next_eval = (frames // eval_every + 1) * eval_every
    ck_every = s.checkpoint_every
    next_ck = None if ck_every is None else (frames // ck_every + 1) * ck_every
    start = time.perf_counter()
    collector = None
    if frames < s.frames:
        collector = Collector(pipe.env, pipe.policy, frames_per_batch=s.frames_per_batch, total_frames=-1,
                              auto_register_policy_transforms=False, track_traj_ids=False)
        explore.frames = frames // b  # each env's steps so far (the collector's set-up may have called the policy)
    try:
        with _deferred_sigint() as sigint:
            it = iter(collector) if collector is not None else iter(())
            stop = s.frames if stop_after is None else min(s.frames, int(stop_after))
            while frames < stop:
                td = next(it)
                learner.extend(bt(td))
                if learner.ready():
                    for _ in range(s.updates_per_batch):
                        loss = learner.update()
                    for lg in loggers:
                        lg.log_scalar("loss", loss, step=frames + td.numel())
                last = td[:, -1]["next"]
                moved = torch.where(last["done"].reshape(b), 0.0, last["moved"].reshape(b))
                frames += td.numel()
                if frames >= next_eval or frames >= s.frames:
                    curve.append((frames, *evaluate()))
                    _log(loggers, curve[-1], frames)
                    next_eval = (frames // eval_every + 1) * eval_every
                    report()
                if next_ck is not None and frames >= next_ck and frames < s.frames:
                    wall, start = wall + time.perf_counter() - start, time.perf_counter()
                    checkpoint()
                    next_ck = (frames // ck_every + 1) * ck_every
                if sigint:
                    if ck_path is None:
                        raise KeyboardInterrupt(f"interrupted after {frames} frames (no out directory: no checkpoint)")
                    wall, start = wall + time.perf_counter() - start, time.perf_counter()
                    checkpoint()
                    raise TrainingInterrupted(ck_path, frames)
    finally:
        if collector is not None:
            collector.shutdown()
    wall += time.perf_counter() - start
    if curve[-1][0] != frames and frames >= s.frames:
        curve.append((frames, *evaluate()))
    checkpoint()
    result = NeuralResult(curve, random_rate, frames, wall, frames / wall if wall > 0 else float("nan"),
                          learner.updates, _recorded_settings(s, modules["names"]))
    if out is not None:
        write_atomic(out / "results.json", (json.dumps(result.to_json(), indent=2) + "\n").encode())
    report()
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

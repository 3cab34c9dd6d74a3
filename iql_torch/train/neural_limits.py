"""Estimates of a neural run before it starts: :func:`check_neural_run`.

:func:`~iql_torch.rl.train_neural` calls it before it builds an env or a net: the memory of
the envs, a collected batch, the nets (with target and optimizer) and an update's
activations against :func:`~iql_torch.train.limits.available_memory`, and the work (the
collection's forwards, the updates' forwards and backwards, the evaluations' forwards, in
multiply-adds) against :func:`~iql_torch.train.limits.work_limit`, each refused in one line
naming the option that drives it. The replay itself is ``check_replay_memory``'s
(:mod:`iql_torch.rl.driver`).

Example:
    >>> from .neural_parts import Collection
    >>> s = NeuralSettings(collection=Collection(frames=640, num_envs=4, frames_per_batch=32))
    >>> est = check_neural_run(s, 8, 8, 64, 64, capacity=1000)
    >>> est["work"] > 0 and est["memory"] > 0
    True
"""

from __future__ import annotations

import math

from .limits import check_bytes, check_work
from .neural_settings import NeuralSettings

__all__ = ["net_cost", "check_neural_run"]


def net_cost(s: NeuralSettings, height: int, width: int) -> tuple[int, int, int, str]:
    """``(multiply-adds of one sample's forward, parameters, widest activation per sample, option)``.

    ``option``: what sets the net's size (``--hidden``, ``--conv-channels``, ``--vin-k``, the map).

    Example:
        >>> from .neural_parts import MLPNet, PoolTask, VINNet
        >>> net_cost(NeuralSettings(net=MLPNet(hidden=(16,))), 8, 8)[:2]
        (192, 216)
        >>> net_cost(NeuralSettings(task=PoolTask("random:8x8:0.2"), net=VINNet(k=10**6)), 8, 8)[3]
        '--vin-k'
    """
    cells, a, net = height * width, s.collection.n_actions, s.net
    if net.kind == "mlp":
        sizes = [4, *net.hidden, a]
        macs = sum(i * o for i, o in zip(sizes, sizes[1:]))
        return macs, macs + sum(sizes[1:]), max(sizes), "--hidden"
    if net.kind == "onehot":
        return a, cells * cells * a, a, "the map's size"
    if net.kind == "conv":
        ch = [3, *net.channels]
        per_cell = sum(9 * i * o for i, o in zip(ch, ch[1:])) + ch[-1] * a
        return cells * per_cell, per_cell, cells * max(ch), "--conv-channels"
    if net.kind == "dilated":  # the 3x3 layers over the framed map, each layer's global branch
        ch = [2, *net.channels]
        per_cell = sum(9 * i * o for i, o in zip(ch, ch[1:])) + ch[-1] * a
        params = per_cell + sum(c * c for c in net.channels)
        return (height + 2) * (width + 2) * per_cell + params, params, cells * max(ch), "--dilated-channels"
    if net.kind == "gppn":  # the reward net, k passes of the gates' kernel over [R, h], the 3x3 head
        h, r = net.hidden, 4
        gates = net.kernel ** 2 * (r + h) * 4 * h
        per_cell = 18 * h + h * r + gates * net.k + 9 * h * a
        return (height + 2) * (width + 2) * per_cell, 18 * h + h * r + gates + 9 * h * a, cells * 6 * h, "--gppn-k"
    h = net.hidden
    per_pass = 9 * a * 2  # a pass: every action's 3x3 kernel over V and R
    macs = cells * (27 * h + h + per_pass * (net.k + 1))
    return macs, 27 * h + h + 2 * 9 * a + 4 * a, cells * max(h, 2 * a), "--vin-k"


def check_neural_run(s: NeuralSettings, height: int, width: int, max_steps: int, eval_steps: int,
                     capacity: int) -> dict[str, int]:
    """Refuse a run whose memory or work estimate exceeds its limit, naming the option; else the estimates.

    ``capacity``: the replay's (transitions for dqn, episodes for ebu / iql, defaults
    resolved); below the batch size no update would ever run, which is refused too.

    Example:
        >>> from .neural_parts import DQN
        >>> check_neural_run(NeuralSettings(algo=DQN(capacity=1, batch_size=8)), 8, 8, 64, 64, capacity=1)
        Traceback (most recent call last):
        ...
        ValueError: --capacity: a replay of 1 transitions never holds a batch of --batch-size 8: no update would run; raise --capacity or lower --batch-size
        >>> check_neural_run(NeuralSettings(algo=DQN(updates_per_batch=2**63 - 1)), 8, 8, 64, 64,
        ...                  capacity=10**5)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.train.limits.WorkLimitError: --updates-per-batch: 625 batches x 9223372036854775807 updates ...
    """
    batch = s.algo.resolved_batch_size()
    dqn = s.algo.kind == "dqn"
    unit = "transitions" if dqn else "episodes"
    if capacity < batch:
        raise ValueError(f"--capacity: a replay of {capacity} {unit} never holds a batch of --batch-size {batch}: "
                         f"no update would run; raise --capacity or lower --batch-size")
    cells = height * width
    fwd, params, widest, net_opt = net_cost(s, height, width)
    pool, c, n_eval = s.task.kind == "pool", s.collection, s.evaluation.n_eval
    per_env = 512 + (10 * cells * c.n_actions + 6 * cells if pool else 0)  # state, move tables, map channels
    step = 256 + (6 * cells if pool else 0)
    check_bytes("--envs", c.num_envs * per_env, f"{c.num_envs} envs of {per_env} bytes each")
    check_bytes("--frames-per-batch", 4 * c.frames_per_batch * step,
                f"a collected batch of {c.frames_per_batch} frames of {4 * step} bytes")
    check_bytes("--n-eval", 4 * n_eval * per_env, f"the evaluation's {4 * n_eval} envs of {per_env} bytes")
    check_bytes(net_opt, 16 * params, f"the nets' {params} parameters (online, target, optimizer)",
                f"{net_opt} or the net")
    samples = batch * (1 if dqn else max_steps)
    act = 12 * samples * widest * max(2, _layers(s.net))
    check_bytes("--batch-size", act, f"an update of {samples} transitions ({widest} activations each)")
    batches = math.ceil(c.frames / c.frames_per_batch)
    collect = batches * c.frames_per_batch * fwd
    opt, lower = (net_opt, f"{net_opt} or --frames") if fwd >= c.frames else ("--frames", f"--frames or {net_opt}")
    work = check_work(opt, collect, f"{batches * c.frames_per_batch} frames x {fwd} multiply-adds a forward", lower)
    updates = batches * s.algo.updates_per_batch
    # the gated nets plan each distinct map of an update once (an episode's rows share theirs): batch plans
    plans, what = (batch, "maps") if s.net.kind in ("gppn", "dilated") else (samples, "transitions")
    work += check_work("--updates-per-batch", updates * plans * 3 * fwd,
                       f"{batches} batches x {s.algo.updates_per_batch} updates x {plans} {what} x 3 forwards of "
                       f"{fwd} multiply-adds", "--updates-per-batch, --batch-size, --frames or the net's size")
    eval_every = s.evaluation.every or max(c.frames // 10, c.frames_per_batch)
    evals = c.frames // eval_every + 2
    work += check_work("--eval-max-steps", evals * n_eval * eval_steps * fwd,
                       f"{evals} evaluations x {n_eval} episodes x up to {eval_steps} steps x {fwd} multiply-adds",
                       "--eval-max-steps, --n-eval, --eval-every or the net's size")
    memory = c.num_envs * per_env + 4 * c.frames_per_batch * step + 4 * n_eval * per_env + 16 * params + act
    return {"memory": memory, "work": work}


def _layers(net) -> int:
    """The layers an activation estimate counts: the MLP's hidden ones, the conv net's, else none."""
    return len(getattr(net, "hidden", ())) if net.kind == "mlp" else len(getattr(net, "channels", ()))
